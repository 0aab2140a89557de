// The trainer (engine/train/trainer.cpp) on a synthetic feature dataset with real, learnable
// dynamics: a smooth random feature field over the plane, sampled on a grid in the robot's frame,
// so that the states translate and rotate with the robot's motion exactly as image features do.
// Training lowers the validation loss; the exported model, run by the ENGINE (WorldModel +
// WorldModelRollout + CemPlanner), recovers the true action of held-out transitions; a resumed run
// is bit-identical to a straight one; `relnwm train` writes the CSV and the PNG.
#include "engine/train/trainer.hpp"

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <numbers>
#include <sstream>
#include <string>
#include <vector>

#include "engine/cem_planner.hpp"
#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/feature_cache.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "engine/se2.hpp"
#include "engine/train/train_step.hpp"
#include "engine/train/world_model_torch.hpp"
#include "engine/world_model.hpp"
#include "engine/world_model_rollout.hpp"
#include "tests/test_util.hpp"

namespace relnwm::train {
namespace {

using engine::FeatureCache;
using engine::Pose2;
using engine::WorldModelConfig;
using test::TempDir;

constexpr int kGrid = 4;        // 4 x 4 tokens (pool 1): M = 16
constexpr int kStateDim = 16;   // Ds
constexpr double kSpacing = 0.25;  // metres per dataset unit
// Per-step motion of the synthetic robot (metres, radians), drawn uniformly and independently.
constexpr double kMinForward = 0.10, kMaxForward = 0.40, kMaxLateral = 0.05, kMaxTurn = 0.4;

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// f_c(p) = b_c + Σ_j A_cj sin(k_j · p + φ_j): smooth (wavelengths 2–5 m against a 0.5 m token
// spacing and ≤ 0.4 m steps), with a per-channel offset as real features have.
class FeatureField {
 public:
  explicit FeatureField(std::uint64_t seed) {
    engine::Rng rng(seed, 1);
    for (int j = 0; j < kWaves; ++j) {
      const double lambda = 2.0 + 3.0 * rng.uniform(), dir = 2 * std::numbers::pi * rng.uniform();
      kx_[j] = 2 * std::numbers::pi / lambda * std::cos(dir);
      ky_[j] = 2 * std::numbers::pi / lambda * std::sin(dir);
      phase_[j] = 2 * std::numbers::pi * rng.uniform();
    }
    for (int c = 0; c < kStateDim; ++c) {
      bias_[c] = 0.5 * rng.normal();
      for (int j = 0; j < kWaves; ++j) amp_[c][j] = rng.normal() / std::sqrt(static_cast<double>(kWaves) / 2);
    }
  }
  // The state at `robot`: token (r, c) samples the field at (0.5 + 0.5 r, -0.75 + 0.5 c) in the
  // robot frame (x forward, y left). Appends M·Ds values.
  void state(const Pose2& robot, std::vector<float>& out) const {
    for (int r = 0; r < kGrid; ++r)
      for (int c = 0; c < kGrid; ++c) {
        const Pose2 p = engine::compose(robot, {0.5 + 0.5 * r, -0.75 + 0.5 * c, 0.0});
        double s[kWaves];
        for (int j = 0; j < kWaves; ++j) s[j] = std::sin(kx_[j] * p.x + ky_[j] * p.y + phase_[j]);
        for (int ch = 0; ch < kStateDim; ++ch) {
          double v = bias_[ch];
          for (int j = 0; j < kWaves; ++j) v += amp_[ch][j] * s[j];
          out.push_back(static_cast<float>(v));
        }
      }
  }

