// Data-parallel training across processes and machines on LibTorch's c10d process groups (Gloo
// over TCP, part of Debian's libtorch): every rank holds the same model and the same trajectory
// list, evaluates its share of each global minibatch (as torch's DistributedSampler), and the
// gradients are summed across ranks before the identical optimiser step (docs/learning.md,
// "Distributed training").
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <torch/types.h>

namespace beliefdrive::learn {

struct DistributedOptions {
  int world_size = 1;                   ///< number of processes; 1: no communication
  int rank = 0;                         ///< this process, 0 .. world_size - 1; rank 0 writes the files
  std::string master = "127.0.0.1:29500";  ///< HOST:PORT of rank 0's rendezvous store
  double timeout_s = 600.0;             ///< rendezvous and collective timeout
  /// Address of this machine that the other ranks reach (Gloo's transport); empty: the name
  /// the rendezvous host resolves to locally ("127.0.0.1" for a localhost master), else this
  /// host's name.
  std::string address;

  bool enabled() const { return world_size > 1; }
  /// false with the problem (naming the option) in *error.
  bool IsValid(std::string* error) const;
};

/// A connected process group. Collectives block until every rank has called them.
class Communicator {
 public:
  /// Rendezvous with the other ranks at options.master (rank 0 serves it).
  /// @throws std::invalid_argument for invalid options, std::runtime_error naming the master
  ///         when the rendezvous fails or times out.
  static std::shared_ptr<Communicator> Connect(const DistributedOptions& options);
  ~Communicator();

  int rank() const { return rank_; }
  int world_size() const { return world_size_; }
  /// Element-wise sum across ranks, in place; every tensor CPU and contiguous.
  void AllReduceSum(std::vector<torch::Tensor>& tensors);
  void Barrier();

 private:
  struct Impl;
  Communicator(std::unique_ptr<Impl> impl, int rank, int world_size);
  std::unique_ptr<Impl> impl_;
  int rank_ = 0, world_size_ = 1;
};

}  // namespace beliefdrive::learn
