#include "engine/train/trainer.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <map>

#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/rng.hpp"
#include "engine/se2.hpp"
#include "engine/train/train_step.hpp"
#include "engine/train/train_util.hpp"
#include "engine/train/world_model_torch.hpp"

namespace relnwm::train {

namespace fs = std::filesystem;
using engine::FeatureCache;
using engine::WorldModelConfig;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kCosHorizon = 8;  // validation reports the cosine similarity of the 8th predicted state
constexpr const char* kCheckpointFormat = "relnwm-train-checkpoint/1";

struct Window {
  std::uint32_t traj;
  std::uint32_t start;  // first context frame
};

// Windows of `frames_needed` consecutive frames of the given trajectories, in (trajectory, start) order.
std::vector<Window> windows_of(const FeatureCache& c, const std::vector<std::size_t>& trajs, int frames_needed) {
  std::vector<Window> w;
  for (std::size_t t : trajs) {
    const int n = c.trajectories()[t].frames;
    for (int s = 0; s + frames_needed <= n; ++s) w.push_back({static_cast<std::uint32_t>(t), static_cast<std::uint32_t>(s)});
  }
  return w;
}

// The normalised actions a_t = between(pose_t, pose_{t+1}) of every trajectory: [frames-1, 3].
std::vector<std::vector<float>> actions_of(const FeatureCache& c) {
  const double spacing = c.info().metric_waypoint_spacing;
  std::vector<std::vector<float>> out(c.trajectories().size());
  for (std::size_t i = 0; i < out.size(); ++i) {
    const auto p = c.poses(i);
    auto& a = out[i];
    a.resize(p.size() > 0 ? 3 * (p.size() - 1) : 0);
    for (std::size_t k = 0; k + 1 < p.size(); ++k) {
      const engine::Pose2 d = engine::between(p[k], p[k + 1]);
      a[3 * k] = static_cast<float>(d.x / spacing);
      a[3 * k + 1] = static_cast<float>(d.y / spacing);
      a[3 * k + 2] = static_cast<float>(engine::wrap_angle(d.theta));
    }
  }
  return out;
}

struct Batch {
  torch::Tensor history;  // [B, T, M, Ds]
  torch::Tensor future;   // [B, H, M, Ds]
  torch::Tensor actions;  // [B, H, 3]
};

Batch make_batch(const FeatureCache& c, const std::vector<std::vector<float>>& actions, const std::vector<Window>& windows,
                 std::span<const std::size_t> picks, int T, int H, const torch::Device& device) {
  const auto B = static_cast<std::int64_t>(picks.size());
  const std::int64_t M = c.info().state_tokens(), Ds = c.info().state_dim;
  const std::size_t frame = c.frame_size();
  auto states = torch::empty({B, T + H, M, Ds}, torch::kFloat32);
  auto acts = torch::empty({B, H, 3}, torch::kFloat32);
  float* sp = states.data_ptr<float>();
  float* ap = acts.data_ptr<float>();
  for (std::int64_t b = 0; b < B; ++b) {
    const Window w = windows[picks[static_cast<std::size_t>(b)]];
    c.read_states(w.traj, static_cast<int>(w.start), T + H,
                  std::span<float>(sp + static_cast<std::size_t>(b) * (T + H) * frame, static_cast<std::size_t>(T + H) * frame));
    const auto& a = actions[w.traj];
    for (int k = 0; k < H; ++k)
      for (int d = 0; d < 3; ++d) ap[(b * H + k) * 3 + d] = a[3 * (w.start + T - 1 + k) + d];
  }
  if (device != torch::Device(torch::kCPU)) {
    states = states.to(device);
    acts = acts.to(device);
  }
  return {states.narrow(1, 0, T), states.narrow(1, T, H), acts};
}

// Per-step loss terms of a rollout: 1 − cos and the squared norm over channels, [B, H, M] each.
struct Terms {
  torch::Tensor one_minus_cos, sqnorm;
};
Terms loss_terms(const torch::Tensor& pred, const torch::Tensor& target) {
  return {1.0 - torch::cosine_similarity(pred, target, /*dim=*/-1, /*eps=*/1e-8),
          (pred - target).pow(2).sum(-1)};
}

// (1/N) Σ_k (L_cos^(k) + λ L_mse^(k)); every step has the same number of tokens, so this is the
// mean over (B, k, i) of (1 − cos) + λ ‖·‖².
torch::Tensor total_loss(const Terms& t, double lambda) { return t.one_minus_cos.mean() + lambda * t.sqnorm.mean(); }

double learning_rate(const TrainConfig& c, int step, int total) {  // step: 0-based index of the step taken
  return cosine_lr(c.lr, c.min_lr, c.warmup_steps, step, total);
}

// The data order: epoch e is a Fisher-Yates permutation of the training windows drawn from
// Rng(seed, 1'000'000 + e), so the windows of a step are a function of (seed, step) alone.
class Order {
 public:
  Order(std::size_t n, std::uint64_t seed) : n_(n), seed_(seed) {}
  std::size_t at(std::uint64_t global_index) {
    const std::uint64_t epoch = global_index / n_;
    if (epoch != epoch_ || perm_.empty()) {
      perm_.resize(n_);
      for (std::size_t i = 0; i < n_; ++i) perm_[i] = i;
      engine::Rng rng(seed_, 1'000'000 + epoch);
      for (std::size_t i = n_ - 1; i > 0; --i) std::swap(perm_[i], perm_[rng.next_u64() % (i + 1)]);
      epoch_ = epoch;
    }
    return perm_[global_index % n_];
  }