 private:
  static constexpr int kWaves = 12;
  double kx_[kWaves], ky_[kWaves], phase_[kWaves], bias_[kStateDim], amp_[kStateDim][kWaves];
};

Pose2 random_action(engine::Rng& rng) {
  return {kMinForward + (kMaxForward - kMinForward) * rng.uniform(), kMaxLateral * rng.uniform_pm1(),
          kMaxTurn * rng.uniform_pm1()};
}

// `trajectories` random walks of `frames` frames through one field, written with the cache writer.
engine::FeatureCacheInfo synthetic_cache_info() {
  engine::FeatureCacheInfo info;
  info.encoder_id = "synthetic_field";
  info.grid = kGrid;
  info.state_pool = 1;
  info.state_dim = kStateDim;
  info.metric_waypoint_spacing = kSpacing;
  info.frame_rate_hz = 4.0;
  return info;
}

void write_synthetic_cache(const std::string& dir, int trajectories, int frames, std::uint64_t seed) {
  const FeatureField field(seed);
  engine::FeatureCacheWriter w(dir, synthetic_cache_info());
  for (int t = 0; t < trajectories; ++t) {
    engine::Rng rng(seed, 100 + static_cast<std::uint64_t>(t));
    std::vector<Pose2> poses{{20.0 * rng.uniform_pm1(), 20.0 * rng.uniform_pm1(), std::numbers::pi * rng.uniform_pm1()}};
    for (int k = 1; k < frames; ++k) poses.push_back(engine::compose(poses.back(), random_action(rng)));
    std::vector<float> states;
    for (const auto& p : poses) field.state(p, states);
    char name[32];
    std::snprintf(name, sizeof name, "walk_%03d", t);
    w.add(name, states, poses);
  }
  w.finish();
}

// The tiny model of these tests: D = 32, depth 1.
WorldModelConfig tiny_model(int dim = 32) {
  WorldModelConfig c;
  c.history = 2;
  c.dim = dim;
  c.tokens = 4;
  c.depth = 1;
  c.heads = 2;
  c.mlp_ratio = 2;
  c.frequencies = 8;
  c.action_dim = 24;
  c.tl_hidden = 16;
  return c;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

class TrainerEnv : public ::testing::Environment {
 public:
  void SetUp() override { log::set_level(log::Level::warn); }
};
const auto* const kEnv = ::testing::AddGlobalTestEnvironment(new TrainerEnv);

TEST(TrainConfig, Validates) {
  TrainConfig c;
  EXPECT_NO_THROW(c.validate());
  c.device = "tpu";
  RELNWM_EXPECT_THROW_MESSAGE(c.validate(), Error, "device: expected cpu or cuda");
  c = {};
  c.batch = 0;
  RELNWM_EXPECT_THROW_MESSAGE(c.validate(), Error, "batch");
  c = {};
  c.val_fraction = 1;
  RELNWM_EXPECT_THROW_MESSAGE(c.validate(), Error, "val_fraction");
  // JSON round trip through visit
  c = {};
  c.steps = 123;
  c.lambda = 0.5;
  const auto back = config::from_json<TrainConfig>(config::to_json(c), "train");
  EXPECT_EQ(back.steps, 123);
  EXPECT_DOUBLE_EQ(back.lambda, 0.5);
}

TEST(Trainer, ModelConfigComesFromTheCache) {
  engine::FeatureCacheInfo info;
  info.grid = kGrid;
  info.state_pool = 1;
  info.state_dim = kStateDim;
  info.encoder_id = "synthetic_field";
  info.metric_waypoint_spacing = kSpacing;
  const auto c = model_config_for(info, tiny_model());
  EXPECT_EQ(c.state_tokens(), 16);
  EXPECT_EQ(c.state_dim, kStateDim);
  EXPECT_EQ(c.encoder_id, "synthetic_field");
  EXPECT_DOUBLE_EQ(c.metric_waypoint_spacing, kSpacing);
  RELNWM_EXPECT_THROW_MESSAGE(model_config_for(info, tiny_model(), config::Json{{"state_dim", 384}}), Error,
                              "state_dim is 384 but the feature cache's is 16");
  EXPECT_NO_THROW(model_config_for(info, tiny_model(), config::Json{{"state_dim", kStateDim}, {"dim", 32}}));
}

// A non-finite loss stops training before backward and the optimizer step: the weights and the
// optimizer state stay those of the step before, so a model trained alongside without the bad
// batch stays bit-identical, now and after the next good step.
TEST(Trainer, ANonFiniteLossLeavesWeightsAndOptimizerUntouched) {
  WorldModelConfig mc = tiny_model(16);
  mc.grid = kGrid;
  mc.state_pool = 1;
  mc.state_dim = kStateDim;
  mc.validate();
  TrainConfig cfg;
  cfg.clip = 1.0;
  torch::manual_seed(11);
  const auto history = torch::randn({2, mc.history, mc.state_tokens(), kStateDim});
  const auto future = torch::randn({2, 2, mc.state_tokens(), kStateDim});
  const auto actions = 0.3 * torch::randn({2, 2, 3});
  auto bad = history.clone();
  bad[1][0][5][3] = std::numeric_limits<float>::quiet_NaN();  // one value of one state
  torch::manual_seed(3);
  WorldModelTorch a(mc);
  torch::manual_seed(3);
  WorldModelTorch b(mc);
  torch::optim::AdamW opt_a(a.parameters(), torch::optim::AdamWOptions(1e-3));
  torch::optim::AdamW opt_b(b.parameters(), torch::optim::AdamWOptions(1e-3));
  auto same = [&](const char* when) {
    const auto pa = a.parameters(), pb = b.parameters();
    ASSERT_EQ(pa.size(), pb.size());
    for (std::size_t i = 0; i < pa.size(); ++i) EXPECT_TRUE(torch::equal(pa[i], pb[i])) << "parameter " << i << " " << when;
  };
  train_step(a, opt_a, history, actions, future, cfg, 1);  // the optimizer has moments to lose
  train_step(b, opt_b, history, actions, future, cfg, 1);
  RELNWM_EXPECT_THROW_MESSAGE(train_step(a, opt_a, bad, actions, future, cfg, 2), Error, "at step 2");
  same("after the refused step");
  train_step(a, opt_a, history, actions, future, cfg, 2);
  train_step(b, opt_b, history, actions, future, cfg, 2);
  same("after the next step");
}

// The honest route to a non-finite loss: a feature cache with a non-finite state (the cache
// does not scan its states on open). run_training names the step and the cause and writes no checkpoint.
TEST(Trainer, ANonFiniteStateInTheCacheStopsTrainingNamingTheStep) {
  TempDir d;
  const std::string data = d.file("cache");
  {
    const FeatureField field(4);
    engine::FeatureCacheWriter w(data, synthetic_cache_info());
    std::vector<Pose2> poses;
    std::vector<float> states;
    for (int k = 0; k < 6; ++k) {
      poses.push_back({0.2 * k, 0.0, 0.0});
      field.state(poses.back(), states);
      states[states.size() - 7] = std::numeric_limits<float>::quiet_NaN();  // in every frame
    }
    w.add("walk_nan", states, poses);
    w.finish();
  }
  const auto cache = FeatureCache::open(data);
  TrainJob job;
  job.model = tiny_model(16);
  job.train.steps = 3;
  job.train.batch = 2;
  job.train.rollout_steps = 2;
  job.train.val_fraction = 0;
  job.train.checkpoint_every = 1;
  job.train.threads = 1;
  job.data = &cache;
  job.data_path = data;
  job.out = d.file("wm.safetensors");
  RELNWM_EXPECT_THROW_MESSAGE(run_training(job), Error, "at step 1");
  RELNWM_EXPECT_THROW_MESSAGE(run_training(job), Error, "non-finite");
  EXPECT_FALSE(std::filesystem::exists(checkpoint_path_for(job.out)));
}

// The whole path: synthetic dataset -> training -> export -> engine rollouts -> CEM recovers actions.
TEST(Trainer, LearnsSyntheticDynamicsAndTheEngineRecoversActions) {
  TempDir d;
  const std::string data = d.file("cache");
  write_synthetic_cache(data, /*trajectories=*/96, /*frames=*/40, /*seed=*/5);
  const auto cache = FeatureCache::open(data);

  TrainJob job;
  job.model = tiny_model();
  // The CI budget: 2500 one-step updates of batch 32 (~25 s on one core; 2-step rollouts learn the
  // turn better but take twice as long). The rollout itself is exercised by the other tests.
  job.train.steps = 2500;
  job.train.batch = 32;
  job.train.rollout_steps = 1;
  job.train.lr = 3e-3;
  job.train.warmup_steps = 50;
  job.train.val_every = 500;
  job.train.val_max_windows = 256;
  job.train.val_fraction = 0.15;
  job.train.checkpoint_every = 0;
  job.train.threads = 1;  // deterministic, and faster than 2 for tensors this small
  job.train.seed = 1;
  job.data = &cache;
  job.data_path = data;
  job.out = d.file("out/wm.safetensors");
  const auto t0 = std::chrono::steady_clock::now();
  const TrainResult r = run_training(job);
  const double train_s = seconds_since(t0);
  std::printf("[ trainer ] %d steps in %.1f s on %zu train / %zu val windows: val loss %.5f -> %.5f (%.1f %% lower), "
              "val cos8 %.4f -> %.4f, final train loss %.5f\n",
              r.steps, train_s, r.train_windows, r.val_windows, r.initial_val_loss, r.final_val_loss,
              100.0 * (1.0 - r.final_val_loss / r.initial_val_loss), r.initial_val_cos8, r.final_val_cos8,
              r.final_train_loss);
  EXPECT_EQ(r.steps, 2500);
  EXPECT_LE(r.final_val_loss, 0.5 * r.initial_val_loss) << "validation loss must drop by at least 50 %";
  EXPECT_GT(r.final_val_cos8, r.initial_val_cos8);

  // the CSV: a header, the initial validation at step 0, rows every log_every steps and at validations
  const std::string csv = read_text(r.csv_path);
  EXPECT_EQ(csv.rfind("step,train_loss,val_loss,val_cos8,lr\n0,,", 0), 0u) << csv.substr(0, 200);
  EXPECT_NE(csv.find("\n2500,"), std::string::npos);
  EXPECT_TRUE(std::filesystem::exists(r.checkpoint_path));

  // the exported file carries the recipe and the cache's data fields
  const auto file = engine::SafetensorsFile::open(r.model_path);
  const auto recipe = config::parse(file.metadata().at("relnwm.training"), "relnwm.training");
  EXPECT_EQ(recipe.at("data").get<std::string>(), data);
  EXPECT_EQ(recipe.at("steps").get<int>(), 2500);
  EXPECT_EQ(recipe.at("train").at("rollout_steps").get<int>(), 1);
  EXPECT_NEAR(recipe.at("final_val_loss").get<double>(), r.final_val_loss, 1e-12);

  // The ENGINE plans with the trained model: for held-out transitions (validation trajectories),
  // CEM over one constant action (horizon 1) with energy 1 − mean cos(ŝ_{t+1}, s_{t+1}) against the
  // TRUE next state must find the action that was taken.
  const auto model = engine::WorldModel::load(r.model_path);
  ASSERT_EQ(model.config().encoder_id, "synthetic_field");
  ASSERT_DOUBLE_EQ(model.config().metric_waypoint_spacing, kSpacing);
  engine::WorldModelRollout rollout(model, {.max_candidates = 120, .horizon = 1, .chunk = 40, .threads = 1});
  engine::PlannerConfig pc;
  pc.samples = 120;
  pc.iterations = 4;
  pc.horizon = 1;
  pc.elites = 12;
  pc.parameterization = engine::Parameterization::constant;
  pc.init_std = {0.5, 0.2, 0.2};
  pc.max_forward_mps = 1.8;   // 0.45 m per 0.25 s step: covers the data's 0.1–0.4 m
  pc.max_lateral_mps = 0.3;   // 0.075 m per step: covers ±0.05 m
  pc.max_yaw_rate_rps = 2.0;  // 0.5 rad per step: covers ±0.4 rad
  pc.metric_waypoint_spacing = model.config().metric_waypoint_spacing;
  const auto split = engine::split_by_trajectory(cache.trajectories(), job.train.val_fraction, job.train.seed);
  ASSERT_FALSE(split.validation.empty());
  const int T = model.config().history;
  const std::size_t frame = cache.frame_size();
  double err_x = 0, err_y = 0, err_t = 0, base_x = 0, base_y = 0, base_t = 0;
  int n = 0;
  for (std::size_t vi : split.validation)
    for (int start : {3, 11, 19, 27}) {
      std::vector<float> states(static_cast<std::size_t>(T + 1) * frame);
      cache.read_states(vi, start, T + 1, states);
      const auto poses = cache.poses(vi);
      const Pose2 truth = engine::between(poses[static_cast<std::size_t>(start + T - 1)], poses[static_cast<std::size_t>(start + T)]);
      const std::span<const float> all(states);
      rollout.observe(all.first(static_cast<std::size_t>(T) * frame));
      const auto goal = all.subspan(static_cast<std::size_t>(T) * frame);
      engine::CemPlanner planner(pc);
      const engine::Plan plan = planner.plan([&](std::span<const float> actions, int samples, std::span<float> energies) {
        rollout.rollout(actions, samples, 1, goal, energies);
      });
      const Pose2 got = plan.best_actions_metric[0];
      err_x += std::abs(got.x - truth.x);
      err_y += std::abs(got.y - truth.y);
      err_t += std::abs(engine::wrap_angle(got.theta - truth.theta));
      // the baseline: guessing the mean of the motion distribution
      base_x += std::abs(0.5 * (kMinForward + kMaxForward) - truth.x);
      base_y += std::abs(truth.y);
      base_t += std::abs(truth.theta);
      ++n;
    }
  err_x /= n, err_y /= n, err_t /= n, base_x /= n, base_y /= n, base_t /= n;
  std::printf("[ trainer ] CEM action recovery on %d held-out transitions: mean |error| x %.4f m, y %.4f m, "
              "theta %.4f rad (guessing the mean: %.4f m, %.4f m, %.4f rad)\n",
              n, err_x, err_y, err_t, base_x, base_y, base_t);
  // Tolerances. Forward motion (0.1–0.4 m) and turn (±0.4 rad) vary widely in the data and move
  // the features by a good part of the 0.5 m token spacing: they must be recovered to 6 cm (12 % of
  // the token spacing, 20 % of the forward range) and 0.06 rad (3.4°, 7.5 % of the turn range), and
  // clearly better than guessing the mean motion (measured with this seed: x 0.039 m vs 0.074 m,
  // theta 0.032 rad vs 0.168 rad). The lateral component (±5 cm, a tenth of the token spacing)
  // barely changes the features and is not identifiable at this budget: it only has to stay
  // inside the planner's lateral bound (0.075 m per step), i.e. the energy must not push it out.
  EXPECT_LT(err_x, 0.06);
  EXPECT_LT(err_x, 0.75 * base_x);
  EXPECT_LT(err_t, 0.06);
  EXPECT_LT(err_t, base_t / 3);
  EXPECT_LT(err_y, 0.075);
}

// 2 × 1000 steps with a resume in the middle give bit-identical weights, history and recipe.
TEST(Trainer, ResumeIsBitIdentical) {
  TempDir d;
  const std::string data = d.file("cache");
  write_synthetic_cache(data, /*trajectories=*/6, /*frames=*/16, /*seed=*/9);
  const auto cache = FeatureCache::open(data);
  TrainJob job;
  job.model = tiny_model(16);
  job.train.steps = 2000;
  job.train.batch = 4;
  job.train.rollout_steps = 2;
  job.train.lr = 1e-3;
  job.train.warmup_steps = 100;
  job.train.val_every = 500;
  job.train.val_max_windows = 8;
  job.train.val_fraction = 0.2;
  job.train.checkpoint_every = 700;  // not at the resume point: the stop writes its own checkpoint
  job.train.log_every = 100;
  job.train.threads = 1;
  job.train.seed = 3;
  job.data = &cache;
  job.data_path = data;

  const auto t0 = std::chrono::steady_clock::now();
  job.out = d.file("straight/wm.safetensors");
  const TrainResult straight = run_training(job);
  const double straight_s = seconds_since(t0);

  job.out = d.file("resumed/wm.safetensors");
  job.stop_after = 1000;
  const TrainResult first = run_training(job);
  EXPECT_EQ(first.steps, 1000);
  EXPECT_TRUE(first.model_path.empty());
  job.stop_after = 0;
  job.resume = first.checkpoint_path;
  const TrainResult resumed = run_training(job);
  std::printf("[ trainer ] resume test: 2000 straight steps in %.1f s; final val loss %.9g vs %.9g\n", straight_s,
              straight.final_val_loss, resumed.final_val_loss);
  EXPECT_EQ(resumed.steps, 2000);

  const auto a = engine::SafetensorsFile::open(straight.model_path), b = engine::SafetensorsFile::open(resumed.model_path);
  ASSERT_EQ(a.tensors().size(), b.tensors().size());
  for (std::size_t i = 0; i < a.tensors().size(); ++i) {
    const auto& ta = a.tensors()[i];
    const auto& tb = b.tensors()[i];
    ASSERT_EQ(ta.name, tb.name);
    const auto ra = a.raw(ta), rb = b.raw(tb);
    ASSERT_EQ(ra.size(), rb.size());
    EXPECT_EQ(std::memcmp(ra.data(), rb.data(), ra.size()), 0) << "tensor " << ta.name << " differs";
  }
  EXPECT_EQ(read_text(straight.csv_path), read_text(resumed.csv_path));
  auto recipe = [](const engine::SafetensorsFile& f) {
    auto j = config::parse(f.metadata().at("relnwm.training"), "recipe");
    j.erase("data");
    return j;
  };
  EXPECT_EQ(recipe(a), recipe(b));

  // a checkpoint of another architecture is refused with a clear message
  TrainJob other = job;
  other.model = tiny_model(8);
  other.out = d.file("other/wm.safetensors");
  RELNWM_EXPECT_THROW_MESSAGE(run_training(other), Error, "was trained with model config");
}

// `relnwm train` end to end: the model, checkpoint, CSV and PNG; --device cuda refused without CUDA.
TEST(TrainCli, WritesModelCsvAndPng) {
  TempDir d;
  const std::string data = d.file("cache");
  write_synthetic_cache(data, 4, 14, 2);
  std::ofstream(d.file("train.json")) << R"({"batch": 4, "rollout_steps": 2, "warmup_steps": 5, "val_every": 10,
    "val_fraction": 0.25, "threads": 1, "log_every": 5})";
  // the cache's data fields override the ones in model.json only when absent: drop them
  auto mj = config::to_json(tiny_model(16));
  for (const char* k : {"grid", "state_pool", "state_dim", "encoder_id", "metric_waypoint_spacing", "frame_rate_hz"}) mj.erase(k);
  std::ofstream(d.file("model.json")) << mj.dump();
  const std::string out = d.file("run/wm.safetensors");
  const std::string cmd = std::string(RELNWM_BINARY) + " train --data " + data + " --out " + out + " --config " +
                          d.file("model.json") + " --train-config " + d.file("train.json") + " --steps 20 > " +
                          d.file("stdout.txt") + " 2> " + d.file("stderr.txt");
  ASSERT_EQ(std::system(cmd.c_str()), 0) << read_text(d.file("stderr.txt"));
  const std::string stdout_text = read_text(d.file("stdout.txt"));
  EXPECT_NE(stdout_text.find("trained 20/20 steps"), std::string::npos) << stdout_text;
  EXPECT_TRUE(std::filesystem::exists(out));
  EXPECT_TRUE(std::filesystem::exists(d.file("run/wm.ckpt")));
  EXPECT_NE(read_text(d.file("run/wm.history.csv")).find("\n20,"), std::string::npos);
  const std::string png = read_text(d.file("run/wm.history.png"));
  ASSERT_GT(png.size(), 1000u);
  EXPECT_EQ(png.substr(1, 3), "PNG");
  // the non-TTY progress: plain log lines
  EXPECT_NE(read_text(d.file("stderr.txt")).find("event=train_validation"), std::string::npos);

