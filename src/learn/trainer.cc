#include "beliefdrive/learn/trainer.h"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <algorithm>
#include <exception>
#include <functional>
#include <stdexcept>
#include <thread>

#include <fmt/format.h>

namespace beliefdrive::learn {

using torch::Tensor;

double ScheduledLr(const ModelConfig::Training& t, int epoch) {
  switch (t.schedule) {
    case Schedule::kConstant:
      return t.lr;
    case Schedule::kStep:
      return t.lr * std::pow(t.step_gamma, epoch / t.step_epochs);
    case Schedule::kCosine:
      return 0.5 * t.lr * (1.0 + std::cos(std::numbers::pi * epoch / std::max(1, t.epochs)));
  }
  return t.lr;
}

std::string TrainSummary::BriefReport() const {
  return fmt::format("{} epochs, best epoch {} with mean validation loss {:.4f}", epochs.size(), best_epoch,
                     best_val_loss);
}

std::string TrainSummary::FullReport() const {
  std::string out = "epoch lr train_loss val_loss val_median val_nll jittered seconds\n";
  for (const auto& e : epochs)
    out += fmt::format("{} {:.3g} {:.4f} {:.4f} {:.4f} {:.4f} {} {:.2f}\n", e.epoch, e.lr, e.train_loss, e.val_loss,
                       e.val_median, e.val_nll, e.jittered, e.seconds);
  return out + BriefReport() + "\n";
}

namespace {

std::vector<Tensor> CloneParameters(torch::nn::Module& m) {
  std::vector<Tensor> out;
  for (const auto& p : m.parameters()) out.push_back(p.detach().clone());
  return out;
}

void RestoreParameters(torch::nn::Module& m, const std::vector<Tensor>& values) {
  torch::NoGradGuard guard;
  auto params = m.parameters();
  for (std::size_t i = 0; i < params.size(); ++i) params[i].copy_(values[i]);
}

void WriteProgress(const std::string& path, const TrainSummary& s) {
  std::ofstream f(path);
  f.precision(17);
  f << "beliefdrive-train-progress 2\n" << s.best_epoch << " " << s.best_val_loss << "\n";
  for (const auto& e : s.epochs)
    f << e.epoch << " " << e.lr << " " << e.train_loss << " " << e.val_loss << " " << e.val_median << " " << e.val_nll
      << " " << e.jittered << " " << e.seconds << "\n";
}

TrainSummary ReadProgress(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error(path + ": cannot open checkpoint progress");
  std::string magic;
  int version = 0;
  TrainSummary s;
  // Version 1 (before val_nll) selected by the NLL alone; its checkpoints cannot be continued
  // under the current selection without mixing the two metrics.
  if (!(f >> magic >> version) || magic != "beliefdrive-train-progress" || version != 2 ||
      !(f >> s.best_epoch >> s.best_val_loss))
    throw std::runtime_error(path + ": not a beliefdrive training progress file (version 2)");
  EpochSummary e;
  while (f >> e.epoch >> e.lr >> e.train_loss >> e.val_loss >> e.val_median >> e.val_nll >> e.jittered >> e.seconds)
    s.epochs.push_back(e);
  if (!f.eof()) throw std::runtime_error(path + ": corrupt epoch line");
  return s;
}

// Share k of n rows split into `shares` contiguous parts: rows [k n / shares, (k + 1) n / shares)
// (ranks, worker threads and their validation shares all split this way).
std::pair<int64_t, int64_t> ShareRows(int64_t k, int64_t shares, int64_t n) { return {k * n / shares, (k + 1) * n / shares}; }

// Runs work(share) for share = 0 .. n - 1, share 0 on the calling thread and the others on their
// own threads, and rethrows the first share's exception after all have finished.
void RunShares(int n, const std::function<void(int)>& work) {
  std::vector<std::exception_ptr> errors(static_cast<std::size_t>(n));
  auto guarded = [&](int k) {
    try {
      work(k);
    } catch (...) {
      errors[static_cast<std::size_t>(k)] = std::current_exception();
    }
  };
  std::vector<std::thread> threads;
  for (int k = 1; k < n; ++k) threads.emplace_back(guarded, k);
  guarded(0);
  for (auto& t : threads) t.join();
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
}

// Sums across the ranks, in one collective, each of G minibatches' gradients (grads[g][i] for
// trainable parameter i; a gradient that no rank has stays undefined, as in one process, and one
// that only some ranks have takes their sum), the G losses and the jitter count. A defined
// gradient receives its sum in place.
void AllReduceMinibatches(Communicator& comm, const std::vector<Tensor>& trainable, std::vector<std::vector<Tensor>>* grads,
                          std::vector<double>* losses, int64_t* jittered) {
  const int64_t G = static_cast<int64_t>(grads->size()), P = static_cast<int64_t>(trainable.size());
  std::vector<Tensor> buffers;
  Tensor defined = torch::zeros({G, P}, torch::kFloat64);
  for (int64_t g = 0; g < G; ++g)
    for (int64_t i = 0; i < P; ++i) {
      const Tensor& grad = (*grads)[static_cast<std::size_t>(g)][static_cast<std::size_t>(i)];
      buffers.push_back(grad.defined() ? grad : torch::zeros_like(trainable[static_cast<std::size_t>(i)]));
      if (grad.defined()) defined[g][i] = 1.0;
    }
  buffers.push_back(defined);
  buffers.push_back(torch::tensor(*losses, torch::kFloat64));
  buffers.push_back(torch::tensor({static_cast<double>(*jittered)}, torch::kFloat64));
  comm.AllReduceSum(buffers);
  *jittered = static_cast<int64_t>(buffers.back().item<double>());
  const Tensor summed = buffers[buffers.size() - 2].contiguous(), any = buffers[buffers.size() - 3].contiguous();
  const auto summed_at = summed.accessor<double, 1>();
  const auto any_at = any.accessor<double, 2>();
  for (int64_t g = 0; g < G; ++g) {
    (*losses)[static_cast<std::size_t>(g)] = summed_at[g];
    for (int64_t i = 0; i < P; ++i)
      (*grads)[static_cast<std::size_t>(g)][static_cast<std::size_t>(i)] =
          any_at[g][i] != 0.0 ? buffers[static_cast<std::size_t>(g * P + i)] : Tensor();
  }
}

// Train in the dtype of the model and the batches (which must agree).
TrainSummary TrainInModelDtype(HybridBeliefModel& model, const TrajectoryBatch& train, const TrajectoryBatch& val,
                               const TrainOptions& options) {
  std::string error;
  if (!train.IsValid(&error)) throw std::invalid_argument("training set: " + error);
  if (!val.IsValid(&error)) throw std::invalid_argument("validation set: " + error);
  const ModelConfig::Training& cfg = model->config().training;
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(cfg.lr));
  TrainSummary summary;
  std::vector<Tensor> best_params = CloneParameters(*model);
  const std::filesystem::path dir = options.checkpoint_dir;
  const std::string model_path = (dir / "model.pt").string(), opt_path = (dir / "optimizer.pt").string(),
                    best_path = (dir / "best.pt").string(), progress_path = (dir / "progress.txt").string(),
                    ema_path = (dir / "ema.pt").string();
  const bool use_ema = cfg.ema_decay > 0.0;
  // The average starts at zero and is divided by 1 - decay^steps when used (bias correction),
  // so that the initial parameters do not linger in it.
  std::vector<Tensor> ema;
  if (use_ema)
    for (const auto& p : model->parameters()) ema.push_back(torch::zeros_like(p.detach()));
  if (options.resume) {
    if (options.checkpoint_dir.empty()) throw std::runtime_error("resume needs a checkpoint_dir");
    summary = ReadProgress(progress_path);
    try {
      torch::load(model, model_path);
      torch::load(opt, opt_path);
      best_params.clear();
      torch::load(best_params, best_path);
      if (use_ema) {
        ema.clear();
        torch::load(ema, ema_path);
      }
    } catch (const c10::Error& e) {
      throw std::runtime_error(options.checkpoint_dir + ": cannot load checkpoint: " + e.what_without_backtrace());
    }
    if (best_params.size() != model->parameters().size())
      throw std::runtime_error(best_path + ": parameter count does not match the model");
  }
  const int64_t N = train.batch();
  const int64_t bs = std::min<int64_t>(cfg.batch, N);
  // Optimiser steps so far (the EMA's bias correction): every completed epoch took ceil(N / bs).
  int64_t ema_steps = static_cast<int64_t>(summary.epochs.size()) * ((N + bs - 1) / bs);
  Communicator* comm = options.communicator.get();
  const int workers = comm != nullptr ? 1 : std::max(1, options.threads);
  const int64_t W = comm != nullptr ? comm->world_size() : 1, R = comm != nullptr ? comm->rank() : 0;
  if (cfg.groups > 1 && workers > 1)
    throw std::invalid_argument(fmt::format("training.groups = {} runs with one worker thread per process (got {} workers)",
                                            cfg.groups, workers));
  // This rank's contiguous share [lo, hi) of n rows.
  auto share = [&](int64_t n) { return ShareRows(R, W, n); };
  std::vector<Tensor> trainable;
  for (const auto& p : model->parameters())
    if (p.requires_grad()) trainable.push_back(p);
  for (int epoch = static_cast<int>(summary.epochs.size()); epoch < cfg.epochs; ++epoch) {
    const auto start = std::chrono::steady_clock::now();
    EpochSummary es;
    es.epoch = epoch;
    es.lr = ScheduledLr(cfg, epoch);
    for (auto& group : opt.param_groups()) static_cast<torch::optim::AdamOptions&>(group.options()).lr(es.lr);
    torch::manual_seed(cfg.seed + static_cast<uint64_t>(epoch));
    const Tensor order = torch::randperm(N, torch::TensorOptions().dtype(torch::kLong));
    double loss_sum = 0.0;
    model->train();
    // The optimiser step of one minibatch of `count` rows starting at b whose gradient is in the
    // parameters' grad, and its bookkeeping.
    auto step = [&](int64_t b, int64_t count, double l, int64_t jittered) {
      if (cfg.clip > 0.0) torch::nn::utils::clip_grad_norm_(model->parameters(), cfg.clip);
      opt.step();
      model->ProjectFitConstants();
      if (use_ema) {
        ++ema_steps;
        torch::NoGradGuard guard;
        const auto params = model->parameters();
        for (std::size_t i = 0; i < params.size(); ++i) ema[i].mul_(cfg.ema_decay).add_(params[i].detach(), 1.0 - cfg.ema_decay);
      }
      loss_sum += l * static_cast<double>(count);
      es.jittered += jittered;
      const int64_t done = b + count;
      if (options.on_batch) options.on_batch(epoch, done, N, loss_sum / static_cast<double>(done));
    };
    for (int64_t b = 0; b < N;) {
      // Grouped minibatches (training.groups): up to `groups` full minibatches in one pass, then
      // their steps in order; a last partial minibatch goes alone.
      const int64_t group = std::min<int64_t>(cfg.groups, (N - b) / bs);
      if (group >= 2) {
        std::vector<std::vector<Tensor>> grads;
        int64_t jittered = 0;
        // Every rank holds the same optimiser state, so the same lookahead.
        const std::vector<Tensor> lookahead = cfg.group_lookahead ? AdamLookaheadStep(opt, trainable) : std::vector<Tensor>{};
        std::vector<double> losses;
        if (comm == nullptr) {
          losses = GroupedMinibatchGradients(model, train.Index(order.slice(0, b, b + group * bs)), group, &grads, &jittered,
                                             lookahead);
        } else {
          // This rank's share [lo, hi) of each minibatch of the group, in one pass; each
          // minibatch's loss as its share's sum / bs, so that the sums over ranks are the means.
          const auto [lo, hi] = share(bs);
          losses.assign(static_cast<std::size_t>(group), 0.0);
          grads.assign(static_cast<std::size_t>(group), std::vector<Tensor>(trainable.size()));
          if (hi > lo) {
            std::vector<Tensor> rows;
            for (int64_t g = 0; g < group; ++g) rows.push_back(order.slice(0, b + g * bs + lo, b + g * bs + hi));
            losses = GroupedMinibatchGradients(model, train.Index(torch::cat(rows)), group, &grads, &jittered, lookahead,
                                               static_cast<double>(bs));
          }
          AllReduceMinibatches(*comm, trainable, &grads, &losses, &jittered);
        }
        for (int64_t g = 0; g < group; ++g) {
          if (!std::isfinite(losses[static_cast<std::size_t>(g)]))
            throw std::runtime_error(fmt::format("epoch {}: non-finite training loss", epoch));
          opt.zero_grad();
          // Undefined (not reached): left as zero_grad leaves it, as after a backward that misses it.
          for (std::size_t i = 0; i < trainable.size(); ++i)
            if (const Tensor& grad = grads[static_cast<std::size_t>(g)][i]; grad.defined()) trainable[i].mutable_grad() = grad;
          step(b + g * bs, bs, losses[static_cast<std::size_t>(g)], g == 0 ? jittered : 0);
        }
        b += group * bs;
        continue;
      }
      const int64_t count = std::min(N, b + bs) - b;
      opt.zero_grad();
      double l = 0.0;
      int64_t jittered = 0;
      if (comm == nullptr) {
        l = MinibatchGradients(model, train.Index(order.slice(0, b, b + count)), workers, &jittered);
        if (!std::isfinite(l)) throw std::runtime_error(fmt::format("epoch {}: non-finite training loss", epoch));
      } else {
        // The global minibatch's mean loss = sum over ranks of (this rank's summed loss) / count.
        const auto [lo, hi] = share(count);
        double local = 0.0;
        if (hi > lo) {
          const ForwardResult r = model->forward(train.Index(order.slice(0, b + lo, b + hi)));
          const Tensor summed = r.loss.sum();
          const Tensor loss = summed / static_cast<double>(count);
          local = summed.item<double>();
          jittered = r.jittered;
          if (std::isfinite(local)) loss.backward();
        }
        // The minibatch as a group of one: its gradients, loss and jitter count summed over ranks.
        std::vector<std::vector<Tensor>> grads(1);
        for (const auto& p : trainable) grads[0].push_back(p.grad());
        std::vector<double> losses{local};
        AllReduceMinibatches(*comm, trainable, &grads, &losses, &jittered);
        l = losses[0] / static_cast<double>(count);
        if (!std::isfinite(l)) throw std::runtime_error(fmt::format("epoch {}: non-finite training loss", epoch));
        // A parameter with no local gradient takes the sum when another rank had one.
        for (std::size_t i = 0; i < trainable.size(); ++i)
          if (grads[0][i].defined() && !trainable[i].grad().defined()) trainable[i].mutable_grad() = grads[0][i];
      }
      step(b, count, l, jittered);
      b += count;
    }
    es.train_loss = loss_sum / static_cast<double>(N);
    // Validation (and the best parameters) on the average when ema_decay > 0; training goes on
    // from the raw parameters.
    const std::vector<Tensor> raw = use_ema ? CloneParameters(*model) : std::vector<Tensor>{};
    if (use_ema) {
      const double correction = 1.0 - std::pow(cfg.ema_decay, static_cast<double>(ema_steps));
      std::vector<Tensor> average;
      for (const auto& e : ema) average.push_back(e / correction);
      RestoreParameters(*model, average);
      model->ProjectFitConstants();  // a closed interval holds the average; rounding may not
    }
    {
      torch::NoGradGuard guard;
      model->eval();
      // Per-trajectory validation loss and NLL; with several ranks each fills its share and the
      // sum across ranks gives every rank the whole vectors.
      const int64_t Nv = val.batch();
      const auto [lo, hi] = comm != nullptr ? share(Nv) : std::pair<int64_t, int64_t>{0, Nv};
      Tensor per = torch::zeros({2, Nv}, torch::kFloat64);
      // With worker threads, share k validates rows [lo + k n / W, lo + (k + 1) n / W) (each
      // writes only its own columns of per).
      const int shares = static_cast<int>(std::clamp<int64_t>(hi - lo, 1, workers));
      RunShares(shares, [&](int k) {
        torch::NoGradGuard thread_guard;  // grad mode is thread-local
        auto [slo, shi] = ShareRows(k, shares, hi - lo);
        slo += lo;
        shi += lo;
        // Validation has no gradients to keep apart: grouped training validates G minibatches per
        // pass (each trajectory's loss does not depend on the others in its pass).
        const int64_t chunk = bs * cfg.groups;
        for (int64_t b = slo; b < shi; b += chunk) {
          const int64_t e = std::min(shi, b + chunk);
          const ForwardResult r = model->forward(val.Slice(b, e));
          per[0].slice(0, b, e).copy_(r.loss.to(torch::kFloat64));
          per[1].slice(0, b, e).copy_(r.nll.to(torch::kFloat64));
        }
      });
      if (comm != nullptr) {
        std::vector<Tensor> buffers = {per};
        comm->AllReduceSum(buffers);
        per = buffers[0];
      }
      const Tensor all = per[0];
      es.val_loss = all.mean().item<double>();
      es.val_median = all.median().item<double>();
      es.val_nll = per[1].mean().item<double>();
    }
    es.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    summary.epochs.push_back(es);
    if (std::isfinite(es.val_loss) && (summary.best_epoch < 0 || es.val_loss < summary.best_val_loss)) {
      summary.best_epoch = epoch;
      summary.best_val_loss = es.val_loss;
      best_params = CloneParameters(*model);
    }
    if (use_ema) RestoreParameters(*model, raw);
    if (!options.checkpoint_dir.empty() && R == 0) {
      torch::save(model, model_path);
      torch::save(opt, opt_path);
      torch::save(best_params, best_path);
      if (use_ema) torch::save(ema, ema_path);
      WriteProgress(progress_path, summary);
    }
    if (options.on_epoch) options.on_epoch(es);
  }
  RestoreParameters(*model, best_params);
  return summary;
}

}  // namespace