 private:
  std::size_t n_;
  std::uint64_t seed_;
  std::uint64_t epoch_ = 0;
  std::vector<std::size_t> perm_;
};

struct Validation {
  double loss = kNaN, cos8 = kNaN;
};

Validation validate(WorldModelTorch& model, const FeatureCache& c, const std::vector<std::vector<float>>& actions,
                    const std::vector<Window>& windows, const std::vector<std::size_t>& picks, const TrainConfig& cfg,
                    int T, int Hv, const torch::Device& device) {
  if (picks.empty()) return {};
  torch::NoGradGuard no_grad;
  const int N = cfg.rollout_steps, k_cos = std::min(kCosHorizon, Hv) - 1;
  double loss_sum = 0, cos_sum = 0;
  for (std::size_t b0 = 0; b0 < picks.size(); b0 += static_cast<std::size_t>(cfg.batch)) {
    const std::size_t nb = std::min<std::size_t>(static_cast<std::size_t>(cfg.batch), picks.size() - b0);
    const Batch batch = make_batch(c, actions, windows, std::span(picks).subspan(b0, nb), T, Hv, device);
    const auto pred = model.rollout(batch.history, batch.actions);
    const Terms t = loss_terms(pred.narrow(1, 0, N), batch.future.narrow(1, 0, N));
    loss_sum += total_loss(t, cfg.lambda).item<double>() * static_cast<double>(nb);
    const auto cos = torch::cosine_similarity(pred.select(1, k_cos), batch.future.select(1, k_cos), -1, 1e-8);
    cos_sum += cos.mean().item<double>() * static_cast<double>(nb);
  }
  const auto n = static_cast<double>(picks.size());
  return {loss_sum / n, cos_sum / n};
}

void write_csv(const std::string& path, const std::vector<HistoryRow>& rows) {
  std::vector<std::vector<double>> out;
  for (const auto& r : rows) out.push_back({static_cast<double>(r.step), r.train_loss, r.val_loss, r.val_cos8, r.lr});
  write_csv_atomic(path, "step,train_loss,val_loss,val_cos8,lr", out);
}

torch::Tensor history_tensor(const std::vector<HistoryRow>& rows) {
  auto t = torch::empty({static_cast<std::int64_t>(rows.size()), 5}, torch::kFloat64);
  auto a = t.accessor<double, 2>();
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const auto k = static_cast<std::int64_t>(i);
    a[k][0] = rows[i].step;
    a[k][1] = rows[i].train_loss;
    a[k][2] = rows[i].val_loss;
    a[k][3] = rows[i].val_cos8;
    a[k][4] = rows[i].lr;
  }
  return t;
}

std::vector<HistoryRow> history_rows(const torch::Tensor& t) {
  std::vector<HistoryRow> rows(static_cast<std::size_t>(t.size(0)));
  auto a = t.accessor<double, 2>();
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const auto k = static_cast<std::int64_t>(i);
    rows[i] = {static_cast<int>(a[k][0]), a[k][1], a[k][2], a[k][3], a[k][4]};
  }
  return rows;
}

