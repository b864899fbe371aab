// Training throughput of the hybrid belief model on CPU (LibTorch): trajectory-steps (B x T) per
// second for one forward pass (loss) and for forward + backward (a training step without the
// optimiser), on synthetic trajectories, and where the time goes: the same pass for model variants
// with parts removed.
//
// Arguments of BM_Train and BM_TrainBatch: {variant, mode, dtype bits, torch threads, batch B, workers, groups G}
//   variant  0 bline, 1 parametric preset (no networks), 2 bline with use_A false (no A P A^T),
//            3 bline with the mean network only (architecture.uncertainty none: constant q)
//   mode     0 forward only (under NoGradGuard, as validation), 1 forward + backward
//   workers  threads that each take a contiguous share of the batch (MinibatchGradients, as Train
//            runs with TrainOptions::threads), with one intra-op thread
//   groups   G > 1: G minibatches of B in one pass at the same parameters, each with its own copy
//            of them (GroupedMinibatchGradients, as Train runs with training.groups = G); the
//            pass covers G x B trajectories
// Counters:
//   traj_steps/s  G x B x T x iterations / wall time
//   ms/step       wall time of one horizon step of the whole pass (G x B trajectories) [ms]
//   vs_bline      traj_steps/s over bline's with the same mode, dtype and threads in this run
//                 (bline runs first), so the ratios come from one process on one machine
//
// BM_TrainOps: the operator calls of one bline fwd + bwd pass (B = 64, float64) per horizon step,
// counted by a RecordFunction callback (nested calls included, e.g. linear -> addmm): forward calls
// by the model's profiling scope (networks, jacobians, covariance; "other" is the value physics,
// features and glue), backward calls and autograd nodes, and the most frequent operators of each pass.
// At B = 64 a step's time is these calls' dispatch.
//
// Run: cmake --build build/release --target train_bench && build/release/bench/train_bench
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <map>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <tuple>
#include <vector>

#include <fmt/format.h>
#include <algorithm>

