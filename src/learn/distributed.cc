#include "beliefdrive/learn/distributed.h"

#include <charconv>
#include <chrono>
#include <stdexcept>

#include <fmt/format.h>

// Debian's libtorch is built with Gloo; its c10d header only declares the Gloo group under this macro.
#ifndef USE_C10D_GLOO
#define USE_C10D_GLOO
#endif
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <unistd.h>

namespace beliefdrive::learn {

namespace {

struct HostPort {
  std::string host;
  uint16_t port = 0;
};

bool ParseMaster(const std::string& master, HostPort* out, std::string* error) {
  const auto colon = master.rfind(':');
  if (colon == std::string::npos || colon == 0) {
    *error = fmt::format("--master '{}': expected HOST:PORT", master);
    return false;
  }
  unsigned port = 0;
  const char* begin = master.data() + colon + 1;
  const char* end = master.data() + master.size();
  const auto res = std::from_chars(begin, end, port);
  if (res.ec != std::errc() || res.ptr != end || port == 0 || port > 65535) {
    *error = fmt::format("--master '{}': the port must be a number in 1..65535", master);
    return false;
  }
  out->host = master.substr(0, colon);
  out->port = static_cast<uint16_t>(port);
  return true;
}

}  // namespace

bool DistributedOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (world_size < 1) return fail(fmt::format("--world-size must be >= 1 (got {})", world_size));
  if (rank < 0 || rank >= world_size)
    return fail(fmt::format("--rank must lie in 0..{} for --world-size {} (got {})", world_size - 1, world_size, rank));
  if (!(timeout_s > 0.0)) return fail("the distributed timeout must be > 0 s");
  HostPort hp;
  std::string e;
  if (world_size > 1 && !ParseMaster(master, &hp, &e)) return fail(e);
  return true;
}

struct Communicator::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
};

Communicator::Communicator(std::unique_ptr<Impl> impl, int rank, int world_size)
    : impl_(std::move(impl)), rank_(rank), world_size_(world_size) {}

Communicator::~Communicator() = default;

std::shared_ptr<Communicator> Communicator::Connect(const DistributedOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument(error);
  HostPort hp;
  if (!ParseMaster(options.master, &hp, &error)) throw std::invalid_argument(error);
  const auto timeout = std::chrono::milliseconds(static_cast<int64_t>(options.timeout_s * 1000.0));
  auto impl = std::make_unique<Impl>();
  try {
    c10d::TCPStoreOptions so;
    so.port = hp.port;
    so.isServer = options.rank == 0;
    so.numWorkers = static_cast<std::size_t>(options.world_size);
    so.waitWorkers = true;
    so.timeout = timeout;
    impl->store = c10::make_intrusive<c10d::TCPStore>(hp.host, so);
    auto go = c10d::ProcessGroupGloo::Options::create(timeout);
    std::string address = options.address;
    if (address.empty()) {
      if (hp.host == "127.0.0.1" || hp.host == "localhost") {
        address = "127.0.0.1";
      } else {
        char name[256] = {};
        if (::gethostname(name, sizeof(name) - 1) != 0) throw std::runtime_error("gethostname failed");
        address = name;
      }
    }
    go->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(address));
    impl->group = c10::make_intrusive<c10d::ProcessGroupGloo>(impl->store, options.rank, options.world_size, go);
  } catch (const std::exception& e) {
    throw std::runtime_error(fmt::format("distributed training: rank {} of {} could not join the group at {}: {}",
                                         options.rank, options.world_size, options.master, e.what()));
  }
  return std::shared_ptr<Communicator>(new Communicator(std::move(impl), options.rank, options.world_size));
}

void Communicator::AllReduceSum(std::vector<torch::Tensor>& tensors) {
  if (tensors.empty()) return;
  // One float64 buffer: one collective per call, and float32 models sum in double.
  std::vector<torch::Tensor> flat = {torch::cat([&] {
    std::vector<torch::Tensor> parts;
    for (const auto& t : tensors) parts.push_back(t.reshape({-1}).to(torch::kFloat64));
    return parts;
  }())};
  impl_->group->allreduce(flat)->wait();
  int64_t offset = 0;
  for (auto& t : tensors) {
    const int64_t n = t.numel();
    t.copy_(flat[0].slice(0, offset, offset + n).reshape(t.sizes()).to(t.scalar_type()));
    offset += n;
  }
}

void Communicator::Barrier() { impl_->group->barrier()->wait(); }

}  // namespace beliefdrive::learn