struct TrainState {
  int step = 0;
  std::vector<HistoryRow> history;
  double acc_sum = 0;  // train loss since the last history row
  int acc_n = 0;
  Validation initial;
};

std::string architecture_json(const WorldModelConfig& c) { return config::to_json(c).dump(); }

void save_checkpoint(const std::string& path, WorldModelTorch& model, torch::optim::AdamW& opt, const TrainState& s,
                     const WorldModelConfig& mc, const TrainConfig& tc) {
  torch::serialize::OutputArchive archive;
  torch::serialize::OutputArchive m, o;
  model.save(m);
  opt.save(o);
  archive.write("model", m);
  archive.write("optimizer", o);
  archive.write("format", c10::IValue(std::string(kCheckpointFormat)));
  archive.write("model_config", c10::IValue(architecture_json(mc)));
  archive.write("train_config", c10::IValue(config::to_json(tc).dump()));
  archive.write("step", torch::tensor(static_cast<std::int64_t>(s.step)));
  archive.write("history", history_tensor(s.history));
  archive.write("acc", torch::tensor({s.acc_sum, static_cast<double>(s.acc_n), s.initial.loss, s.initial.cos8},
                                     torch::kFloat64));
  save_torch_rng(archive);
  save_archive_atomic(archive, path);
}

TrainState load_checkpoint(const std::string& path, WorldModelTorch& model, torch::optim::AdamW& opt,
                           const WorldModelConfig& mc, const TrainConfig& tc) {
  if (!fs::exists(path)) throw Error(path + ": no such checkpoint");
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path);
  } catch (const c10::Error& e) {
    throw Error(path + ": not a readable checkpoint: " + e.what_without_backtrace());
  }
  TrainState s;
  try {
    c10::IValue v;
    archive.read("format", v);
    if (!v.isString() || v.toStringRef() != kCheckpointFormat)
      throw Error(std::string("format is not ") + kCheckpointFormat);
    archive.read("model_config", v);
    if (!v.isString() || v.toStringRef() != architecture_json(mc))
      throw Error("was trained with model config " + (v.isString() ? v.toStringRef() : std::string("?")) +
                  ", not this run's " + architecture_json(mc));
    archive.read("train_config", v);
    if (v.isString() && v.toStringRef() != config::to_json(tc).dump())
      log::warn("train_resume_recipe_changed")
          .kv("checkpoint", path)
          .kv("was", v.toStringRef())
          .kv("now", config::to_json(tc).dump());
    torch::serialize::InputArchive m, o;
    archive.read("model", m);
    archive.read("optimizer", o);
    model.load(m);
    opt.load(o);
    // a fresh tensor per read: read() into a defined tensor would set_() it, keeping its dtype
    auto read_tensor = [&](const char* key) {
      torch::Tensor t;
      archive.read(key, t);
      return t;
    };
    s.step = static_cast<int>(read_tensor("step").item<std::int64_t>());
    s.history = history_rows(read_tensor("history").to(torch::kFloat64));
    const auto acc = read_tensor("acc").to(torch::kFloat64);
    auto a = acc.accessor<double, 1>();
    s.acc_sum = a[0];
    s.acc_n = static_cast<int>(a[1]);
    s.initial = {a[2], a[3]};
    load_torch_rng(archive);
  } catch (const c10::Error& e) {
    throw Error(path + ": " + e.what_without_backtrace());
  } catch (const Error& e) {
    throw e.with_context(path);
  }
  return s;
}

}  // namespace