double MinibatchGradients(HybridBeliefModel& model, const TrajectoryBatch& minibatch, int threads, int64_t* jittered) {
  const int64_t count = minibatch.batch();
  if (threads <= 1 || count < 2) {
    const ForwardResult r = model->forward(minibatch);
    const Tensor loss = r.loss.mean();
    const double l = loss.item<double>();
    if (jittered != nullptr) *jittered = r.jittered;
    if (std::isfinite(l)) loss.backward();
    return l;
  }
  std::vector<Tensor> trainable;
  for (const auto& p : model->parameters())
    if (p.requires_grad()) trainable.push_back(p);
  // Share k: rows [k count / W, (k + 1) count / W); the gradients of its summed loss / count by
  // torch::autograd::grad, so that the threads share no gradient buffer.
  const int shares = static_cast<int>(std::min<int64_t>(threads, count));
  std::vector<std::vector<Tensor>> grads(static_cast<std::size_t>(shares));
  std::vector<double> sums(static_cast<std::size_t>(shares), 0.0);
  std::vector<int64_t> jitters(static_cast<std::size_t>(shares), 0);
  RunShares(shares, [&](int k) {
    const auto u = static_cast<std::size_t>(k);
    const auto [lo, hi] = ShareRows(k, shares, count);
    const ForwardResult r = model->forward(minibatch.Slice(lo, hi));
    const Tensor summed = r.loss.sum();
    sums[u] = summed.item<double>();
    jitters[u] = r.jittered;
    if (std::isfinite(sums[u]))
      grads[u] = torch::autograd::grad({summed / static_cast<double>(count)}, trainable, {}, false, false, true);
  });
  double l = 0.0;
  int64_t jitter_total = 0;
  for (int k = 0; k < shares; ++k) {
    l += sums[static_cast<std::size_t>(k)];
    jitter_total += jitters[static_cast<std::size_t>(k)];
  }
  l /= static_cast<double>(count);
  if (jittered != nullptr) *jittered = jitter_total;
  if (!std::isfinite(l)) return l;
  for (std::size_t i = 0; i < trainable.size(); ++i) {
    Tensor total;  // summed in share order: deterministic whatever the threads' timing
    for (const auto& g : grads)
      if (g[i].defined()) total = total.defined() ? total + g[i] : g[i];
    trainable[i].mutable_grad() = total;
  }
  return l;
}

