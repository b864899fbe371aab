// `beliefdrive train`: trains one model variant on driving logs and exports the model file
// (docs/learning.md, "Pipeline").
#include <memory>

#include "commands.h"
#include "learn_common.h"

namespace beliefdrive::app {

void RegisterTrainCommand(CLI::App& app) {
  struct Options : learn::TrainRecipeOptions {
    bool no_calibrate = false;
  };
  auto opt = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("train", "Train a belief-dynamics model on driving logs");
  cmd->add_option("--data", opt->data, "Dataset directory (from 'generate') or CSV log; repeatable")->required();
  cmd->add_option("--model", opt->model_config, "Model variant YAML (configs/models/*.yaml)")->required();
  cmd->add_option("--out", opt->out, "Model file to write (e.g. models/bline.bdm)")->required();
  cmd->add_option("--epochs", opt->epochs, "Override training.epochs")->check(CLI::PositiveNumber);
  cmd->add_option("--batch", opt->batch, "Override training.batch")->check(CLI::PositiveNumber);
  cmd->add_option("--groups", opt->groups,
                  "Override training.groups: minibatches evaluated in one pass at the same parameters, then "
                  "stepped in order (docs/learning.md, \"Grouped minibatches\")")
      ->check(CLI::PositiveNumber);
  cmd->add_option("--lr", opt->lr, "Override training.lr")->check(CLI::PositiveNumber);
  cmd->add_option("--schedule", opt->schedule, "Override training.schedule (lr over the epochs)")
      ->check(CLI::IsMember({"constant", "step", "cosine"}));
  cmd->add_option("--seed", opt->seed, "Override training.seed (also the train/validation split)");
  cmd->add_option("--mapping", opt->mapping, "Column mapping YAML for logs not in the simulator format");
  cmd->add_option("--vehicle", opt->vehicle, "Initial fit constants YAML (default: the built-in RZR constants)");
  cmd->add_option("--horizon", opt->horizon_s, "Prediction horizon T [s]")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--stride", opt->stride_s, "Start-to-start distance of trajectories [s]")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--val-fraction", opt->val_fraction, "Episodes held out for validation")->capture_default_str()->check(CLI::Range(0.0, 0.9));
  cmd->add_option("--max-trajectories", opt->max_trajectories, "Use at most this many training trajectories (random subset by seed)");
  cmd->add_option("--threads", opt->threads, "LibTorch threads")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--workers", opt->workers,
                  "Threads that each take a share of every minibatch (one intra-op thread each)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--checkpoint", opt->checkpoint, "Checkpoint directory (written every epoch)");
  cmd->add_flag("--resume", opt->resume, "Continue from --checkpoint");
  cmd->add_option("--delay-epochs", opt->delay_epochs, "Epochs of the delay-model MSE fit before training (0: skip)")
      ->capture_default_str();
  cmd->add_flag("--no-calibrate", opt->no_calibrate, "Start from the config's noise scales (no noise calibration)");
  cmd->add_option("--coverage-target", opt->coverage_target,
                  "After training, scale the process noise to this validation coverage_95 (0: keep the NLL fit)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 0.999));
  cmd->add_flag("--float32", opt->float32, "Train in float32 (as training.float32: true; the model file stays float64)");
  cmd->add_flag("--float64", opt->float64, "Train in float64 (as training.float32: false; the presets train in float32)");
  cmd->add_option("--world-size", opt->distributed.world_size,
                  "Data-parallel processes (docs/learning.md, \"Distributed training\")")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--rank", opt->distributed.rank, "This process's rank, 0 .. world size - 1 (rank 0 writes the model)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--master", opt->distributed.master, "HOST:PORT where rank 0 serves the rendezvous")->capture_default_str();
  cmd->add_option("--address", opt->distributed.address,
                  "This machine's address the other ranks reach (default: the master's host for localhost, else "
                  "this host's name)");
  cmd->add_option("--dist-timeout", opt->distributed.timeout_s, "Rendezvous and collective timeout [s]")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->callback([opt] {
    learn::TrainRecipeOptions o = *opt;
    o.calibrate = !opt->no_calibrate;
    RunTrain(o);
  });
}

}  // namespace beliefdrive::app