void TrainConfig::validate() const {
  if (steps < 0) throw Error("steps: must be >= 0");
  if (steps == 0 && epochs < 1) throw Error("epochs: must be >= 1 when steps = 0");
  if (batch < 1) throw Error("batch: must be >= 1");
  if (rollout_steps < 1) throw Error("rollout_steps: must be >= 1");
  if (!(lambda >= 0)) throw Error("lambda: must be >= 0");
  if (!(lr > 0)) throw Error("lr: must be > 0");
  if (!(min_lr >= 0 && min_lr <= lr)) throw Error("min_lr: must be in [0, lr]");
  if (!(weight_decay >= 0)) throw Error("weight_decay: must be >= 0");
  if (!(beta1 >= 0 && beta1 < 1)) throw Error("beta1: must be in [0, 1)");
  if (!(beta2 >= 0 && beta2 < 1)) throw Error("beta2: must be in [0, 1)");
  if (warmup_steps < 0) throw Error("warmup_steps: must be >= 0");
  if (!(clip >= 0)) throw Error("clip: must be >= 0");
  if (!(val_fraction >= 0 && val_fraction < 1)) throw Error("val_fraction: must be in [0, 1)");
  if (val_every < 0) throw Error("val_every: must be >= 0");
  if (val_max_windows < 0) throw Error("val_max_windows: must be >= 0");
  if (checkpoint_every < 0) throw Error("checkpoint_every: must be >= 0");
  if (log_every < 1) throw Error("log_every: must be >= 1");
  if (threads < 0) throw Error("threads: must be >= 0");
  if (device != "cpu" && device != "cuda") throw Error("device: expected cpu or cuda, got '" + device + "'");
}

double train_step(WorldModelTorch& model, torch::optim::AdamW& opt, const torch::Tensor& history,
                  const torch::Tensor& actions, const torch::Tensor& future, const TrainConfig& cfg, int step) {
  const auto pred = model.rollout(history, actions);
  const auto loss = total_loss(loss_terms(pred, future), cfg.lambda);
  // checked before backward: a non-finite loss gives non-finite gradients, and AdamW would write
  // them into the weights and the moments
  const double lv = loss.item<double>();
  if (!std::isfinite(lv)) {
    const bool bad_input = !torch::isfinite(history).all().item<bool>() || !torch::isfinite(future).all().item<bool>() ||
                           !torch::isfinite(actions).all().item<bool>();
    throw Error("train: the loss is " + std::to_string(lv) + " at step " + std::to_string(step) + " (" +
                (bad_input ? "the batch holds non-finite states or actions: check the feature cache"
                           : "the batch is finite: the model diverged") +
                "); step " + std::to_string(step) + " was not applied");
  }
  opt.zero_grad();
  loss.backward();
  if (cfg.clip > 0) torch::nn::utils::clip_grad_norm_(model.parameters(), cfg.clip);
  opt.step();
  return lv;
}

std::string checkpoint_path_for(const std::string& out) { return stem_path(out) + ".ckpt"; }
std::string history_csv_path_for(const std::string& out) { return stem_path(out) + ".history.csv"; }

WorldModelConfig model_config_for(const engine::FeatureCacheInfo& info, WorldModelConfig base,
                                  const config::Json& explicit_json) {
  base.grid = info.grid;
  base.state_pool = info.state_pool;
  base.state_dim = info.state_dim;
  base.encoder_id = info.encoder_id;
  base.metric_waypoint_spacing = info.metric_waypoint_spacing;
  base.frame_rate_hz = info.frame_rate_hz;
  if (explicit_json.is_object()) {
    const config::Json derived = config::to_json(base);
    for (const char* key : {"grid", "state_pool", "state_dim", "encoder_id", "metric_waypoint_spacing", "frame_rate_hz"}) {
      const auto it = explicit_json.find(key);
      if (it == explicit_json.end()) continue;
      const config::Json& want = derived[key];
      const bool same = (it->is_number() && want.is_number()) ? it->get<double>() == want.get<double>() : *it == want;
      if (!same)
        throw Error(std::string("model config: ") + key + " is " + it->dump() + " but the feature cache's is " +
                    want.dump() + " (leave it out: it comes from the cache)");
    }
  }
  base.validate();
  return base;
}

