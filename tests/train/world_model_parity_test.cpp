// Parity of the trainer's libtorch world model (engine/train/world_model_torch.cpp) with the engine's
// naive pass (engine/world_model.cpp): one model file loaded into both sides gives the same
// predictions, the torch side exports bit-identical weights, the parameter set is the engine's
// manifest, and gradients reach every parameter through an 8-step rollout.
#include "engine/train/world_model_torch.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <span>
#include <string>
#include <vector>

#include "engine/core/error.hpp"
#include "engine/safetensors.hpp"
#include "engine/world_model.hpp"
#include "tests/test_util.hpp"

namespace relnwm::train {
namespace {

using engine::ActionFusion;
using engine::HistoryBlock;
using engine::WorldModel;
using engine::WorldModelConfig;
using test::TempDir;

constexpr int kBatch = 3;
constexpr int kHorizon = 8;
constexpr float kTolerance = 1e-4f;  // max-abs, single steps and 8-step rollouts alike

struct Variant {
  const char* name;
  ActionFusion fusion;
  HistoryBlock block;
};

// The default (film, cross-attention, state_pool 2 → M = 49, D = 128, depth 2) and the two
// ablations.
WorldModelConfig config_of(const Variant& v) {
  WorldModelConfig c;
  c.action_fusion = v.fusion;
  c.history_block = v.block;
  return c;
}

std::vector<float> to_vector(const torch::Tensor& t) {
  const auto c = t.detach().to(torch::kFloat32).contiguous();
  return {c.data_ptr<float>(), c.data_ptr<float>() + c.numel()};
}

// B different histories (unit normal, DINO-like features) and actions in [-1, 1].
struct Inputs {
  torch::Tensor history;  // [B, T, M, Ds]
  torch::Tensor actions;  // [B, H, 3]
};

Inputs random_inputs(const WorldModelConfig& c, std::uint64_t seed) {
  torch::manual_seed(seed);
  return {torch::randn({kBatch, c.history, c.state_tokens(), c.state_dim}),
          torch::rand({kBatch, kHorizon, 3}) * 2 - 1};
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

class WorldModelTorchParity : public ::testing::TestWithParam<Variant> {
 protected:
  void SetUp() override {
    cfg_ = config_of(GetParam());
    path_ = dir_.file("wm.safetensors");
    auto w = engine::init_world_model_weights(cfg_, 11, /*zero_init_as_spec=*/false);
    // A trained model changes a state by a fraction of its size per step; these random weights
    // would grow it ~45x over 8 steps (float32 rounding then grows with it), so the output layer is
    // scaled down to keep the states O(1), as a trained model's are.
    for (auto& x : w.head_out.weight) x *= 0.1f;
    for (auto& x : w.head_out.bias) x *= 0.1f;
    engine::write_world_model(path_, cfg_, w);
  }
  TempDir dir_;
  WorldModelConfig cfg_;
  std::string path_;
};

TEST_P(WorldModelTorchParity, RolloutMatchesEngineNaive) {
  const WorldModel engine_model = WorldModel::load(path_);
  const auto torch_model = load_world_model_torch(path_);
  const auto in = random_inputs(cfg_, 5);
  const std::size_t frame = static_cast<std::size_t>(cfg_.state_tokens()) * cfg_.state_dim;

  torch::NoGradGuard no_grad;
  auto t0 = std::chrono::steady_clock::now();
  const auto one = to_vector(torch_model->forward(in.history, in.actions.select(1, 0)));  // [B, M, Ds]
  const auto many = to_vector(torch_model->rollout(in.history, in.actions));            // [B, H, M, Ds]
  const double torch_s = seconds_since(t0);

  t0 = std::chrono::steady_clock::now();
  float step_err = 0, roll_err = 0, roll_first = 0, magnitude = 0;
  std::vector<float> per_step(kHorizon, 0.0f);
  std::vector<std::vector<float>> engine_out;
  for (int b = 0; b < kBatch; ++b) {
    const auto hist = to_vector(in.history[b]);
    const auto acts = to_vector(in.actions[b]);
    const auto e_one = engine_model.predict_naive(hist, {acts[0], acts[1], acts[2]});
    const auto e_many = engine_model.rollout_naive(hist, acts);
    step_err = std::max(step_err, test::max_abs_diff(e_one, std::span(one).subspan(b * frame, frame)));
    for (int k = 0; k < kHorizon; ++k) {
      const auto e = std::span(e_many).subspan(k * frame, frame);
      const auto t = std::span(many).subspan((b * kHorizon + k) * frame, frame);
      per_step[k] = std::max(per_step[k], test::max_abs_diff(e, t));
      for (float v : e) magnitude = std::max(magnitude, std::abs(v));
    }
    roll_first = std::max(roll_first, per_step[0]);
    engine_out.push_back(e_many);
  }
  for (float e : per_step) roll_err = std::max(roll_err, e);
  const double engine_s = seconds_since(t0);

  std::string steps;
  for (float e : per_step) steps += " " + std::to_string(e);
  std::printf("[parity %s] B=%d: one step max-abs %.3g; %d-step rollout max-abs %.3g (per step:%s); "
              "max |ŝ| %.3g; torch %.2f s, engine naive %.2f s\n",
              GetParam().name, kBatch, step_err, kHorizon, roll_err, steps.c_str(), magnitude, torch_s, engine_s);
  RecordProperty("one_step_max_abs", std::to_string(step_err));
  RecordProperty("rollout_max_abs", std::to_string(roll_err));
  EXPECT_LE(step_err, kTolerance);
  EXPECT_LE(roll_err, kTolerance) << "max |ŝ| " << magnitude;
  // the candidates really differ (the batch is not one candidate repeated)
  EXPECT_GT(test::max_abs_diff(std::span(engine_out[0]), std::span(engine_out[1])), 1e-2f);
  EXPECT_GT(test::max_abs_diff(std::span(engine_out[1]), std::span(engine_out[2])), 1e-2f);
}

// Gradients reach every parameter through an 8-step rollout under the spec's loss (§4).
TEST_P(WorldModelTorchParity, GradientsReachEveryParameter) {
  const auto model = load_world_model_torch(path_);
  const auto in = random_inputs(cfg_, 6);
  const auto target = torch::randn({kBatch, kHorizon, cfg_.state_tokens(), cfg_.state_dim});
  const auto pred = model->rollout(in.history, in.actions);
  const auto cos = 1 - torch::cosine_similarity(pred, target, -1).mean(std::vector<std::int64_t>{0, 2});  // [H]
  const auto mse = (pred - target).pow(2).sum(-1).mean(std::vector<std::int64_t>{0, 2});  // [H]
  const auto loss = (cos + 0.1 * mse).mean();
  loss.backward();
  std::vector<std::string> dead;
  for (const auto& p : model->named_parameters()) {
    const auto& g = p.value().grad();
    if (!g.defined() || !torch::isfinite(g).all().item<bool>() || g.abs().max().item<float>() == 0.0f)
      dead.push_back(p.key());
  }
  EXPECT_TRUE(dead.empty()) << "parameters without gradient: " << ::testing::PrintToString(dead);
  // and the last step's gradient reaches the first action (the rollout is not cut)
  auto acts = in.actions.clone().requires_grad_(true);
  model->rollout(in.history, acts).select(1, kHorizon - 1).sum().backward();
  EXPECT_GT(acts.grad().select(1, 0).abs().max().item<float>(), 0.0f);
}

// torch → file → engine gives back the bit-identical weights, and the engine predicts what torch does.
TEST_P(WorldModelTorchParity, ExportIsBitIdentical) {
  const auto original = engine::read_world_model(engine::SafetensorsFile::open(path_)).second;
  const auto model = load_world_model_torch(path_);
  const std::string out = dir_.file("export.safetensors");
  WorldModelConfig meta = cfg_;
  meta.metric_waypoint_spacing = 0.25;  // recipe fields may differ from the module's
  export_world_model(*model, out, meta, {{"relnwm.training", "{\"steps\": 0}"}});
  const auto file = engine::SafetensorsFile::open(out);
  EXPECT_EQ(file.metadata().at("relnwm.training"), "{\"steps\": 0}");
  const auto [cfg2, back] = engine::read_world_model(file);
  EXPECT_EQ(cfg2.metric_waypoint_spacing, 0.25);
  for (const auto& t : engine::world_model_manifest(cfg_)) {
    const auto a = engine::SafetensorsFile::open(path_).read_f32(t.name);
    const auto b = file.read_f32(t.name);
    ASSERT_EQ(a.size(), b.size()) << t.name;
    EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float))) << t.name;
  }
  // and through the in-memory path
  const auto w = to_engine_weights(*model);
  EXPECT_EQ(w.input_proj.weight, original.input_proj.weight);
  EXPECT_EQ(w.head_out.bias, original.head_out.bias);
  EXPECT_EQ(w.blocks.back().mlp.fc2.weight, original.blocks.back().mlp.fc2.weight);

