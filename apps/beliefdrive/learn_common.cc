#include "learn_common.h"

#include <cstdio>

#include <fmt/format.h>

#include "progress.h"

namespace beliefdrive::app {

void RunTrain(learn::TrainRecipeOptions o) {
  ProgressBar bar;
  int epochs = 0;
  o.log = [&](const std::string& line) {
    bar.Finish();
    std::fprintf(stderr, "%s\n", line.c_str());
  };
  o.on_batch = [&](int epoch, int64_t done, int64_t total, double running) {
    bar.Update(epoch + static_cast<double>(done) / static_cast<double>(total), epochs,
               fmt::format("epoch {}/{}  {}/{} trajectories  running loss {:.3f}", epoch + 1, epochs, done, total,
                           running));
  };
  o.on_epoch = [&](const learn::EpochSummary& e) {
    // One permanent line per epoch (the bar above is redrawn in place on a terminal).
    bar.Finish();
    std::fprintf(stderr,
                 "epoch %d/%d  lr %.3g  train loss %.3f  validation loss mean %.3f median %.3f (NLL alone %.3f)  %.1f s\n",
                 e.epoch + 1, epochs, e.lr, e.train_loss, e.val_loss, e.val_median, e.val_nll, e.seconds);
  };
  // The epoch count for the bar: the override or the config's.
  epochs = o.epochs > 0 ? o.epochs : learn::LoadModelConfigYaml(o.model_config).training.epochs;
  const learn::TrainRecipeResult r = learn::RunTrainRecipe(o);
  bar.Finish();
  if (r.wrote_model)
    std::printf("wrote %s (%s; %s)\n", o.out.c_str(), r.config.name.c_str(), r.summary.BriefReport().c_str());
  else
    std::printf("rank %d of %d done (%s); rank 0 writes %s\n", o.distributed.rank, o.distributed.world_size,
                r.summary.BriefReport().c_str(), o.out.c_str());
}

void RunEval(learn::EvalRecipeOptions o) {
  o.log = [](const std::string& line) { std::printf("%s\n", line.c_str()); };
  learn::RunEvalRecipe(o);
}

}  // namespace beliefdrive::app