std::vector<Tensor> AdamLookaheadStep(torch::optim::Adam& optimizer, const std::vector<Tensor>& params) {
  const auto& o = static_cast<const torch::optim::AdamOptions&>(optimizer.param_groups().front().options());
  const auto [beta1, beta2] = o.betas();
  std::vector<Tensor> out;
  torch::NoGradGuard guard;
  for (const auto& p : params) {
    const auto it = optimizer.state().find(c10::guts::to_string(p.unsafeGetTensorImpl()));
    if (it == optimizer.state().end()) {
      out.emplace_back();
      continue;
    }
    const auto& s = static_cast<const torch::optim::AdamParamState&>(*it->second);
    const double steps = static_cast<double>(s.step());
    const double bc1 = 1.0 - std::pow(beta1, steps), bc2 = 1.0 - std::pow(beta2, steps);
    // Adam's own update with g = m: m and v then stay (nearly) as they are.
    out.push_back(-(o.lr() / bc1) * s.exp_avg() / ((s.exp_avg_sq().sqrt() / std::sqrt(bc2)) + o.eps()));
  }
  return out;
}

std::vector<double> GroupedMinibatchGradients(HybridBeliefModel& model, const TrajectoryBatch& minibatches, int64_t groups,
                                              std::vector<std::vector<Tensor>>* grads, int64_t* jittered,
                                              const std::vector<Tensor>& step, double normaliser) {
  const int64_t rows = minibatches.batch();
  if (groups < 1 || rows % groups != 0)
    throw std::invalid_argument(fmt::format("GroupedMinibatchGradients: {} rows are not {} equal minibatches", rows, groups));
  std::vector<Tensor> leaves = model->BeginGroups(groups, step);
  struct EndGroups {
    HybridBeliefModel& m;
    ~EndGroups() { m->EndGroups(); }
  } end{model};
  const ForwardResult r = model->forward(minibatches);
  // Each minibatch's loss: its mean, or its sum / normaliser.
  const Tensor per_group = normaliser > 0.0 ? r.loss.view({groups, rows / groups}).sum(1) / normaliser
                                            : r.loss.view({groups, rows / groups}).mean(1);
  const Tensor host = per_group.detach().to(torch::kFloat64).contiguous();
  std::vector<double> losses(host.data_ptr<double>(), host.data_ptr<double>() + groups);
  if (jittered != nullptr) *jittered = r.jittered;
  grads->assign(static_cast<std::size_t>(groups), std::vector<Tensor>(leaves.size()));
  if (!std::all_of(losses.begin(), losses.end(), [](double l) { return std::isfinite(l); })) return losses;
  // Minibatch g's loss reaches only its own copy, so one backward of the sum leaves each
  // minibatch's gradient in its row of the leaves' gradients.
  per_group.sum().backward();
  for (std::size_t i = 0; i < leaves.size(); ++i) {
    const Tensor& g = leaves[i].grad();
    if (!g.defined()) continue;  // a parameter the loss does not reach keeps no gradient
    // Copies, not views: the optimiser detaches and zeroes a gradient in place.
    for (int64_t k = 0; k < groups; ++k) (*grads)[static_cast<std::size_t>(k)][i] = g[k].clone();
  }
  return losses;
}

TrainSummary Train(HybridBeliefModel& model, const TrajectoryBatch& train, const TrajectoryBatch& val,
                   const TrainOptions& options) {
  auto params = model->parameters();
  // Gradients left by an earlier fit (the delay models') must not follow the model into float32:
  // Module::to converts the data, not the gradients, and Adam would mix the dtypes.
  for (auto& p : params) p.mutable_grad() = Tensor();
  const bool to_float32 = model->config().training.float32 && !params.empty() &&
                          params.front().scalar_type() == torch::kFloat64;
  if (!to_float32) return TrainInModelDtype(model, train, val, options);
  // float32 for the passes, float64 again afterwards, also when training throws.
  struct BackToFloat64 {
    HybridBeliefModel& m;
    ~BackToFloat64() { m->to(torch::kFloat64); }
  } restore{model};
  model->to(torch::kFloat32);
  return TrainInModelDtype(model, train.To(torch::kCPU, torch::kFloat32), val.To(torch::kCPU, torch::kFloat32), options);
}

}  // namespace beliefdrive::learn