  // a trainer-initialised model (spec zero init) exports, and both sides agree on it
  torch::manual_seed(3);
  WorldModelTorch fresh(cfg_);
  {
    torch::NoGradGuard g;
    fresh.head->out->weight.normal_(0.0, 0.05);  // else the prediction is trivially "no change"
  }
  const std::string out2 = dir_.file("fresh.safetensors");
  export_world_model(fresh, out2, cfg_);
  const WorldModel engine_model = WorldModel::load(out2);
  const auto in = random_inputs(cfg_, 8);
  torch::NoGradGuard no_grad;
  const auto t = to_vector(fresh.forward(in.history, in.actions.select(1, 0))[0]);
  const auto hist = to_vector(in.history[0]);
  const auto acts = to_vector(in.actions[0][0]);
  const float err = test::max_abs_diff(engine_model.predict_naive(hist, {acts[0], acts[1], acts[2]}), t);
  std::printf("[parity %s] trainer init exported: one step max-abs %.3g\n", GetParam().name, err);
  EXPECT_LE(err, kTolerance);
}

INSTANTIATE_TEST_SUITE_P(Variants, WorldModelTorchParity,
                         ::testing::Values(Variant{"film_cross_attention", ActionFusion::film, HistoryBlock::cross_attention},
                                           Variant{"concat", ActionFusion::concat, HistoryBlock::cross_attention},
                                           Variant{"cnn", ActionFusion::film, HistoryBlock::cnn}),
                         [](const auto& info) { return std::string(info.param.name); });

