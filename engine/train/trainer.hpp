// The world-model trainer (../shared/spec/world-model.md §4): windows of T context states, N future
// states and the N ground-truth actions from a feature cache (engine/feature_cache.hpp), an
// autoregressive N-step rollout with gradients through it, loss (1/N)Σ_k (L_cos + λ L_mse), AdamW
// with linear warm-up and cosine decay, gradient clipping, validation, checkpoints that resume
// bit-identically, a loss-history CSV and an exported model file that carries the recipe.
//
//   auto cache = engine::FeatureCache::open("features/");
//   TrainJob job{.model = model_cfg, .train = train_cfg, .data = &cache, .data_path = "features/",
//                .out = "wm.safetensors"};
//   TrainResult r = run_training(job);   // writes wm.safetensors, wm.ckpt, wm.history.csv
//
// Include only from train code and tests: this header pulls in libtorch.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/feature_cache.hpp"
#include "engine/world_model.hpp"

namespace relnwm::train {

struct TrainConfig {
  int steps = 0;         // > 0: this many optimizer steps; 0: `epochs` passes over the training windows
  int epochs = 10;
  int batch = 64;
  int rollout_steps = 8;  // N
  double lambda = 0.1;    // weight of L_mse
  double lr = 3e-4;
  double min_lr = 0.0;    // the cosine decays from lr to this
  double weight_decay = 0.05;
  double beta1 = 0.9;
  double beta2 = 0.95;
  int warmup_steps = 500;
  double clip = 1.0;      // max global gradient norm; 0 = off
  std::uint64_t seed = 0;
  double val_fraction = 0.1;
  int val_every = 0;        // validate every K steps; 0 = once per epoch (and always at the end)
  int val_max_windows = 2048;  // validation windows (evenly strided over all of them); 0 = all
  int checkpoint_every = 1000;  // steps; 0 = only at the end
  int log_every = 50;           // steps between plain log lines (non-TTY)
  int threads = 0;              // torch intra-op threads; 0 = torch's default
  std::string device = "cpu";   // cpu | cuda

  template <class V>
  void visit(V& v) {
    v("steps", steps, "optimizer steps; 0 = run `epochs` epochs");
    v("epochs", epochs, "passes over the training windows when steps = 0");
    v("batch", batch, "windows per optimizer step");
    v("rollout_steps", rollout_steps, "N: autoregressive steps per window (gradients flow through all)");
    v("lambda", lambda, "weight of the MSE term: loss = mean_k (L_cos + lambda L_mse)");
    v("lr", lr, "peak learning rate (AdamW)");
    v("min_lr", min_lr, "learning rate at the end of the cosine decay");
    v("weight_decay", weight_decay, "AdamW decoupled weight decay");
    v("beta1", beta1, "AdamW beta1");
    v("beta2", beta2, "AdamW beta2");
    v("warmup_steps", warmup_steps, "linear warm-up steps from 0 to lr");
    v("clip", clip, "clip the global gradient norm to this; 0 = off");
    v("seed", seed, "seed of the init, the data order and the split");
    v("val_fraction", val_fraction, "fraction of trajectories held out for validation (by trajectory)");
    v("val_every", val_every, "validate every K steps; 0 = every epoch");
    v("val_max_windows", val_max_windows, "at most this many validation windows (strided); 0 = all");
    v("checkpoint_every", checkpoint_every, "write the checkpoint every K steps; 0 = at the end only");
    v("log_every", log_every, "steps between log lines when stderr is not a terminal");
    v("threads", threads, "torch intra-op threads; 0 = torch's default");
    v("device", device, "cpu | cuda");
  }
  /// Throws relnwm::Error naming the first invalid field.
  void validate() const;
};

/// One row of the loss history (also a line of the CSV). val_* are NaN where no validation ran.
struct HistoryRow {
  int step = 0;
  double train_loss = 0;  // mean over the steps since the previous row
  double val_loss = 0;
  double val_cos8 = 0;    // mean cosine similarity of the 8th predicted state (or the N-th, N < 8)
  double lr = 0;
};

struct TrainJob {
  engine::WorldModelConfig model;  // architecture; its data fields must agree with the cache
  TrainConfig train;
  const engine::FeatureCache* data = nullptr;
  std::string data_path;   // recorded in the recipe
  std::string out;         // model file; the checkpoint and CSV go next to it (<stem>.ckpt, <stem>.history.csv)
  std::string resume;      // checkpoint to continue from ("" = fresh start)
  int stop_after = 0;      // > 0: stop (checkpoint, no export) after this global step, as if interrupted
  bool progress_bar = false;  // a \r progress line on stderr instead of log lines
  /// Called after every validation with the whole history (the CLI redraws its plot here).
  std::function<void(const std::vector<HistoryRow>&)> on_validation;
};

struct TrainResult {
  int steps = 0;             // global steps done
  int total_steps = 0;
  double initial_val_loss = 0;  // before the first step (the untrained model: "no change")
  double initial_val_cos8 = 0;
  double final_val_loss = 0;
  double final_val_cos8 = 0;
  double final_train_loss = 0;
  std::vector<HistoryRow> history;
  std::string model_path, checkpoint_path, csv_path;  // model_path empty when stopped early
  std::size_t train_windows = 0, val_windows = 0;
};

/// The model config for a cache: `base` with the cache's data fields (grid, state_pool, state_dim,
/// encoder_id, metric_waypoint_spacing, frame_rate_hz). Throws relnwm::Error if `explicit_json`
/// (the user's model JSON, may be null) sets one of them to a different value.
engine::WorldModelConfig model_config_for(const engine::FeatureCacheInfo& info, engine::WorldModelConfig base,
                                          const config::Json& explicit_json = {});

/// Trains (or resumes), writes the checkpoint, CSV and model file. Throws relnwm::Error.
TrainResult run_training(const TrainJob& job);

/// Path helpers: "<dir>/<stem>.ckpt" and "<dir>/<stem>.history.csv" for out "<dir>/<stem>.safetensors".
std::string checkpoint_path_for(const std::string& out);
std::string history_csv_path_for(const std::string& out);

}  // namespace relnwm::train
