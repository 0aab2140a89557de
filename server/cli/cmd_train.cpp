// relnwm train: fits the world model to a feature cache (engine/train/trainer.hpp) and draws the
// loss history as a PNG next to the CSV. Built only with the trainer (RELNWM_HAVE_TRAINER); the
// plot lives here, not in engine/, because engine/ knows no OpenCV.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/feature_cache.hpp"
#include "engine/train/trainer.hpp"
#include "server/cli/args.hpp"
#include "server/cli/train_plot.hpp"

namespace relnwm::cli {

namespace {

/// Train loss (blue) and validation loss (red) on the log axis, validation cos8 (green) on [0, 1].
void plot_history(const std::vector<train::HistoryRow>& rows, const std::string& path) {
  std::vector<PlotSeries> s = {{"train loss", {200, 90, 20}, false, {}}, {"val loss", {40, 40, 210}, false, {}},
                               {"val cos8 (right axis)", {40, 160, 40}, true, {}}};
  for (const auto& r : rows) {
    s[0].points.push_back({static_cast<double>(r.step), r.train_loss});
    s[1].points.push_back({static_cast<double>(r.step), r.val_loss});
    s[2].points.push_back({static_cast<double>(r.step), r.val_cos8});
  }
  plot_series(s, path);
}

}  // namespace

int cmd_train(std::span<const std::string> argv) {
  ArgParser p("train --data CACHE --out MODEL.safetensors [--config model.json] [--train-config train.json] "
              "[--resume CKPT] [--steps N]",
              "Trains the world model on a feature cache (docs/feature-cache.md) and exports it. Next to MODEL it\n"
              "writes the checkpoint <stem>.ckpt (resume with --resume), the loss history <stem>.history.csv and\n"
              "its plot <stem>.history.png.");
  p.option("data", "CACHE", "feature cache directory (cache.json + one .safetensors per trajectory)")
      .option("out", "MODEL", "model file to write (.safetensors)")
      .option("config", "FILE", "world model hyper-parameters (JSON); data fields come from the cache")
      .option("train-config", "FILE", "training recipe (JSON, keys below)")
      .option("resume", "CKPT", "continue from a checkpoint of the same model and recipe")
      .option("steps", "N", "override the recipe's steps")
      .option("stop-after", "N", "stop after global step N with a checkpoint and no model file (for resuming)")
      .option("device", "cpu|cuda", "override the recipe's device")
      .option("threads", "N", "override the recipe's torch threads")
      .flag("no-progress", "plain log lines even on a terminal")
      .epilog("training recipe keys (train.json):\n" + config::describe<train::TrainConfig>("") +
              "\nmodel keys (model.json):\n" + config::describe<engine::WorldModelConfig>(""));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  train::TrainJob job;
  job.data_path = a.get("data");
  job.out = a.get("out");
  config::Json model_json;
  if (auto f = a.maybe("config")) {
    model_json = config::load_file(*f);
    try {
      job.model = config::from_json<engine::WorldModelConfig>(model_json, "");
    } catch (const Error& e) {
      throw e.with_context(*f);
    }
  }
  if (auto f = a.maybe("train-config")) {
    try {
      job.train = config::from_json<train::TrainConfig>(config::load_file(*f), "");
    } catch (const Error& e) {
      throw e.with_context(*f);
    }
  }
  if (a.has("steps")) job.train.steps = static_cast<int>(a.get_int("steps", 1, 1'000'000'000));
  if (a.has("stop-after")) job.stop_after = static_cast<int>(a.get_int("stop-after", 1, 1'000'000'000));
  if (a.has("threads")) job.train.threads = static_cast<int>(a.get_int("threads", 1, 1024));
  if (auto d = a.maybe("device")) {
    if (*d != "cpu" && *d != "cuda") throw UsageError("--device: expected cpu or cuda, got '" + *d + "'");
    job.train.device = *d;
  }
  if (auto r = a.maybe("resume")) job.resume = *r;
  job.train.validate();

  const auto cache = engine::FeatureCache::open(job.data_path);
  job.data = &cache;
  job.model = train::model_config_for(cache.info(), job.model, model_json);
  job.progress_bar = !a.has("no-progress") && ::isatty(STDERR_FILENO);
  const std::string png = history_png_path_for(job.out);
  job.on_validation = [&](const std::vector<train::HistoryRow>& rows) {
    try {
      plot_history(rows, png);
    } catch (const Error& e) {
      log::warn("train_plot_failed").kv("error", e.what());
    }
  };
  const train::TrainResult r = train::run_training(job);
  plot_history(r.history, png);
  std::printf("trained %d/%d steps on %zu windows (%zu validation)\n", r.steps, r.total_steps, r.train_windows,
              r.val_windows);
  std::printf("validation loss %.6g -> %.6g, validation cos8 %.4f -> %.4f, train loss %.6g\n", r.initial_val_loss,
              r.final_val_loss, r.initial_val_cos8, r.final_val_cos8, r.final_train_loss);
  if (!r.model_path.empty()) std::printf("model %s\n", r.model_path.c_str());
  std::printf("checkpoint %s\nhistory %s\nplot %s\n", r.checkpoint_path.c_str(), r.csv_path.c_str(), png.c_str());
  return 0;
}

}  // namespace relnwm::cli
