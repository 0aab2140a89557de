// relnwm train: fits the world model to a feature cache (engine/train/trainer.hpp) and draws the
// loss history as a PNG next to the CSV. Built only with the trainer (RELNWM_HAVE_TRAINER); the
// plot lives here, not in engine/, because engine/ knows no OpenCV.
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/feature_cache.hpp"
#include "engine/train/trainer.hpp"
#include "server/cli/args.hpp"

namespace relnwm::cli {

std::string history_png_path_for(const std::string& out) {
  std::filesystem::path p(out);
  if (p.extension() == ".safetensors") p.replace_extension();
  return p.string() + ".history.png";
}

/// Draws train loss (blue) and validation loss (red) on a log axis and validation cos8 (green, on
/// [0, 1], right axis) against the step. Writes `path` (PNG); throws relnwm::Error on failure.
void plot_history(const std::vector<train::HistoryRow>& rows, const std::string& path) {
  constexpr int W = 900, H = 520, left = 80, right = 70, top = 40, bottom = 60;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Scalar axis(60, 60, 60), grid(225, 225, 225), blue(200, 90, 20), red(40, 40, 210), green(40, 160, 40);
  double max_step = 1, lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (const auto& r : rows) {
    max_step = std::max(max_step, static_cast<double>(r.step));
    for (double v : {r.train_loss, r.val_loss})
      if (std::isfinite(v) && v > 0) {
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
  }
  if (!std::isfinite(lo)) lo = 1e-3, hi = 1;
  double llo = std::floor(std::log10(lo)), lhi = std::ceil(std::log10(hi));
  if (lhi <= llo) lhi = llo + 1;
  const int pw = W - left - right, ph = H - top - bottom;
  auto px = [&](double step) { return left + static_cast<int>(std::lround(pw * step / max_step)); };
  auto py_loss = [&](double v) { return top + static_cast<int>(std::lround(ph * (lhi - std::log10(v)) / (lhi - llo))); };
  auto py_cos = [&](double c) { return top + static_cast<int>(std::lround(ph * (1.0 - std::clamp(c, 0.0, 1.0)))); };
  const auto font = cv::FONT_HERSHEY_SIMPLEX;
  for (double e = llo; e <= lhi + 1e-9; e += 1) {
    const int y = py_loss(std::pow(10.0, e));
    cv::line(img, {left, y}, {W - right, y}, grid, 1);
    char buf[32];
    std::snprintf(buf, sizeof buf, "1e%+d", static_cast<int>(e));
    cv::putText(img, buf, {8, y + 5}, font, 0.45, axis, 1, cv::LINE_AA);
  }
  for (int i = 0; i <= 4; ++i) {
    const double c = i / 4.0;
    char buf[16];
    std::snprintf(buf, sizeof buf, "%.2f", c);
    cv::putText(img, buf, {W - right + 8, py_cos(c) + 5}, font, 0.45, green, 1, cv::LINE_AA);
  }
  for (int i = 0; i <= 5; ++i) {
    const double s = max_step * i / 5.0;
    const int x = px(s);
    cv::line(img, {x, top}, {x, H - bottom}, grid, 1);
    cv::putText(img, std::to_string(static_cast<long>(std::lround(s))), {x - 15, H - bottom + 20}, font, 0.45, axis, 1,
                cv::LINE_AA);
  }
  cv::rectangle(img, {left, top}, {W - right, H - bottom}, axis, 1);
  auto series = [&](auto value, auto py, bool log_axis, const cv::Scalar& color) {
    bool have = false;
    cv::Point prev;
    for (const auto& r : rows) {
      const double v = value(r);
      if (!std::isfinite(v) || (log_axis && v <= 0)) continue;
      const cv::Point p(px(r.step), py(v));
      if (have) cv::line(img, prev, p, color, 2, cv::LINE_AA);
      cv::circle(img, p, 2, color, -1, cv::LINE_AA);
      prev = p;
      have = true;
    }
  };
  series([](const train::HistoryRow& r) { return r.train_loss; }, py_loss, true, blue);
  series([](const train::HistoryRow& r) { return r.val_loss; }, py_loss, true, red);
  series([](const train::HistoryRow& r) { return r.val_cos8; }, py_cos, false, green);
  cv::putText(img, "train loss", {left + 10, top - 14}, font, 0.5, blue, 1, cv::LINE_AA);
  cv::putText(img, "val loss", {left + 120, top - 14}, font, 0.5, red, 1, cv::LINE_AA);
  cv::putText(img, "val cos8 (right axis)", {left + 215, top - 14}, font, 0.5, green, 1, cv::LINE_AA);
  cv::putText(img, "step", {left + pw / 2 - 15, H - 18}, font, 0.5, axis, 1, cv::LINE_AA);
  bool ok = false;
  try {
    ok = cv::imwrite(path, img);
  } catch (const cv::Exception& e) {
    throw Error(path + ": cannot write the plot: " + e.what());
  }
  if (!ok) throw Error(path + ": cannot write the plot");
}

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
