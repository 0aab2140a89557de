// The encoder trainer (`relnwm encoder train`): fits a DINOv3-layout ViT (train/vit_torch.hpp) of
// any engine::VitConfig to posed frames, so that the planner's own energy — 1 − the mean cosine of
// the pooled patch grid — is small between views of one place and rises with distance and heading
// difference (docs/design/encoder-training.md).
//
// Objectives, weighted and summed:
//  - place: a soft-target contrastive loss on the batch's similarity matrix S_ij = mean-cell cosine
//    of the pooled grids, logits S/τ; the target of row i is the pose kernel
//    exp(−d²/2σ_d² − Δψ²/2σ_ψ²) over the views of its frame group (views that share an odometry
//    frame), 0 across groups. Each anchor comes with a positive (≤ positive_radius_m and
//    ≤ positive_heading_deg; a revisit — not within 2 frames of the same run — where there is one)
//    and a look-alike hard negative (same group,
//    ≥ negative_radius_m, heading within negative_heading_deg of the anchor's).
//  - distill: mean over cells of 1 − cos(P·student, teacher) against a teacher's pooled states
//    (P: a linear projection trained with it and dropped at export; identity when widths agree).
// Poses are used in training only. Validation: the near-below-far ordering (AUC) and the arrival
// precision at 60 % recall of the energy on held-out frame groups.
//
//   PlaceFrames data = ...;                         // decoded, resized frames with poses (the CLI reads a GNM dataset)
//   EncoderTrainJob job{.vit = cfg, .train = tc, .data = &data, .out = "encoder.safetensors"};
//   EncoderTrainResult r = run_encoder_training(job);   // + encoder.ckpt, encoder.history.csv
//
// Include only from train code and tests: this header pulls in libtorch.
#pragma once

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#include <torch/torch.h>
#pragma GCC diagnostic pop

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"

namespace relnwm::train {

struct EncoderTrainConfig {
  int steps = 3000;
  int batch = 32;             // anchors per step; each brings a positive and a hard negative (3·batch views)
  double lr = 5e-4;
  double min_lr = 1e-5;
  double weight_decay = 0.05;
  double beta1 = 0.9;
  double beta2 = 0.999;
  int warmup_steps = 200;
  double clip = 1.0;
  std::uint64_t seed = 0;
  int image_size = 112;       // training (and run-time) input side
  int pool = 2;               // the planner's pooling of the patch grid (the world model's state_pool)
  // place supervision
  double place_weight = 1.0;
  double temperature = 0.1;
  double sigma_m = 0.5;            // pose kernel widths of the soft targets
  double sigma_heading_deg = 30;
  double positive_radius_m = 0.5;
  double positive_heading_deg = 30;
  double negative_radius_m = 2.0;
  double negative_heading_deg = 45;
  // distillation (needs teacher states in the data)
  double distill_weight = 0.0;
  // photometric augmentation: brightness, contrast and saturation factors in [1 − a, 1 + a]
  double color_jitter = 0.2;
  // validation
  double val_fraction = 0.1;       // frame groups held out
  int val_every = 250;
  int val_max_frames = 1500;       // validation frames (strided over the held-out groups)
  int checkpoint_every = 250;
  int log_every = 25;
  int threads = 0;
  std::string device = "cpu";

