#include "beliefdrive/learn/trainer.h"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <stdexcept>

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

}  // namespace

TrainSummary Train(HybridBeliefModel& model, const TrajectoryBatch& train, const TrajectoryBatch& val,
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
                    best_path = (dir / "best.pt").string(), progress_path = (dir / "progress.txt").string();
  if (options.resume) {
    if (options.checkpoint_dir.empty()) throw std::runtime_error("resume needs a checkpoint_dir");
    summary = ReadProgress(progress_path);
    try {
      torch::load(model, model_path);
      torch::load(opt, opt_path);
      best_params.clear();
      torch::load(best_params, best_path);
    } catch (const c10::Error& e) {
      throw std::runtime_error(options.checkpoint_dir + ": cannot load checkpoint: " + e.what_without_backtrace());
    }
    if (best_params.size() != model->parameters().size())
      throw std::runtime_error(best_path + ": parameter count does not match the model");
  }
  const int64_t N = train.batch();
  const int64_t bs = std::min<int64_t>(cfg.batch, N);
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
    for (int64_t b = 0; b < N; b += bs) {
      const TrajectoryBatch mb = train.Index(order.slice(0, b, std::min(N, b + bs)));
      opt.zero_grad();
      const ForwardResult r = model->forward(mb);
      const Tensor loss = r.loss.mean();
      const double l = loss.item<double>();
      if (!std::isfinite(l)) throw std::runtime_error(fmt::format("epoch {}: non-finite training loss", epoch));
      loss.backward();
      if (cfg.clip > 0.0) torch::nn::utils::clip_grad_norm_(model->parameters(), cfg.clip);
      opt.step();
      model->ProjectFitConstants();
      loss_sum += l * static_cast<double>(mb.batch());
      es.jittered += r.jittered;
      const int64_t done = std::min(N, b + bs);
      if (options.on_batch) options.on_batch(epoch, done, N, loss_sum / static_cast<double>(done));
    }
    es.train_loss = loss_sum / static_cast<double>(N);
    {
      torch::NoGradGuard guard;
      model->eval();
      std::vector<Tensor> losses, nlls;
      for (int64_t b = 0; b < val.batch(); b += bs) {
        const ForwardResult r = model->forward(val.Slice(b, std::min(val.batch(), b + bs)));
        losses.push_back(r.loss);
        nlls.push_back(r.nll);
      }
      const Tensor all = torch::cat(losses);
      es.val_loss = all.mean().item<double>();
      es.val_median = all.median().item<double>();
      es.val_nll = torch::cat(nlls).mean().item<double>();
    }
    es.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    summary.epochs.push_back(es);
    if (std::isfinite(es.val_loss) && (summary.best_epoch < 0 || es.val_loss < summary.best_val_loss)) {
      summary.best_epoch = epoch;
      summary.best_val_loss = es.val_loss;
      best_params = CloneParameters(*model);
    }
    if (!options.checkpoint_dir.empty()) {
      torch::save(model, model_path);
      torch::save(opt, opt_path);
      torch::save(best_params, best_path);
      WriteProgress(progress_path, summary);
    }
    if (options.on_epoch) options.on_epoch(es);
  }
  RestoreParameters(*model, best_params);
  return summary;
}

}  // namespace beliefdrive::learn