#include <ATen/record_function.h>
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include "beliefdrive/io/process.h"
#include "beliefdrive/learn/hybrid_model.h"
#include "beliefdrive/learn/trainer.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::learn {
namespace {

constexpr int64_t kDefaultBatch = 64;    // trajectories B
constexpr int64_t kHorizon = 50;  // steps T (1 s at dt = 0.02 s)

void RunTrain(benchmark::State& state, bool versus_current);
void BM_Train(benchmark::State& state) { RunTrain(state, false); }
void BM_TrainBatch(benchmark::State& state) { RunTrain(state, true); }

const char* const kVariantNames[] = {"bline", "parametric", "no_A", "mean_net_only"};

ModelConfig VariantConfig(int variant) {
  ModelConfig c;  // defaults = the model of configs/models/bline.yaml (the training block is not read here)
  switch (variant) {
    case 1:  // configs/models/parametric.yaml
      c.name = "parametric";
      c.structure.use_Qprime = true;
      c.structure.noise_form = belief::NoiseForm::kPsd;
      c.architecture.mean = c.architecture.uncertainty = NetKind::kNone;
      c.init.p0 = P0Mode::kMeta;
      c.init.tau = -1.0;
      break;
    case 2:
      c.structure.use_A = false;
      break;
    case 3:
      c.architecture.uncertainty = NetKind::kNone;
      break;
    default:
      break;
  }
  return c;
}

// Synthetic trajectories: targets are a noisy rollout of the parametric model from varied states
// (v_x 2..8 m/s, rpm 2500) under slowly varying throttle and steering, so the losses are finite and
// no covariance needs jitter. History frames copy the t0 frame. Layouts as in TrajectoryBatch.
TrajectoryBatch SyntheticBatch(int64_t kBatch, int64_t history, torch::Dtype dtype) {
  torch::manual_seed(1);
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  torch::Tensor x0 = torch::zeros({kBatch, vehicle::kStateSize}, o);
  x0.select(1, vehicle::kYaw).uniform_(-1.0, 1.0);
  x0.select(1, vehicle::kVx).uniform_(2.0, 8.0);
  x0.select(1, vehicle::kRpm).fill_(2500.0);
  const torch::Tensor phase = torch::arange(kHorizon, o).mul(0.05).unsqueeze(0);  // [1, T]
  torch::Tensor controls = torch::zeros({kBatch, kHorizon, vehicle::kControlSize}, o);
  controls.select(2, 0).copy_((0.2 + 0.3 * torch::rand({kBatch, 1}, o)) + 0.1 * phase.sin());
  controls.select(2, 2).copy_(0.3 * (torch::rand({kBatch, 1}, o) * 2.0 - 1.0) * phase.cos());
  torch::Tensor normal = torch::zeros({kBatch, kHorizon, 3}, o);
  normal.select(2, 2).fill_(1.0);
  TrajectoryBatch b;
  b.x0 = x0;
  b.controls = controls;
  b.normal = normal;
  b.targets = x0.unsqueeze(1).expand({kBatch, kHorizon + 1, vehicle::kStateSize}).clone();
  const torch::Tensor frame0 = torch::cat({x0, controls.select(1, 0), normal.select(1, 0)}, 1);  // [B, 22]
  b.history = frame0.unsqueeze(1).expand({kBatch, history, kHistoryChannels}).clone();
  {
    torch::NoGradGuard guard;
    HybridBeliefModel rollout(VariantConfig(1), vehicle::DefaultParams());
    b.targets = rollout->forward(b).means.detach();
    b.targets.slice(2, vehicle::kVx, vehicle::kVx + 1).add_(0.05 * torch::randn({kBatch, kHorizon + 1, 1}, o));
  }
  return b.To(torch::kCPU, dtype);
}

std::map<std::tuple<int, int, int>, double>& BlineRates() {
  static std::map<std::tuple<int, int, int>, double> rates;
  return rates;
}

void RunTrain(benchmark::State& state, bool versus_current) {
  const int variant = static_cast<int>(state.range(0));
  const bool backward = state.range(1) != 0;
  const torch::Dtype dtype = state.range(2) == 32 ? torch::kFloat32 : torch::kFloat64;
  const int threads = static_cast<int>(state.range(3));
  const int64_t kBatch = state.range(4);
  // workers > 1: Train's minibatch split over threads (MinibatchGradients), intra-op threads 1.
  const int workers = static_cast<int>(state.range(5));
  const int64_t groups = state.range(6);
  torch::set_num_threads(workers > 1 ? 1 : threads);
  const ModelConfig config = VariantConfig(variant);
  torch::manual_seed(0);  // the same initial weights in every case
  HybridBeliefModel model(config, vehicle::DefaultParams());
  model->to(dtype);
  const int64_t history = config.HasInitNetwork() ? std::llround(config.init.tau / config.dt) : 0;
  const TrajectoryBatch batch = SyntheticBatch(kBatch * groups, history, dtype);
  std::vector<std::vector<torch::Tensor>> grads;
  double loss = 0.0;
  const auto t0 = std::chrono::steady_clock::now();
  for (auto _ : state) {
    if (backward) {
      model->zero_grad();
      if (groups > 1)
        loss = GroupedMinibatchGradients(model, batch, groups, &grads, nullptr).front();
      else
        loss = MinibatchGradients(model, batch, workers, nullptr);
    } else {
      torch::NoGradGuard guard;
      loss = model->forward(batch).loss.mean().item<double>();
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  benchmark::DoNotOptimize(loss);
  const double steps = static_cast<double>(groups * kBatch * kHorizon) * static_cast<double>(state.iterations());
  const double rate = steps / seconds;
  state.counters["traj_steps/s"] = rate;
  state.counters["ms/step"] = 1e3 * seconds / (static_cast<double>(kHorizon) * static_cast<double>(state.iterations()));
  state.counters["loss"] = loss;
  const auto key = std::make_tuple(static_cast<int>(backward), static_cast<int>(state.range(2)), threads);
  // The previous default's rate (B 64, float64, one worker), from its last (measured) run: the
  // library also calls the function to choose the iteration count.
  static double current_rate = 0.0;
  if (versus_current) {
    if (kBatch == kDefaultBatch && dtype == torch::kFloat64 && workers == 1 && groups == 1) current_rate = rate;
    state.counters["vs_current"] = rate / current_rate;
  }
  if (variant == 0 && kBatch == kDefaultBatch && groups == 1) BlineRates()[key] = rate;
  if (const auto it = BlineRates().find(key); it != BlineRates().end()) state.counters["vs_bline"] = rate / it->second;
  state.SetLabel(std::string(kVariantNames[variant]) + (backward ? " fwd+bwd" : " fwd") +
                 (dtype == torch::kFloat32 ? " f32" : " f64") + " threads=" + std::to_string(threads) +
                 " workers=" + std::to_string(workers) + (groups > 1 ? " groups=" + std::to_string(groups) : ""));
}

void Register() {
  benchmark::AddCustomContext("torch_version", TORCH_VERSION);
  benchmark::AddCustomContext("allocator", beliefdrive::io::MallocName());
  benchmark::AddCustomContext("hardware_threads", std::to_string(std::thread::hardware_concurrency()));
  const char* omp = std::getenv("OMP_NUM_THREADS");
  benchmark::AddCustomContext("OMP_NUM_THREADS", omp != nullptr ? omp : "(unset)");
  benchmark::AddCustomContext("batch_B_x_horizon_T", std::to_string(kDefaultBatch) + " x " + std::to_string(kHorizon));
  for (int threads : {1, 2})
    for (int bits : {64, 32})
      for (int mode : {1, 0})
        for (int variant : {0, 1, 2, 3})  // bline first: vs_bline needs its rate
          benchmark::RegisterBenchmark("BM_Train", BM_Train)
              ->Args({variant, mode, bits, threads, kDefaultBatch, 1, 1})
              ->ArgNames({"variant", "bwd", "bits", "threads", "B", "workers", "G"})
              ->UseRealTime()
              ->MinTime(1.0)
              ->Unit(benchmark::kMillisecond);
}

// BM_TrainBatch: bline fwd + bwd as training runs it before and after the batch/precision change,
// in one run: first the previous default (B = 64, float64, 2 threads; "current"), then larger
// float32 batches, then grouped minibatches of 64 (training.groups). Counter vs_current:
// traj_steps/s over the current default's in this run.
void RegisterBatchScaling() {
  auto add = [](int bits, int threads, int64_t b, int workers, int64_t groups = 1) {
    benchmark::RegisterBenchmark("BM_TrainBatch", BM_TrainBatch)
        ->Args({0, 1, bits, threads, b, workers, groups})
        ->ArgNames({"variant", "bwd", "bits", "threads", "B", "workers", "G"})
        ->UseRealTime()
        ->MinTime(2.0)
        ->Unit(benchmark::kMillisecond);
  };
  add(64, 2, kDefaultBatch, 1);  // the previous default: first, vs_current's reference
  for (int64_t b : {64, 256, 512, 1024, 2048}) {
    add(32, 1, b, 1);
    add(32, 2, b, 1);  // two intra-op threads
    add(32, 1, b, 2);  // two worker threads, each half of the minibatch (the new default)
  }
  for (int64_t g : {2, 4, 8, 16, 32})
    for (int bits : {64, 32}) add(bits, 2, kDefaultBatch, 1, g);  // G minibatches of 64 per pass
  for (int64_t g : {8, 16}) add(32, 2, 32, 1, g);  // minibatches of 32: configs/models/bline.yaml's G = 8
}
// ---- BM_TrainOps --------------------------------------------------------------------------------

struct OpCounts {
  std::mutex mutex;
  bool in_backward = false;  // which pass the counted calls belong to
  std::map<std::string, int64_t> forward_by_scope, forward_by_name, backward_by_name;
  int64_t forward = 0, backward = 0, backward_nodes = 0;
};
OpCounts& Counts() {
  static OpCounts counts;
  return counts;
}
thread_local std::vector<std::string> tls_scopes;  // the model's open profiling scopes

std::unique_ptr<at::ObserverContext> OnOpStart(const at::RecordFunction& fn) {
  if (fn.scope() == at::RecordScope::USER_SCOPE) {
    tls_scopes.emplace_back(fn.name());
    return nullptr;
  }
  OpCounts& c = Counts();
  std::lock_guard<std::mutex> lock(c.mutex);
  if (c.in_backward) {
    ++c.backward;
    ++c.backward_by_name[fn.name()];
    if (std::string_view(fn.name()).find("evaluate_function") != std::string_view::npos) ++c.backward_nodes;
  } else {
    ++c.forward;
    ++c.forward_by_name[fn.name()];
    ++c.forward_by_scope[tls_scopes.empty() ? "other" : tls_scopes.back()];
  }
  return nullptr;
}
void OnOpEnd(const at::RecordFunction& fn, at::ObserverContext*) {
  if (fn.scope() == at::RecordScope::USER_SCOPE && !tls_scopes.empty()) tls_scopes.pop_back();
}

void BM_TrainOps(benchmark::State& state) {
  torch::set_num_threads(1);
  const ModelConfig config = VariantConfig(0);
  torch::manual_seed(0);
  HybridBeliefModel model(config, vehicle::DefaultParams());
  model->to(torch::kFloat64);
  const int64_t history = std::llround(config.init.tau / config.dt);
  const TrajectoryBatch batch = SyntheticBatch(kDefaultBatch, history, torch::kFloat64);
  OpCounts& c = Counts();
  int64_t passes = 0;
  for (auto _ : state) {
    const at::CallbackHandle handle = at::addGlobalCallback(at::RecordFunctionCallback(&OnOpStart, &OnOpEnd));
    model->zero_grad();
    c.in_backward = false;
    const torch::Tensor loss = model->forward(batch).loss.mean();  // as MinibatchGradients
    c.in_backward = true;
    loss.backward();
    at::removeCallback(handle);
    ++passes;
  }
  const double per_step = 1.0 / (static_cast<double>(passes) * kHorizon);
  state.counters["fwd_calls/step"] = static_cast<double>(c.forward) * per_step;
  state.counters["bwd_calls/step"] = static_cast<double>(c.backward) * per_step;
  state.counters["bwd_nodes/step"] = static_cast<double>(c.backward_nodes) * per_step;
  for (const auto& [scope, n] : c.forward_by_scope) state.counters[scope] = static_cast<double>(n) * per_step;
  // The most frequent forward and backward operators, per step, in the label.
  auto most_frequent = [&](const std::map<std::string, int64_t>& by_name) {
    std::vector<std::pair<int64_t, std::string>> top;
    for (const auto& [name, n] : by_name) top.emplace_back(n, name);
    std::sort(top.rbegin(), top.rend());
    std::string list;
    for (std::size_t i = 0; i < std::min<std::size_t>(top.size(), 8); ++i)
      list += fmt::format("{}{} {:.0f}", i ? ", " : "", top[i].second, static_cast<double>(top[i].first) * per_step);
    return list;
  };
  state.SetLabel("forward: " + most_frequent(c.forward_by_name) + "; backward: " + most_frequent(c.backward_by_name));
}

void RegisterOps() {
  benchmark::RegisterBenchmark("BM_TrainOps", BM_TrainOps)->Iterations(1)->UseRealTime()->Unit(benchmark::kMillisecond);
}

const int kRegisteredBatch = (RegisterBatchScaling(), 0);
const int kRegisteredOps = (RegisterOps(), 0);
const int kRegistered = (Register(), 0);

}  // namespace
}  // namespace beliefdrive::learn