  template <class V>
  void visit(V& v) {
    v("steps", steps, "optimizer steps");
    v("batch", batch, "anchors per step (each with a positive and a hard negative: 3 x batch views)");
    v("lr", lr, "peak learning rate (AdamW)");
    v("min_lr", min_lr, "learning rate at the end of the cosine decay");
    v("weight_decay", weight_decay, "AdamW decoupled weight decay");
    v("beta1", beta1, "AdamW beta1");
    v("beta2", beta2, "AdamW beta2");
    v("warmup_steps", warmup_steps, "linear warm-up steps");
    v("clip", clip, "clip the global gradient norm to this; 0 = off");
    v("seed", seed, "seed of the init, the sampling and the validation split");
    v("image_size", image_size, "input side in pixels (a multiple of the patch size; the run-time size)");
    v("pool", pool, "average-pool factor of the patch grid before comparing (the world model's state_pool)");
    v("place_weight", place_weight, "weight of the place (pose) objective");
    v("temperature", temperature, "softmax temperature of the place objective");
    v("sigma_m", sigma_m, "pose kernel: distance scale (metres)");
    v("sigma_heading_deg", sigma_heading_deg, "pose kernel: heading scale (degrees)");
    v("positive_radius_m", positive_radius_m, "an anchor's positive is within this distance");
    v("positive_heading_deg", positive_heading_deg, "... and within this heading difference");
    v("negative_radius_m", negative_radius_m, "an anchor's hard negative is at least this far, in its frame group");
    v("negative_heading_deg", negative_heading_deg, "... facing within this of the anchor's heading (look-alike)");
    v("distill_weight", distill_weight, "weight of the distillation objective (needs --teacher)");
    v("color_jitter", color_jitter, "brightness, contrast and saturation factors drawn from [1 - a, 1 + a]");
    v("val_fraction", val_fraction, "fraction of frame groups held out for validation");
    v("val_every", val_every, "validate every K steps (and at the end)");
    v("val_max_frames", val_max_frames, "at most this many validation frames (strided); 0 = all");
    v("checkpoint_every", checkpoint_every, "write the checkpoint every K steps; 0 = at the end only");
    v("log_every", log_every, "steps between log lines when stderr is not a terminal");
    v("threads", threads, "torch intra-op threads; 0 = torch's default");
    v("device", device, "cpu | cuda");
  }
  void validate() const;
};

/// Posed frames in memory: square RGB images at the training size with their poses.
struct PlaceFrames {
  struct Frame {
    float x = 0, y = 0, yaw = 0;      // metres, radians, in the frame group's odometry frame
    std::uint32_t trajectory = 0;     // index into trajectory_names
    std::uint32_t group = 0;          // frames of one group share an odometry frame
    std::uint32_t index = 0;          // frame number in its trajectory
  };
  int size = 0;                       // image side
  std::vector<std::uint8_t> pixels;   // [N, 3, size, size] planar RGB (the engine's antialiased resize)
  std::vector<Frame> frames;
  std::vector<std::string> trajectory_names;
  std::vector<std::string> group_names;
  // distillation targets, or empty: [N, teacher_tokens, teacher_dim] pooled teacher states as fp16 bits
  std::vector<std::uint16_t> teacher;
  int teacher_tokens = 0, teacher_dim = 0;
  std::string teacher_id;

  std::size_t count() const { return frames.size(); }
  /// Throws relnwm::Error when the sizes disagree.
  void check() const;
};

/// One line of the history. val_* are NaN where no validation ran.
struct EncoderHistoryRow {
  int step = 0;
  double train_loss = 0, place_loss = 0, distill_loss = 0;
  double val_auc = 0;             // share of (near ≤ 0.5 m, far > 2 m) pairs with E_near < E_far
  double val_precision = 0;       // precision (within 1 m) at the threshold that recalls 60 % of views ≤ 0.5 m
  double val_near_energy = 0;     // median energy of views ≤ 0.5 m
  double val_far_energy = 0;      // median energy of views > 2 m
  double lr = 0;
};

struct EncoderValidation {
  double auc = 0, precision = 0, near_energy = 0, far_energy = 0;
  std::size_t near_pairs = 0, far_pairs = 0;
};

struct EncoderTrainJob {
  engine::VitConfig vit;
  EncoderTrainConfig train;
  const PlaceFrames* data = nullptr;
  std::string data_path;      // recorded in the recipe
  std::string out;            // encoder file; <stem>.ckpt and <stem>.history.csv beside it
  std::string resume;
  std::string init;           // start from these encoder weights (fine-tuning) instead of a fresh init
  std::string encoder_id;     // recorded as relnwm.encoder_id; "" = derived from the config and seed
  engine::DType storage = engine::DType::F16;
  int stop_after = 0;         // > 0: stop after this global step with a checkpoint and no export
  bool progress_bar = false;
  std::function<void(const std::vector<EncoderHistoryRow>&)> on_validation;
};

struct EncoderTrainResult {
  int steps = 0, total_steps = 0;
  EncoderValidation initial, final;
  double final_train_loss = 0;
  std::vector<EncoderHistoryRow> history;
  std::string model_path, checkpoint_path, csv_path;
  std::size_t train_frames = 0, val_frames = 0, train_groups = 0, val_groups = 0;
  std::string encoder_id;
};

EncoderTrainResult run_encoder_training(const EncoderTrainJob& job);

/// The validation figures of `patches` states: pooled, unit-cell states [N, M, D] of `frames`
/// (the held-out ones): for every frame as a goal, the other frames of its group facing within
/// 45° of it (frames of its own trajectory within 2 steps excluded).
EncoderValidation place_validation(const torch::Tensor& states, const std::vector<PlaceFrames::Frame>& frames);

/// Pooled unit-cell states [B, M, D] of patch tokens [B, g·g, D] (pool × pool average, then each
/// cell scaled to unit length): what the planner compares.
torch::Tensor pooled_unit_states(const torch::Tensor& patches, int grid, int pool);

}  // namespace relnwm::train