  if (!torch::cuda::is_available()) {
    const std::string cuda = std::string(RELNWM_BINARY) + " train --data " + data + " --out " + d.file("c/wm.safetensors") +
                             " --config " + d.file("model.json") + " --device cuda --steps 2 2> " + d.file("cuda.txt");
    EXPECT_EQ(WEXITSTATUS(std::system(cuda.c_str())), 1);
    EXPECT_NE(read_text(d.file("cuda.txt")).find("device cuda requested but"), std::string::npos)
        << read_text(d.file("cuda.txt"));
  }
  // a model.json that contradicts the cache is an error naming the field
  auto bad = config::to_json(tiny_model(16));
  bad = mj;
  bad["state_dim"] = 384;
  std::ofstream(d.file("bad.json")) << bad.dump();
  const std::string badcmd = std::string(RELNWM_BINARY) + " train --data " + data + " --out " + d.file("b/wm.safetensors") +
                             " --config " + d.file("bad.json") + " --steps 2 2> " + d.file("bad.txt");
  EXPECT_EQ(WEXITSTATUS(std::system(badcmd.c_str())), 1);
  EXPECT_NE(read_text(d.file("bad.txt")).find("state_dim is 384"), std::string::npos) << read_text(d.file("bad.txt"));
}

}  // namespace
}  // namespace relnwm::train