// The name/shape check catches a module that is not the config's model.
TEST(WorldModelTorchManifestParity, CatchesWrongModules) {
  WorldModelConfig film;  // the spec's starting sizes, which the messages below spell out
  film.dim = 256;
  film.depth = 4;
  film.heads = 8;
  WorldModelConfig concat = film;
  concat.action_fusion = ActionFusion::concat;
  WorldModelConfig cnn = film;
  cnn.history_block = HistoryBlock::cnn;
  WorldModelConfig wide = film;
  wide.dim = 128;
  wide.heads = 4;

  WorldModelTorch model(film);
  EXPECT_NO_THROW(check_against_manifest(model, film));
  std::size_t n = 0;
  for (const auto& p : model.named_parameters()) {
    (void)p;
    ++n;
  }
  EXPECT_EQ(n, engine::world_model_manifest(film).size());

  RELNWM_EXPECT_THROW_MESSAGE(check_against_manifest(model, concat), Error, "missing 'concat.weight' [256,448]");
  RELNWM_EXPECT_THROW_MESSAGE(check_against_manifest(model, concat), Error, "unexpected 'film.weight' [512,192]");
  RELNWM_EXPECT_THROW_MESSAGE(check_against_manifest(model, cnn), Error, "missing 'cnn.conv1.weight' [256,1024,3,3]");
  RELNWM_EXPECT_THROW_MESSAGE(check_against_manifest(model, cnn), Error, "unexpected 'cross_attn.q_proj.weight'");
  RELNWM_EXPECT_THROW_MESSAGE(check_against_manifest(model, wide), Error,
                              "'input_proj.weight' is [256,384], expected [128,384]");

  // a parameter the engine does not know
  model.register_parameter("extra_gate", torch::zeros({4}));
  RELNWM_EXPECT_THROW_MESSAGE(check_against_manifest(model, film), Error, "unexpected 'extra_gate' [4]");

  // loading weights of another config, or exporting under one, is refused
  WorldModelTorch concat_model(concat);
  RELNWM_EXPECT_THROW_MESSAGE(load_from_engine(concat_model, engine::init_world_model_weights(film, 1)), Error,
                              "concat.weight");
  TempDir dir;
  RELNWM_EXPECT_THROW_MESSAGE(export_world_model(concat_model, dir.file("x.safetensors"), film), Error,
                              "missing 'film.weight'");
  WorldModelConfig heads = concat;
  heads.heads = 4;
  RELNWM_EXPECT_THROW_MESSAGE(export_world_model(concat_model, dir.file("x.safetensors"), heads), Error, "heads 4");
}

// The trainer's init follows the spec: the zero-initialised tensors make it predict "no change".
TEST(WorldModelTorchInitParity, SpecZeroInit) {
  WorldModelConfig c;
  torch::manual_seed(1);
  WorldModelTorch model(c);
  for (const char* name : {"film.weight", "film.bias", "tokenfuser.mix.weight", "tokenfuser.mix.bias",
                           "head.out.weight", "head.out.bias"})
    EXPECT_EQ(model.named_parameters()[name].abs().max().item<float>(), 0.0f) << name;
  EXPECT_GT(model.named_parameters()["input_proj.weight"].abs().max().item<float>(), 0.0f);
  const auto in = random_inputs(c, 2);
  torch::NoGradGuard g;
  const auto next = model.forward(in.history, in.actions.select(1, 0));
  EXPECT_TRUE(torch::equal(next, in.history.select(1, c.history - 1)));
  // the same seed gives the same model
  torch::manual_seed(1);
  WorldModelTorch again(c);
  EXPECT_EQ(to_engine_weights(again).blocks.back().qkv.weight, to_engine_weights(model).blocks.back().qkv.weight);
  RELNWM_EXPECT_THROW_MESSAGE(model.forward(in.history.select(1, 0), in.actions.select(1, 0)), Error,
                              "expected [B, T=4, M=49, Ds=384]");
}

}  // namespace
}  // namespace relnwm::train
