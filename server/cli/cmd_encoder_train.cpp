// relnwm encoder train (relnwm-train encoder-train): reads a GNM-layout dataset with odometry into
// memory (frames decoded and resized as the navigator does at run time), optionally a teacher's
// pooled states, and runs the encoder trainer (engine/train/encoder_trainer.hpp).
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <mutex>
#include <thread>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/float16.hpp"
#include "engine/preprocess.hpp"
#include "engine/safetensors.hpp"
#include "engine/train/encoder_trainer.hpp"
#include "engine/vit_encoder.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/progress.hpp"
#include "server/cli/train_plot.hpp"

namespace relnwm::cli {

namespace {

// "trajectory": every trajectory has its own odometry frame; "prefix:SEP": trajectories whose names
// agree up to the last SEP share one (the simulator's w0003_t01 names with prefix:_t).
std::string group_of(const std::string& trajectory, const std::string& mode) {
  if (mode == "trajectory") return trajectory;
  const std::string sep = mode.substr(7);
  const auto at = trajectory.rfind(sep);
  return at == std::string::npos || at == 0 ? trajectory : trajectory.substr(0, at);
}

struct LoadedFrames {
  train::PlaceFrames frames;
  std::vector<std::string> paths;  // per frame, for the teacher pass
};

LoadedFrames load_frames(const std::string& dir, const std::string& split, const std::string& groups, int size, int threads,
                         double max_gap_m) {
  const auto ds = robot::GnmDataset::open(dir);
  std::vector<std::string> names = split == "all" ? ds.trajectories() : ds.split(split);
  if (names.empty()) throw Error(dir + ": split '" + split + "' lists no trajectory");
  LoadedFrames out;
  auto& f = out.frames;
  f.size = size;
  std::map<std::string, std::uint32_t> group_ids;
  std::size_t skipped = 0;
  for (const auto& name : names) {
    const auto t = ds.trajectory(name);
    const auto traj = static_cast<std::uint32_t>(f.trajectory_names.size());
    f.trajectory_names.push_back(name);
    const std::string g = group_of(name, groups);
    const auto [it, fresh] = group_ids.emplace(g, static_cast<std::uint32_t>(f.group_names.size()));
    if (fresh) f.group_names.push_back(g);
    for (int i = 0; i < t.frames; ++i) {
      const auto& p = t.poses[static_cast<std::size_t>(i)];
      // an odometry jump (a reset, a teleport) makes the poses around it meaningless for place labels
      if (i > 0 && max_gap_m > 0) {
        const auto& q = t.poses[static_cast<std::size_t>(i - 1)];
        if (std::hypot(p.x - q.x, p.y - q.y) > max_gap_m) ++skipped;
      }
      f.frames.push_back({static_cast<float>(p.x), static_cast<float>(p.y), static_cast<float>(p.yaw), traj, it->second,
                          static_cast<std::uint32_t>(i)});
      out.paths.push_back(t.frame_path(i));
    }
  }
  if (skipped) log::warn("encoder_train_odometry_jumps").kv("steps_over_max_gap", skipped).kv("max_gap_m", max_gap_m);
  const std::size_t n = f.frames.size(), frame = static_cast<std::size_t>(3) * size * size;
  f.pixels.resize(n * frame);
  std::atomic<std::size_t> next{0}, done{0};
  std::mutex error_mutex;
  std::string error;
  Progress progress("encoder train: loading frames", static_cast<long>(n), "frames");
  auto work = [&] {
    std::vector<float> planar, resized(frame);
    for (std::size_t i; (i = next++) < n;) {
      try {
        const auto img = robot::load_image(out.paths[i]);
        planar.resize(static_cast<std::size_t>(3) * img.width * img.height);
        const std::size_t hw = static_cast<std::size_t>(img.width) * img.height;
        for (std::size_t k = 0; k < hw; ++k)
          for (int c = 0; c < 3; ++c) planar[c * hw + k] = img.data[3 * k + c];
        engine::resize_bilinear_antialias(planar, 3, img.height, img.width, resized, size, size);
        std::uint8_t* dst = f.pixels.data() + i * frame;
        for (std::size_t k = 0; k < frame; ++k)
          dst[k] = static_cast<std::uint8_t>(std::lround(std::clamp(resized[k], 0.0f, 1.0f) * 255.0f));
      } catch (const Error& e) {
        std::lock_guard lock(error_mutex);
        if (error.empty()) error = e.what();
        next = n;
      }
      ++done;
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  std::thread reporter([&] {
    while (done < n && error.empty()) {
      progress.update(static_cast<long>(done.load()));
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
    }
  });
  work();
  for (auto& t : pool) t.join();
  reporter.join();
  if (!error.empty()) throw Error(error);
  progress.finish(std::to_string(n) + " frames of " + std::to_string(names.size()) + " trajectories, " +
                  std::to_string(f.group_names.size()) + " frame groups");
  return out;
}

// The teacher's patch grid of every frame, pooled to the student's pooled grid (side `cells`), fp16.
void add_teacher(LoadedFrames& lf, const std::string& weights, int teacher_size, int cells, int threads) {
  auto& f = lf.frames;
  const auto encoder = engine::VitEncoder::load(weights);
  const auto& tc = encoder.config();
  if (teacher_size % tc.patch_size) throw UsageError("--teacher-size: not a multiple of the teacher's patch size");
  const int grid = teacher_size / tc.patch_size;
  if (grid % cells)
    throw UsageError("--teacher-size: the teacher's " + std::to_string(grid) + "x" + std::to_string(grid) +
                     " grid does not pool to the student's " + std::to_string(cells) + "x" + std::to_string(cells));
  const int pool = grid / cells, dim = tc.embed_dim, m = cells * cells;
  const std::size_t n = f.count();
  f.teacher_tokens = m;
  f.teacher_dim = dim;
  f.teacher.resize(n * m * dim);
  {
    const auto file = engine::SafetensorsFile::open(weights);
    const auto id = file.metadata().find("relnwm.encoder_id");
    f.teacher_id = id != file.metadata().end() ? id->second : weights;
  }
  constexpr int kBatch = 8;
  engine::VitWorkspace ws(encoder, {.max_batch = kBatch, .max_height = teacher_size, .max_width = teacher_size, .threads = threads});
  const std::size_t frame = static_cast<std::size_t>(3) * teacher_size * teacher_size;
  std::vector<float> pixels(kBatch * frame), pooled(static_cast<std::size_t>(m) * dim);
  Progress progress("encoder train: teacher states", static_cast<long>(n), "frames");
  for (std::size_t b = 0; b < n; b += kBatch) {
    const int nb = static_cast<int>(std::min<std::size_t>(kBatch, n - b));
    for (int k = 0; k < nb; ++k) {
      const auto img = robot::load_image(lf.paths[b + k]);
      engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(k * frame, frame), teacher_size,
                             teacher_size);
    }
    encoder.forward(std::span(pixels).first(nb * frame), nb, teacher_size, teacher_size, ws);
    for (int k = 0; k < nb; ++k) {
      engine::pool_patch_grid(ws.patches(k), grid, grid, dim, pool, pooled);
      std::uint16_t* dst = f.teacher.data() + (b + k) * m * dim;
      for (std::size_t i = 0; i < pooled.size(); ++i) dst[i] = engine::f32_to_f16(pooled[i]);
    }
    progress.update(static_cast<long>(b + nb));
  }
  progress.finish(std::to_string(n) + " frames");
}

void plot(const std::vector<train::EncoderHistoryRow>& rows, const std::string& path) {
  std::vector<PlotSeries> s = {{"train loss", {200, 90, 20}, false, {}},
                               {"val AUC near<far (right)", {40, 160, 40}, true, {}},
                               {"val precision@60% recall (right)", {40, 40, 210}, true, {}}};
  for (const auto& r : rows) {
    s[0].points.push_back({static_cast<double>(r.step), r.train_loss});
    s[1].points.push_back({static_cast<double>(r.step), r.val_auc});
    s[2].points.push_back({static_cast<double>(r.step), r.val_precision});
  }
  plot_series(s, path);
}

}  // namespace

int cmd_encoder_train(std::span<const std::string> argv) {
  ArgParser p("encoder train --data DATASET --out ENCODER.safetensors [--config vit.json] [--train-config recipe.json] "
              "[--frame-groups trajectory|prefix:SEP] [--teacher W] [--resume CKPT]",
              "Trains a DINOv3-layout ViT encoder on a GNM-layout dataset with odometry: views of one place close in\n"
              "the planner's energy (1 - mean cosine of the pooled patch grid), others apart, the energy rising with\n"
              "distance and heading difference; optionally distilled from a teacher encoder. Exports HF-named\n"
              "safetensors that VitEncoder loads like the official weights. Next to ENCODER: <stem>.ckpt (resume with\n"
              "--resume), <stem>.history.csv and its plot <stem>.history.png. docs/design/encoder-training.md.");
  p.option("data", "DATASET", "GNM-layout dataset (docs/datasets.md)")
      .option("split", "NAME", "the dataset split to train on (validation holds out frame groups of it); all = every trajectory", "train")
      .option("out", "ENCODER", "encoder file to write (.safetensors)")
      .option("config", "FILE",
              "the ViT architecture (JSON, keys below); default: patch 8, width 192, depth 6 (with the recipe's default "
              "pool 2: 7 x 7 at 112 px); the shipped demo encoder is config/demo/encoder.json (patch 16, pool 1)")
      .option("train-config", "FILE", "training recipe (JSON, keys below)")
      .option("frame-groups", "MODE",
              "which trajectories share an odometry frame: trajectory (each its own: recorded runs) or prefix:SEP "
              "(names equal up to the last SEP: prefix:_t for relnwm dataset generate)",
              "trajectory")
      .option("teacher", "W", "teacher encoder weights for the distillation objective (e.g. the official DINOv3 ViT-S/16)")
      .option("teacher-size", "S", "the teacher's input size", "224")
      .option("init", "W", "start from these encoder weights (same architecture) instead of a fresh init")
      .option("encoder-id", "ID", "the relnwm.encoder_id to record (default: from the architecture, size, seed and steps)")
      .option("storage", "F32|F16|BF16", "tensor storage of the exported file", "F16")
      .option("max-odometry-gap", "M", "warn about consecutive poses further apart than this (odometry resets)", "2.0")
      .option("resume", "CKPT", "continue from a checkpoint of the same architecture")
      .option("steps", "N", "override the recipe's steps")
      .option("stop-after", "N", "stop after global step N with a checkpoint and no encoder file")
      .option("threads", "N", "override the recipe's torch threads (also the loaders' threads)")
      .flag("no-progress", "plain log lines even on a terminal")
      .epilog("training recipe keys (--train-config):\n" + config::describe<train::EncoderTrainConfig>("") +
              "\narchitecture keys (--config):\n" + config::describe<engine::VitConfig>(""));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  train::EncoderTrainJob job;
  // the default architecture: patch 8 at 112 px (14 x 14 grid, pooled 2 to 7 x 7 by the recipe's default),
  // width 192, depth 6; the shipped demo encoder (config/demo/encoder.json) is patch 16 with pool 1
  job.vit.patch_size = 8;
  job.vit.embed_dim = 192;
  job.vit.depth = 6;
  job.vit.num_heads = 3;
  job.vit.ffn_dim = 768;
  job.vit.num_registers = 4;
  if (auto f = a.maybe("config")) {
    try {
      job.vit = config::from_json<engine::VitConfig>(config::load_file(*f), "");
    } catch (const Error& e) {
      throw e.with_context(*f);
    }
  }
  if (auto f = a.maybe("train-config")) {
    try {
      job.train = config::from_json<train::EncoderTrainConfig>(config::load_file(*f), "");
    } catch (const Error& e) {
      throw e.with_context(*f);
    }
  }
  if (a.has("steps")) job.train.steps = static_cast<int>(a.get_int("steps", 1, 1'000'000'000));
  if (a.has("stop-after")) job.stop_after = static_cast<int>(a.get_int("stop-after", 1, 1'000'000'000));
  if (a.has("threads")) job.train.threads = static_cast<int>(a.get_int("threads", 1, 1024));
  if (auto r = a.maybe("resume")) job.resume = *r;
  if (auto r = a.maybe("init")) job.init = *r;
  if (auto r = a.maybe("encoder-id")) job.encoder_id = *r;
  const std::string storage = a.get("storage");
  if (storage == "F32") job.storage = engine::DType::F32;
  else if (storage == "F16") job.storage = engine::DType::F16;
  else if (storage == "BF16") job.storage = engine::DType::BF16;
  else throw UsageError("--storage: F32, F16 or BF16 (got '" + storage + "')");
  const std::string groups = a.get("frame-groups");
  if (groups != "trajectory" && !(groups.starts_with("prefix:") && groups.size() > 7))
    throw UsageError("--frame-groups: trajectory or prefix:SEP (got '" + groups + "')");
  job.train.validate();
  job.vit.validate();
  if (job.train.image_size % job.vit.patch_size)
    throw UsageError("image_size " + std::to_string(job.train.image_size) + " is not a multiple of patch_size " +
                     std::to_string(job.vit.patch_size));
  const int grid = job.train.image_size / job.vit.patch_size;
  if (grid % job.train.pool) throw UsageError("the patch grid " + std::to_string(grid) + " does not divide by pool");
  if (job.train.distill_weight > 0 && !a.has("teacher")) throw UsageError("distill_weight > 0 needs --teacher");

  job.data_path = a.get("data");
  job.out = a.get("out");
  const int threads = job.train.threads > 0 ? job.train.threads : default_threads();
  LoadedFrames lf = load_frames(job.data_path, a.get("split"), groups, job.train.image_size, threads,
                                std::stod(a.get("max-odometry-gap")));
  if (auto t = a.maybe("teacher"))
    add_teacher(lf, *t, static_cast<int>(a.get_int("teacher-size", 16, 4096)), grid / job.train.pool, threads);
  job.data = &lf.frames;
  job.progress_bar = !a.has("no-progress") && ::isatty(STDERR_FILENO);
  const std::string png = history_png_path_for(job.out);
  job.on_validation = [&](const std::vector<train::EncoderHistoryRow>& rows) {
    try {
      plot(rows, png);
    } catch (const Error& e) {
      log::warn("encoder_train_plot_failed").kv("error", e.what());
    }
  };
  const auto r = train::run_encoder_training(job);
  plot(r.history, png);
  std::printf("trained %d/%d steps on %zu frames of %zu frame groups (%zu validation frames of %zu groups)\n", r.steps,
              r.total_steps, r.train_frames, r.train_groups, r.val_frames, r.val_groups);
  std::printf("validation near-below-far AUC %.4f -> %.4f, precision at 60%% recall %.3f -> %.3f, median energy near %.3f far %.3f\n",
              r.initial.auc, r.final.auc, r.initial.precision, r.final.precision, r.final.near_energy, r.final.far_energy);
  if (!r.model_path.empty()) std::printf("encoder %s (encoder_id %s)\n", r.model_path.c_str(), r.encoder_id.c_str());
  std::printf("checkpoint %s\nhistory %s\nplot %s\n", r.checkpoint_path.c_str(), r.csv_path.c_str(), png.c_str());
  return 0;
}

}  // namespace relnwm::cli