TrainResult run_training(const TrainJob& job) {
  if (!job.data) throw Error("train: no feature cache");
  const TrainConfig& cfg = job.train;
  cfg.validate();
  const FeatureCache& cache = *job.data;
  const WorldModelConfig mc = model_config_for(cache.info(), job.model);
  if (mc.state_tokens() != cache.info().state_tokens() || mc.state_dim != cache.info().state_dim)
    throw Error("train: model and feature cache disagree on the state shape");

  torch::Device device(torch::kCPU);
  if (cfg.device == "cuda") {
    if (!torch::cuda::is_available())
      throw Error("train: device cuda requested but this libtorch has no usable CUDA device (use device cpu)");
    device = torch::Device(torch::kCUDA);
  }
  if (cfg.threads > 0) torch::set_num_threads(cfg.threads);

  const int T = mc.history, N = cfg.rollout_steps, Hv = std::max(N, kCosHorizon);
  const engine::Split split = engine::split_by_trajectory(cache.trajectories(), cfg.val_fraction, cfg.seed);
  const auto actions = actions_of(cache);
  const auto train_windows = windows_of(cache, split.train, T + N);
  const auto val_windows = windows_of(cache, split.validation, T + Hv);
  if (train_windows.empty())
    throw Error("train: " + job.data_path + ": no training window of " + std::to_string(T + N) +
                " frames (history + rollout_steps) in the " + std::to_string(split.train.size()) + " training trajectories");
  if (cfg.val_fraction > 0 && val_windows.empty())
    log::warn("train_no_validation").kv("reason", "no validation trajectory has history + 8 frames");
  std::vector<std::size_t> val_picks;
  {
    const std::size_t nv = val_windows.size();
    const std::size_t take = cfg.val_max_windows > 0 ? std::min<std::size_t>(nv, static_cast<std::size_t>(cfg.val_max_windows)) : nv;
    for (std::size_t i = 0; i < take; ++i) val_picks.push_back(i * nv / take);
  }
  const int steps_per_epoch =
      static_cast<int>((train_windows.size() + static_cast<std::size_t>(cfg.batch) - 1) / static_cast<std::size_t>(cfg.batch));
  const int total = cfg.steps > 0 ? cfg.steps : cfg.epochs * steps_per_epoch;
  const int val_every = cfg.val_every > 0 ? cfg.val_every : steps_per_epoch;

  torch::manual_seed(cfg.seed);
  WorldModelTorch model(mc);
  model.to(device);
  torch::optim::AdamW opt(model.parameters(), torch::optim::AdamWOptions(cfg.lr)
                                                  .betas({cfg.beta1, cfg.beta2})
                                                  .weight_decay(cfg.weight_decay)
                                                  .eps(1e-8));
  const std::string ckpt = checkpoint_path_for(job.out), csv = history_csv_path_for(job.out);
  {
    std::error_code ec;
    const auto parent = fs::path(job.out).parent_path();
    if (!parent.empty()) fs::create_directories(parent, ec);
  }

  TrainState s;
  auto do_validate = [&]() {
    model.eval();
    const Validation v = validate(model, cache, actions, val_windows, val_picks, cfg, T, Hv, device);
    model.train();
    return v;
  };
  if (!job.resume.empty()) {
    s = load_checkpoint(job.resume, model, opt, mc, cfg);
    if (s.step > total)
      throw Error(job.resume + ": already at step " + std::to_string(s.step) + ", beyond this run's " + std::to_string(total));
    log::info("train_resume").kv("checkpoint", job.resume).kv("step", s.step);
  } else {
    s.initial = do_validate();
    s.history.push_back({0, kNaN, s.initial.loss, s.initial.cos8, learning_rate(cfg, 0, total)});
  }
  log::info("train_start")
      .kv("data", job.data_path)
      .kv("train_trajectories", split.train.size())
      .kv("val_trajectories", split.validation.size())
      .kv("train_windows", train_windows.size())
      .kv("val_windows", val_picks.size())
      .kv("steps", total)
      .kv("from_step", s.step)
      .kv("device", cfg.device)
      .kv("initial_val_loss", s.initial.loss);

  Order order(train_windows.size(), cfg.seed);
  std::vector<std::size_t> picks(static_cast<std::size_t>(cfg.batch));
  const int start_step = s.step;
  double ema = kNaN;
  Validation last_val{s.history.empty() ? kNaN : s.history.back().val_loss, kNaN};
  for (const auto& r : s.history)
    if (std::isfinite(r.val_loss)) last_val = {r.val_loss, r.val_cos8};
  const int stop = job.stop_after > 0 ? std::min(job.stop_after, total) : total;
  ProgressLine progress(start_step, stop, total);

  model.train();
  while (s.step < stop) {
    const double lr = learning_rate(cfg, s.step, total);
    for (auto& g : opt.param_groups()) static_cast<torch::optim::AdamWOptions&>(g.options()).lr(lr);
    const std::uint64_t base = static_cast<std::uint64_t>(s.step) * static_cast<std::uint64_t>(cfg.batch);
    for (std::size_t j = 0; j < picks.size(); ++j) picks[j] = order.at(base + j);
    const Batch batch = make_batch(cache, actions, train_windows, picks, T, N, device);
    const double lv = train_step(model, opt, batch.history, batch.actions, batch.future, cfg, s.step + 1);
    ++s.step;
    s.acc_sum += lv;
    ++s.acc_n;
    ema = std::isfinite(ema) ? 0.98 * ema + 0.02 * lv : lv;

    const bool at_val = s.step % val_every == 0 || s.step == total;
    const bool at_log = s.step % cfg.log_every == 0;
    if (at_val || at_log) {
      HistoryRow row{s.step, s.acc_sum / s.acc_n, kNaN, kNaN, lr};
      s.acc_sum = 0;
      s.acc_n = 0;
      if (at_val) {
        last_val = do_validate();
        row.val_loss = last_val.loss;
        row.val_cos8 = last_val.cos8;
      }
      s.history.push_back(row);
      if (!job.progress_bar || at_val)
        log::info(at_val ? "train_validation" : "train_step")
            .kv("step", s.step)
            .kv("of", total)
            .kv("train_loss", row.train_loss)
            .kv("val_loss", row.val_loss)
            .kv("val_cos8", row.val_cos8)
            .kv("lr", lr);
      if (at_val) {
        write_csv(csv, s.history);
        if (job.on_validation) job.on_validation(s.history);
      }
    }
    if (job.progress_bar) {
      char text[128];
      std::snprintf(text, sizeof text, "loss %.4f val %.4f cos8 %.3f lr %.2e", ema, last_val.loss, last_val.cos8, lr);
      progress.update(s.step, text);
    }
    if ((cfg.checkpoint_every > 0 && s.step % cfg.checkpoint_every == 0) || s.step == stop)
      save_checkpoint(ckpt, model, opt, s, mc, cfg);
  }
  if (s.step == start_step) save_checkpoint(ckpt, model, opt, s, mc, cfg);
  write_csv(csv, s.history);

  TrainResult r;
  r.steps = s.step;
  r.total_steps = total;
  r.initial_val_loss = s.initial.loss;
  r.initial_val_cos8 = s.initial.cos8;
  r.final_val_loss = last_val.loss;
  r.final_val_cos8 = last_val.cos8;
  for (auto it = s.history.rbegin(); it != s.history.rend(); ++it)
    if (std::isfinite(it->train_loss)) {
      r.final_train_loss = it->train_loss;
      break;
    }
  r.history = s.history;
  r.checkpoint_path = ckpt;
  r.csv_path = csv;
  r.train_windows = train_windows.size();
  r.val_windows = val_picks.size();
  if (s.step < total) return r;  // interrupted on purpose: resume from the checkpoint

  config::Json recipe = {{"train", config::to_json(cfg)},
                         {"data", job.data_path},
                         {"steps", s.step},
                         {"train_trajectories", split.train.size()},
                         {"val_trajectories", split.validation.size()},
                         {"train_windows", train_windows.size()},
                         {"val_windows", val_picks.size()},
                         {"initial_val_loss", std::isfinite(r.initial_val_loss) ? config::Json(r.initial_val_loss) : config::Json()},
                         {"final_train_loss", r.final_train_loss},
                         {"final_val_loss", std::isfinite(r.final_val_loss) ? config::Json(r.final_val_loss) : config::Json()},
                         {"final_val_cos8", std::isfinite(r.final_val_cos8) ? config::Json(r.final_val_cos8) : config::Json()}};
  model.to(torch::kCPU);
  export_world_model(model, job.out, mc, {{"relnwm.training", recipe.dump()}});
  r.model_path = job.out;
  log::info("train_done")
      .kv("model", job.out)
      .kv("steps", s.step)
      .kv("final_train_loss", r.final_train_loss)
      .kv("final_val_loss", r.final_val_loss)
      .kv("final_val_cos8", r.final_val_cos8);
  return r;
}

}  // namespace relnwm::train
