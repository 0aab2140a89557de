// Tests for engine/world_model.cpp: config, manifest, init, weights file and the naive forward pass.
#include "engine/world_model.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <functional>
#include <iterator>

#include "engine/cem_planner.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::max_abs_diff;
using test::random_normal;
using test::TempDir;

WorldModelConfig small(ActionFusion fusion = ActionFusion::film, HistoryBlock block = HistoryBlock::cross_attention) {
  WorldModelConfig c;
  c.history = 3;
  c.grid = 3;
  c.state_pool = 1;  // M = 9, a 3x3 grid for the CNN variant
  c.state_dim = 12;
  c.dim = 16;
  c.tokens = 3;
  c.depth = 2;
  c.heads = 2;
  c.mlp_ratio = 2;
  c.frequencies = 4;
  c.action_dim = 12;
  c.tl_hidden = 8;
  c.action_fusion = fusion;
  c.history_block = block;
  return c;
}

std::vector<float> history_of(const WorldModelConfig& c, std::uint64_t seed) {
  return random_normal(static_cast<std::size_t>(c.sequence()) * c.state_dim, seed);
}

std::vector<std::uint8_t> file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

const std::vector<std::pair<ActionFusion, HistoryBlock>> kVariants = {
    {ActionFusion::film, HistoryBlock::cross_attention},
    {ActionFusion::film, HistoryBlock::cnn},
    {ActionFusion::concat, HistoryBlock::cross_attention},
    {ActionFusion::concat, HistoryBlock::cnn}};

std::string variant_name(const WorldModelConfig& c) {
  return std::string(config::enum_name(c.action_fusion)) + "/" + std::string(config::enum_name(c.history_block));
}

// ---- config ------------------------------------------------------------------------------------

TEST(WorldModelConfig, DefaultsAreTheSpecsStartingPoint) {
  const WorldModelConfig c;
  EXPECT_NO_THROW(c.validate());
  EXPECT_EQ(c.state_tokens(), 49);
  EXPECT_EQ(c.sequence(), 4 * 49);
  EXPECT_EQ(c.action_part(), 64);
  EXPECT_EQ(c.metric_waypoint_spacing, 1.0);
  EXPECT_EQ(c.encoder_id, "dinov3_vits16");
  WorldModelConfig unpooled;
  unpooled.state_pool = 1;
  EXPECT_EQ(unpooled.state_tokens(), 196);
}

TEST(WorldModelConfig, RoundTripsThroughJson) {
  WorldModelConfig c = small(ActionFusion::concat, HistoryBlock::cnn);
  c.metric_waypoint_spacing = 0.12;
  c.frame_rate_hz = 5.0;
  c.encoder_id = "dinov3_vits16_random_seed0";
  const auto j = config::to_json(c);
  EXPECT_EQ(j.at("action_fusion"), "concat");
  EXPECT_EQ(j.at("history_block"), "cnn");
  const auto back = config::from_json<WorldModelConfig>(j, "");
  EXPECT_EQ(config::to_json(back), j);
  EXPECT_EQ(back.action_fusion, ActionFusion::concat);
  EXPECT_EQ(back.history_block, HistoryBlock::cnn);
  EXPECT_EQ(back.metric_waypoint_spacing, 0.12);
  EXPECT_EQ(back.encoder_id, "dinov3_vits16_random_seed0");
}

TEST(WorldModelConfig, ErrorsNameTheField) {
  auto load = [](const std::function<void(config::Json&)>& edit) {
    config::Json j = config::to_json(small());
    edit(j);
    return config::from_json<WorldModelConfig>(j, "model");
  };
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["dropout"] = 0.1; }), Error, "model.dropout: unknown key");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["action_dim"] = 13; }), Error, "action_dim");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["state_pool"] = 3; }), Error, "state_pool");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["state_pool"] = 2; }), Error, "state_pool: grid 3");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["heads"] = 3; }), Error, "heads");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["frequencies"] = 1; }), Error, "frequencies");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["depth"] = 0; }), Error, "depth");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["metric_waypoint_spacing"] = 0; }), Error,
                              "metric_waypoint_spacing");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["action_fusion"] = "add"; }), Error,
                              "model.action_fusion: unknown value 'add'");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["history_block"] = "rnn"; }), Error, "history_block");
  RELNWM_EXPECT_THROW_MESSAGE(load([](auto& j) { j["dim"] = "wide"; }), Error, "model.dim: expected integer");
}

// ---- manifest and init ---------------------------------------------------------------------------

TEST(WorldModelManifest, ListsTheTrainersModulePathsWithTheirShapes) {
  WorldModelConfig c;  // the spec's starting sizes (D 256, depth 4), which spell out every shape
  c.dim = 256;
  c.depth = 4;
  c.heads = 8;
  std::map<std::string, std::vector<std::int64_t>> m;
  for (const auto& t : world_model_manifest(c)) EXPECT_TRUE(m.emplace(t.name, t.shape).second) << t.name;
  using S = std::vector<std::int64_t>;
  EXPECT_EQ(m.at("input_proj.weight"), (S{256, 384}));
  EXPECT_EQ(m.at("input_proj.bias"), (S{256}));
  EXPECT_EQ(m.at("pos_time"), (S{4, 256}));
  EXPECT_EQ(m.at("pos_space"), (S{49, 256}));
  EXPECT_EQ(m.at("ln_pos.weight"), (S{256}));
  EXPECT_EQ(m.at("action_encoder.mlp_x.0.weight"), (S{64, 32}));
  EXPECT_EQ(m.at("action_encoder.mlp_theta.2.weight"), (S{64, 64}));
  EXPECT_EQ(m.at("tokenlearner.mlp.0.weight"), (S{64, 256}));
  EXPECT_EQ(m.at("tokenlearner.mlp.2.weight"), (S{8, 64}));
  EXPECT_EQ(m.at("film.weight"), (S{512, 192}));
  EXPECT_EQ(m.at("film.bias"), (S{512}));
  EXPECT_EQ(m.at("blocks.3.attn.qkv.weight"), (S{768, 256}));
  EXPECT_EQ(m.at("blocks.3.mlp.0.weight"), (S{1024, 256}));
  EXPECT_EQ(m.at("blocks.3.mlp.2.weight"), (S{256, 1024}));
  EXPECT_EQ(m.at("tokenfuser.mix.weight"), (S{8, 8}));
  EXPECT_EQ(m.at("tokenfuser.mix.bias"), (S{8}));
  EXPECT_EQ(m.at("tokenfuser.ln_mix2.bias"), (S{256}));
  EXPECT_EQ(m.at("cross_attn.k_proj.weight"), (S{256, 256}));
  EXPECT_EQ(m.at("head.out.weight"), (S{384, 256}));
  EXPECT_EQ(m.at("head.out.bias"), (S{384}));
  EXPECT_EQ(m.count("blocks.4.ln1.weight"), 0u);
  EXPECT_EQ(m.count("concat.weight"), 0u);
  EXPECT_EQ(m.count("cnn.conv1.weight"), 0u);
  // 2 input + 2 pos + 2 ln + 12 action + 2+4 TL + 2 film + 4·12 blocks + 2+4+2+2+2 fuser + 2+8 xattn + 2+4+2 head
  EXPECT_EQ(m.size(), 104u);

  WorldModelConfig v = c;
  v.action_fusion = ActionFusion::concat;
  v.history_block = HistoryBlock::cnn;
  m.clear();
  for (const auto& t : world_model_manifest(v)) m.emplace(t.name, t.shape);
  EXPECT_EQ(m.at("concat.weight"), (S{256, 256 + 192}));
  EXPECT_EQ(m.at("cnn.conv1.weight"), (S{256, 4 * 256, 3, 3}));
  EXPECT_EQ(m.at("cnn.conv2.weight"), (S{256, 256, 3, 3}));
  EXPECT_EQ(m.at("cnn.conv2.bias"), (S{256}));
  EXPECT_EQ(m.count("film.weight"), 0u);
  EXPECT_EQ(m.count("cross_attn.ln_q.weight"), 0u);
}

TEST(WorldModelInit, IsDeterministicPerTensorAndZeroesWhatTheSpecZeroes) {
  const auto a = init_world_model_weights(small(), 5);
  const auto b = init_world_model_weights(small(), 5);
  const auto other = init_world_model_weights(small(), 6);
  EXPECT_EQ(a.input_proj.weight, b.input_proj.weight);
  EXPECT_EQ(a.blocks[1].mlp.fc2.weight, b.blocks[1].mlp.fc2.weight);
  EXPECT_NE(a.input_proj.weight, other.input_proj.weight);
  // one stream per tensor name: the variant does not change the shared tensors
  const auto c = init_world_model_weights(small(ActionFusion::concat, HistoryBlock::cnn), 5);
  EXPECT_EQ(a.input_proj.weight, c.input_proj.weight);
  EXPECT_EQ(a.head_mlp.fc0.weight, c.head_mlp.fc0.weight);
  EXPECT_NE(a.blocks[0].qkv.weight, a.blocks[1].qkv.weight);

  auto all_zero = [](const std::vector<float>& v) {
    return !v.empty() && std::all_of(v.begin(), v.end(), [](float x) { return x == 0.0f; });
  };
  for (const auto* v : {&a.film.weight, &a.film.bias, &a.mix.weight, &a.mix.bias, &a.head_out.weight, &a.head_out.bias})
    EXPECT_TRUE(all_zero(*v));
  EXPECT_FALSE(all_zero(a.input_proj.bias));
  EXPECT_FALSE(all_zero(a.ln_pos.bias));
  const auto r = init_world_model_weights(small(), 5, false);
  for (const auto* v : {&r.film.weight, &r.film.bias, &r.mix.weight, &r.mix.bias, &r.head_out.weight, &r.head_out.bias})
    EXPECT_FALSE(all_zero(*v));
  EXPECT_EQ(r.input_proj.weight, a.input_proj.weight);
}

TEST(WorldModelInit, SizeCheckNamesTheTensor) {
  auto w = init_world_model_weights(small(), 1);
  w.tf_mlp.fc2.bias.pop_back();
  RELNWM_EXPECT_THROW_MESSAGE(check_world_model_weights(small(), w), Error, "'tokenfuser.mlp.2.bias'");
  RELNWM_EXPECT_THROW_MESSAGE(WorldModel(small(), w), Error, "'tokenfuser.mlp.2.bias'");
  auto fewer = init_world_model_weights(small(), 1);
  fewer.blocks.pop_back();
  RELNWM_EXPECT_THROW_MESSAGE(check_world_model_weights(small(), fewer), Error, "1 blocks, expected depth 2");
}

// ---- action encoding -----------------------------------------------------------------------------

TEST(WorldModelActionEncoding, FrequenciesSpanOneToHundredGeometrically) {
  const auto w = action_frequencies(16);
  ASSERT_EQ(w.size(), 16u);
  EXPECT_EQ(w.front(), 1.0f);
  EXPECT_NEAR(w.back(), 100.0f, 1e-4f);
  const double ratio = std::pow(100.0, 1.0 / 15.0);
  for (std::size_t i = 1; i < w.size(); ++i) EXPECT_NEAR(w[i] / w[i - 1], ratio, 1e-6) << i;
  const auto two = action_frequencies(2);
  EXPECT_EQ(two[0], 1.0f);
  EXPECT_NEAR(two[1], 100.0f, 1e-4f);
  RELNWM_EXPECT_THROW_MESSAGE(action_frequencies(1), Error, "frequencies");

  const auto e = action_encoding(w, 0.3f);
  ASSERT_EQ(e.size(), 32u);
  for (std::size_t i = 0; i < 16; ++i) {
    EXPECT_FLOAT_EQ(e[i], std::sin(w[i] * 0.3f));
    EXPECT_FLOAT_EQ(e[16 + i], std::cos(w[i] * 0.3f));
  }
}

// ---- forward pass --------------------------------------------------------------------------------

TEST(WorldModelForward, SpecZeroInitPredictsNoChange) {
  for (const auto& [fusion, block] : kVariants) {
    const auto c = small(fusion, block);
    const WorldModel model(c, init_world_model_weights(c, 3));
    const auto hist = history_of(c, 11);
    const auto next = model.predict_naive(hist, {0.7f, -0.2f, 0.4f});
    const std::size_t frame = static_cast<std::size_t>(c.state_tokens()) * c.state_dim;
    const std::vector<float> last(hist.end() - static_cast<std::ptrdiff_t>(frame), hist.end());
    EXPECT_EQ(next, last) << variant_name(c);
  }
}

TEST(WorldModelForward, DependsOnTheActionAndOnTheOldestFrame) {
  for (const auto& [fusion, block] : kVariants) {
    const auto c = small(fusion, block);
    const WorldModel model(c, init_world_model_weights(c, 4, false));
    const auto hist = history_of(c, 12);
    const std::array<float, 3> act = {0.5f, 0.1f, -0.3f};
    const auto base = model.predict_naive(hist, act);
    ASSERT_EQ(base.size(), static_cast<std::size_t>(c.state_tokens()) * c.state_dim);
    for (float v : base) ASSERT_TRUE(std::isfinite(v)) << variant_name(c);
    EXPECT_EQ(model.predict_naive(hist, act), base) << "deterministic " << variant_name(c);
    for (int i = 0; i < 3; ++i) {
      auto other = act;
      other[static_cast<std::size_t>(i)] += 0.25f;
      EXPECT_GT(max_abs_diff(model.predict_naive(hist, other), base), 1e-4f)
          << "action component " << i << " " << variant_name(c);
    }
    auto older = hist;
    const std::size_t frame = static_cast<std::size_t>(c.state_tokens()) * c.state_dim;
    for (std::size_t j = 0; j < frame; ++j) older[j] += 0.5f;  // frame 0, the oldest
    EXPECT_GT(max_abs_diff(model.predict_naive(older, act), base), 1e-4f) << "frame 0 " << variant_name(c);
  }
}

TEST(WorldModelForward, RejectsAWrongHistorySize) {
  const WorldModel model(small(), init_world_model_weights(small(), 1));
  std::vector<float> hist = history_of(small(), 1);
  hist.pop_back();
  RELNWM_EXPECT_THROW_MESSAGE(model.predict_naive(hist, {0, 0, 0}), Error, "expected [T=3, M=9, Ds=12]");
}

// S_pos, the pooling and the FiLM, recomputed in double by loops from the weights.
TEST(WorldModelForward, EarlyStagesMatchAStraightforwardComputation) {
  WorldModelConfig c = small();
  c.history = 2;
  c.grid = 2;  // M = 4
  c.dim = 8;
  c.tokens = 2;
  c.state_dim = 6;
  const auto w = init_world_model_weights(c, 9, false);
  const WorldModel model(c, w);
  const auto hist = history_of(c, 13);
  const auto tr = model.trace_naive(hist, {0.2f, 0.3f, -0.1f});
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, k = c.tokens, l = t * m;

  std::vector<double> s_pos(static_cast<std::size_t>(l * d));
  for (int tau = 0; tau < t; ++tau)
    for (int j = 0; j < m; ++j) {
      const int row = tau * m + j;
      std::vector<double> x(static_cast<std::size_t>(d));
      for (int o = 0; o < d; ++o) {
        double acc = w.input_proj.bias[o] + w.pos_time[tau * d + o] + w.pos_space[j * d + o];
        for (int i = 0; i < ds; ++i) acc += double(hist[row * ds + i]) * w.input_proj.weight[o * ds + i];
        x[o] = acc;
      }
      double mean = 0, var = 0;
      for (double v : x) mean += v / d;
      for (double v : x) var += (v - mean) * (v - mean) / d;
      for (int o = 0; o < d; ++o)
        s_pos[row * d + o] = (x[o] - mean) / std::sqrt(var + c.layer_norm_eps) * w.ln_pos.weight[o] + w.ln_pos.bias[o];
    }
  for (std::size_t i = 0; i < s_pos.size(); ++i) EXPECT_NEAR(tr.s_pos[i], s_pos[i], 1e-5) << i;

  // TokenLearner: each token's weights are a distribution over all L positions of all frames
  ASSERT_EQ(tr.a.size(), static_cast<std::size_t>(l * k));
  for (int kk = 0; kk < k; ++kk) {
    double sum = 0;
    for (int r = 0; r < l; ++r) {
      EXPECT_GT(tr.a[r * k + kk], 0.0f);
      sum += tr.a[r * k + kk];
    }
    EXPECT_NEAR(sum, 1.0, 1e-6) << kk;
  }
  for (int kk = 0; kk < k; ++kk)
    for (int o = 0; o < d; ++o) {
      double acc = 0;
      for (int r = 0; r < l; ++r) acc += double(tr.a[r * k + kk]) * tr.s_pos[r * d + o];
      EXPECT_NEAR(tr.s_tl[kk * d + o], acc, 1e-5);
    }

  // FiLM: (1 + γ) ⊙ S_tl + β with (γ, β) = Linear_film(z)
  const int dz = c.action_dim;
  for (int kk = 0; kk < k; ++kk)
    for (int o = 0; o < d; ++o) {
      double g = w.film.bias[o], b = w.film.bias[d + o];
      for (int i = 0; i < dz; ++i) {
        g += double(w.film.weight[o * dz + i]) * tr.z[i];
        b += double(w.film.weight[(d + o) * dz + i]) * tr.z[i];
      }
      EXPECT_NEAR(tr.s_fused[kk * d + o], (1 + g) * tr.s_tl[kk * d + o] + b, 1e-5);
    }

  // the x part of z is M_x(ε(x)): Linear -> SiLU -> Linear
  const auto e = action_encoding(action_frequencies(c.frequencies), 0.2f);
  const int p = c.action_part(), f2 = 2 * c.frequencies;
  const auto& mx = w.action[0];
  for (int o = 0; o < p; ++o) {
    double acc = mx.fc2.bias[o];
    for (int h = 0; h < p; ++h) {
      double a = mx.fc0.bias[h];
      for (int i = 0; i < f2; ++i) a += double(mx.fc0.weight[h * f2 + i]) * e[i];
      acc += double(mx.fc2.weight[o * p + h]) * (a / (1 + std::exp(-a)));
    }
    EXPECT_NEAR(tr.z[o], acc, 1e-5) << o;
  }
}

// An independent double-precision transcription of spec §3, loops only, for the whole chain.
struct Ref {
  int rows = 0, cols = 0;
  std::vector<double> v;
  Ref(int r, int c) : rows(r), cols(c), v(static_cast<std::size_t>(r) * c, 0.0) {}
  double& operator()(int r, int c) { return v[static_cast<std::size_t>(r) * cols + c]; }
  double operator()(int r, int c) const { return v[static_cast<std::size_t>(r) * cols + c]; }
};

Ref ref_linear(const Ref& x, const WorldModelWeights::Linear& l) {
  const int out = static_cast<int>(l.bias.size()), in = x.cols;
  Ref y(x.rows, out);
  for (int r = 0; r < x.rows; ++r)
    for (int o = 0; o < out; ++o) {
      double acc = l.bias[o];
      for (int i = 0; i < in; ++i) acc += l.weight[static_cast<std::size_t>(o) * in + i] * x(r, i);
      y(r, o) = acc;
    }
  return y;
}

Ref ref_norm(const Ref& x, const WorldModelWeights::Norm& n, double eps) {
  Ref y(x.rows, x.cols);
  for (int r = 0; r < x.rows; ++r) {
    double mean = 0, var = 0;
    for (int i = 0; i < x.cols; ++i) mean += x(r, i) / x.cols;
    for (int i = 0; i < x.cols; ++i) var += (x(r, i) - mean) * (x(r, i) - mean) / x.cols;
    for (int i = 0; i < x.cols; ++i) y(r, i) = (x(r, i) - mean) / std::sqrt(var + eps) * n.weight[i] + n.bias[i];
  }
  return y;
}

Ref ref_map(Ref x, double (*f)(double)) {
  for (auto& v : x.v) v = f(v);
  return x;
}
double ref_gelu(double x) { return 0.5 * x * (1 + std::erf(x / std::sqrt(2.0))); }
double ref_silu(double x) { return x / (1 + std::exp(-x)); }
double ref_sigmoid(double x) { return 1 / (1 + std::exp(-x)); }

Ref ref_mlp(const Ref& x, const WorldModelWeights::Mlp& m, double (*act)(double)) {
  return ref_linear(ref_map(ref_linear(x, m.fc0), act), m.fc2);
}

Ref ref_add(Ref a, const Ref& b) {
  for (std::size_t i = 0; i < a.v.size(); ++i) a.v[i] += b.v[i];
  return a;
}

Ref ref_rows(const Ref& x, int first, int n, int col0 = 0, int ncols = -1) {
  if (ncols < 0) ncols = x.cols;
  Ref y(n, ncols);
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < ncols; ++c) y(r, c) = x(first + r, col0 + c);
  return y;
}

// softmax(q·kᵀ/√hd)·v per head, heads = contiguous column blocks
Ref ref_attention(const Ref& q, const Ref& k, const Ref& v, int heads) {
  const int hd = q.cols / heads;
  Ref out(q.rows, q.cols);
  for (int h = 0; h < heads; ++h)
    for (int i = 0; i < q.rows; ++i) {
      std::vector<double> s(static_cast<std::size_t>(k.rows));
      double mx = -1e300, sum = 0;
      for (int j = 0; j < k.rows; ++j) {
        double dot = 0;
        for (int e = 0; e < hd; ++e) dot += q(i, h * hd + e) * k(j, h * hd + e);
        s[j] = dot / std::sqrt(double(hd));
        mx = std::max(mx, s[j]);
      }
      for (auto& x : s) sum += (x = std::exp(x - mx));
      for (int e = 0; e < hd; ++e) {
        double acc = 0;
        for (int j = 0; j < k.rows; ++j) acc += s[j] / sum * v(j, h * hd + e);
        out(i, h * hd + e) = acc;
      }
    }
  return out;
}

// 3×3, zero padding 1, PyTorch weight [Cout, Cin, 3, 3], grid row p = i·side + j
Ref ref_conv(const Ref& x, const WorldModelWeights::Linear& l, int side) {
  const int cin = x.cols, cout = static_cast<int>(l.bias.size());
  Ref y(x.rows, cout);
  for (int i = 0; i < side; ++i)
    for (int j = 0; j < side; ++j)
      for (int o = 0; o < cout; ++o) {
        double acc = l.bias[o];
        for (int dy = 0; dy < 3; ++dy)
          for (int dx = 0; dx < 3; ++dx) {
            const int si = i + dy - 1, sj = j + dx - 1;
            if (si < 0 || sj < 0 || si >= side || sj >= side) continue;
            for (int c = 0; c < cin; ++c)
              acc += l.weight[((static_cast<std::size_t>(o) * cin + c) * 3 + dy) * 3 + dx] * x(si * side + sj, c);
          }
        y(i * side + j, o) = acc;
      }
  return y;
}

std::map<std::string, Ref> reference_step(const WorldModelConfig& c, const WorldModelWeights& w,
                                          const std::vector<float>& hist, std::array<float, 3> act) {
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, k = c.tokens, l = t * m;
  const double eps = c.layer_norm_eps;
  std::map<std::string, Ref> out;
  Ref s(l, ds);
  for (std::size_t i = 0; i < s.v.size(); ++i) s.v[i] = hist[i];
  Ref x = ref_linear(s, w.input_proj);
  for (int tau = 0; tau < t; ++tau)
    for (int j = 0; j < m; ++j)
      for (int o = 0; o < d; ++o) x(tau * m + j, o) += w.pos_time[tau * d + o] + w.pos_space[j * d + o];
  const Ref s_pos = ref_norm(x, w.ln_pos, eps);

  Ref z(1, c.action_dim);
  const int f = c.frequencies, p = c.action_part();
  for (int a = 0; a < 3; ++a) {
    Ref e(1, 2 * f);
    for (int i = 0; i < f; ++i) {
      const double omega = std::pow(100.0, double(i) / (f - 1));
      // the engine rounds ω and ω·v to float before sin/cos; do the same so the check is tight
      const double arg = static_cast<float>(static_cast<float>(omega) * act[a]);
      e(0, i) = std::sin(arg);
      e(0, f + i) = std::cos(arg);
    }
    const Ref part = ref_mlp(e, w.action[a], ref_silu);
    for (int i = 0; i < p; ++i) z(0, a * p + i) = part(0, i);
  }

  const Ref logits = ref_mlp(ref_norm(s_pos, w.tl_ln, eps), w.tl_mlp, ref_gelu);  // [L, K]
  Ref a(l, k), s_tl(k, d);
  for (int kk = 0; kk < k; ++kk) {
    double mx = -1e300, sum = 0;
    for (int r = 0; r < l; ++r) mx = std::max(mx, logits(r, kk));
    for (int r = 0; r < l; ++r) sum += (a(r, kk) = std::exp(logits(r, kk) - mx));
    for (int r = 0; r < l; ++r) a(r, kk) /= sum;
    for (int o = 0; o < d; ++o)
      for (int r = 0; r < l; ++r) s_tl(kk, o) += a(r, kk) * s_pos(r, o);
  }

  Ref fused(k, d);
  if (c.action_fusion == ActionFusion::film) {
    const Ref gb = ref_linear(z, w.film);
    for (int kk = 0; kk < k; ++kk)
      for (int o = 0; o < d; ++o) fused(kk, o) = (1 + gb(0, o)) * s_tl(kk, o) + gb(0, d + o);
  } else {
    Ref cat(k, d + c.action_dim);
    for (int kk = 0; kk < k; ++kk) {
      for (int o = 0; o < d; ++o) cat(kk, o) = s_tl(kk, o);
      for (int i = 0; i < c.action_dim; ++i) cat(kk, d + i) = z(0, i);
    }
    fused = ref_linear(cat, w.concat);
  }

  Ref tok = fused;
  for (const auto& b : w.blocks) {
    const Ref qkv = ref_linear(ref_norm(tok, b.ln1, eps), b.qkv);
    const Ref att = ref_attention(ref_rows(qkv, 0, k, 0, d), ref_rows(qkv, 0, k, d, d), ref_rows(qkv, 0, k, 2 * d, d),
                                  c.heads);
    tok = ref_add(tok, ref_linear(att, b.proj));
    tok = ref_add(tok, ref_mlp(ref_norm(tok, b.ln2, eps), b.mlp, ref_gelu));
  }

  const Ref n1 = ref_norm(tok, w.mix_ln1, eps);
  Ref mixed(k, d);
  for (int k2 = 0; k2 < k; ++k2)
    for (int o = 0; o < d; ++o) {
      double acc = w.mix.bias[k2];
      for (int k1 = 0; k1 < k; ++k1) acc += w.mix.weight[k2 * k + k1] * n1(k1, o);
      mixed(k2, o) = acc;
    }
  const Ref y = ref_norm(mixed, w.mix_ln2, eps);
  const Ref bw = ref_map(ref_mlp(ref_norm(s_pos, w.tf_ln, eps), w.tf_mlp, ref_gelu), ref_sigmoid);
  Ref s_tf = s_pos;
  for (int r = 0; r < l; ++r)
    for (int o = 0; o < d; ++o)
      for (int kk = 0; kk < k; ++kk) s_tf(r, o) += bw(r, kk) * y(kk, o);

  const Ref q = ref_rows(s_tf, (t - 1) * m, m);
  Ref u(m, d);
  if (c.history_block == HistoryBlock::cross_attention) {
    const Ref att = ref_attention(ref_linear(ref_norm(q, w.ln_q, eps), w.q_proj), ref_linear(s_tf, w.k_proj),
                                  ref_linear(s_tf, w.v_proj), c.heads);
    u = ref_add(q, ref_linear(att, w.o_proj));
  } else {
    Ref grid(m, t * d);
    for (int tau = 0; tau < t; ++tau)
      for (int j = 0; j < m; ++j)
        for (int o = 0; o < d; ++o) grid(j, tau * d + o) = s_tf(tau * m + j, o);
    u = ref_add(q, ref_conv(ref_map(ref_conv(grid, w.conv1, c.state_side()), ref_gelu), w.conv2, c.state_side()));
  }
  const Ref h = ref_add(u, ref_mlp(ref_norm(u, w.head_ln, eps), w.head_mlp, ref_gelu));
  const Ref next = ref_add(ref_rows(s, (t - 1) * m, m), ref_linear(h, w.head_out));

  out.emplace("s_pos", s_pos);
  out.emplace("z", z);
  out.emplace("a", a);
  out.emplace("s_tl", s_tl);
  out.emplace("s_fused", fused);
  out.emplace("s_at", tok);
  out.emplace("s_tf", s_tf);
  out.emplace("u", u);
  out.emplace("next", next);
  return out;
}

TEST(WorldModelForward, EveryStageMatchesAnIndependentDoubleComputation) {
  for (const auto& [fusion, block] : kVariants) {
    const auto c = small(fusion, block);
    const auto w = init_world_model_weights(c, 10, false);
    const WorldModel model(c, w);
    const auto hist = history_of(c, 14);
    const std::array<float, 3> act = {0.4f, -0.25f, 0.6f};
    const auto tr = model.trace_naive(hist, act);
    const auto ref = reference_step(c, w, hist, act);
    const std::pair<const char*, const std::vector<float>*> stages[] = {
        {"s_pos", &tr.s_pos}, {"z", &tr.z},     {"a", &tr.a}, {"s_tl", &tr.s_tl}, {"s_fused", &tr.s_fused},
        {"s_at", &tr.s_at},   {"s_tf", &tr.s_tf}, {"u", &tr.u}, {"next", &tr.next}};
    for (const auto& [name, got] : stages) {
      const auto& want = ref.at(name).v;
      ASSERT_EQ(got->size(), want.size()) << name;
      double worst = 0, scale = 0;
      for (std::size_t i = 0; i < want.size(); ++i) {
        worst = std::max(worst, std::abs((*got)[i] - want[i]));
        scale = std::max(scale, std::abs(want[i]));
      }
      EXPECT_LE(worst, 1e-5 * std::max(1.0, scale)) << name << " " << variant_name(c) << " (max |ref| " << scale << ")";
    }
    EXPECT_EQ(model.predict_naive(hist, act), tr.next);
  }
}

TEST(WorldModelForward, RolloutSlidesTheWindow) {
  for (const auto& [fusion, block] : kVariants) {
    const auto c = small(fusion, block);
    const WorldModel model(c, init_world_model_weights(c, 7, false));
    const auto hist = history_of(c, 15);
    const std::vector<float> actions = {0.3f, 0.1f, 0.2f, -0.4f, 0.2f, 0.1f};
    const auto one = model.rollout_naive(hist, std::span(actions).first(3));
    const auto first = model.predict_naive(hist, {0.3f, 0.1f, 0.2f});
    EXPECT_EQ(one, first) << variant_name(c);

    const std::size_t frame = static_cast<std::size_t>(c.state_tokens()) * c.state_dim;
    std::vector<float> window(hist.begin() + static_cast<std::ptrdiff_t>(frame), hist.end());
    window.insert(window.end(), first.begin(), first.end());
    const auto second = model.predict_naive(window, {-0.4f, 0.2f, 0.1f});
    const auto two = model.rollout_naive(hist, actions);
    ASSERT_EQ(two.size(), 2 * frame);
    EXPECT_EQ(std::vector<float>(two.begin(), two.begin() + static_cast<std::ptrdiff_t>(frame)), first);
    EXPECT_EQ(std::vector<float>(two.begin() + static_cast<std::ptrdiff_t>(frame), two.end()), second);
    EXPECT_TRUE(model.rollout_naive(hist, std::span<const float>()).empty());
  }
}

// ---- weights file --------------------------------------------------------------------------------

struct Owned {
  std::string name;
  std::vector<std::int64_t> shape;
  std::vector<float> data;
};

// Copies `src` to `dst` after `edit` changed its tensors and metadata.
void rewrite(const std::string& src, const std::string& dst,
             const std::function<void(std::vector<Owned>&, std::map<std::string, std::string>&)>& edit) {
  const auto f = SafetensorsFile::open(src);
  std::vector<Owned> ts;
  for (const auto& t : f.tensors()) ts.push_back({t.name, t.shape, f.read_f32(t.name)});
  auto meta = f.metadata();
  edit(ts, meta);
  std::vector<TensorToWrite> out;
  for (const auto& t : ts) out.push_back({t.name, t.shape, t.data, DType::F32});
  write_safetensors(dst, out, meta);
}

TEST(WorldModelFile, RoundTripsBitExact) {
  for (const auto& [fusion, block] : kVariants) {
    TempDir dir;
    const auto c = small(fusion, block);
    const auto w = init_world_model_weights(c, 21, false);
    write_world_model(dir.file("a.safetensors"), c, w, {{"relnwm.training", "{\"steps\": 0}"}});
    const auto f = SafetensorsFile::open(dir.file("a.safetensors"));
    EXPECT_EQ(f.metadata().at("relnwm.format"), "relnwm-world-model/1");
    EXPECT_EQ(f.metadata().at("relnwm.training"), "{\"steps\": 0}");
    EXPECT_EQ(f.tensors().size(), world_model_manifest(c).size());
    const auto [c2, w2] = read_world_model(f);
    EXPECT_EQ(config::to_json(c2), config::to_json(c));
    EXPECT_EQ(w2.input_proj.weight, w.input_proj.weight);
    EXPECT_EQ(w2.blocks[1].qkv.bias, w.blocks[1].qkv.bias);
    EXPECT_EQ(w2.head_out.weight, w.head_out.weight);
    // every tensor: writing what was read gives the same bytes
    write_world_model(dir.file("b.safetensors"), c2, w2, {{"relnwm.training", "{\"steps\": 0}"}});
    EXPECT_EQ(file_bytes(dir.file("a.safetensors")), file_bytes(dir.file("b.safetensors"))) << variant_name(c);
    const auto hist = history_of(c, 3);
    EXPECT_EQ(WorldModel::load(dir.file("a.safetensors")).predict_naive(hist, {0.1f, 0.2f, 0.3f}),
              WorldModel(c, w).predict_naive(hist, {0.1f, 0.2f, 0.3f}));
  }
}

class WorldModelFileErrors : public ::testing::Test {
 protected:
  void SetUp() override { write_world_model(good(), small(), init_world_model_weights(small(), 2)); }
  std::string good() const { return dir_.file("good.safetensors"); }
  std::string bad() const { return dir_.file("bad.safetensors"); }
  void expect_error(const std::function<void(std::vector<Owned>&, std::map<std::string, std::string>&)>& edit,
                    const std::string& message) {
    rewrite(good(), bad(), edit);
    RELNWM_EXPECT_THROW_MESSAGE(read_world_model(SafetensorsFile::open(bad())), Error, message);
  }
  TempDir dir_;
};

TEST_F(WorldModelFileErrors, MissingTensor) {
  expect_error([](auto& ts, auto&) { std::erase_if(ts, [](const Owned& t) { return t.name == "pos_space"; }); },
               "missing 'pos_space' [9,16]");
}

TEST_F(WorldModelFileErrors, WrongShape) {
  expect_error(
      [](auto& ts, auto&) {
        for (auto& t : ts)
          if (t.name == "blocks.1.attn.qkv.weight") t.shape = {16, 48};
      },
      "'blocks.1.attn.qkv.weight' is [16,48], expected [48,16]");
}

TEST_F(WorldModelFileErrors, UnexpectedTensor) {
  expect_error([](auto& ts, auto&) { ts.push_back({"blocks.2.ln1.weight", {16}, std::vector<float>(16, 1.0f)}); },
               "unexpected tensors: blocks.2.ln1.weight");
}

TEST_F(WorldModelFileErrors, NonFiniteValues) {
  expect_error(
      [](auto& ts, auto&) {
        for (auto& t : ts)
          if (t.name == "head.mlp.0.bias") t.data[3] = std::numeric_limits<float>::quiet_NaN();
      },
      "'head.mlp.0.bias' contains non-finite values");
}

TEST_F(WorldModelFileErrors, WrongOrMissingFormatTag) {
  expect_error([](auto&, auto& meta) { meta["relnwm.format"] = "relnwm-world-model/0"; },
               "'relnwm.format' is 'relnwm-world-model/0', expected 'relnwm-world-model/1'");
  expect_error([](auto&, auto& meta) { meta.erase("relnwm.format"); }, "not a relnwm world model file");
}

TEST_F(WorldModelFileErrors, ConfigWithUnknownKeyOrInvalidField) {
  expect_error(
      [](auto&, auto& meta) {
        auto j = config::parse(meta["relnwm.config"], "test");
        j["temperature"] = 1.0;
        meta["relnwm.config"] = j.dump();
      },
      "metadata 'relnwm.config': temperature: unknown key");
  expect_error(
      [](auto&, auto& meta) {
        auto j = config::parse(meta["relnwm.config"], "test");
        j["action_dim"] = 10;
        meta["relnwm.config"] = j.dump();
      },
      "action_dim: 10 is not a multiple of 3");
  expect_error([](auto&, auto& meta) { meta.erase("relnwm.config"); }, "no 'relnwm.config' metadata");
}

TEST_F(WorldModelFileErrors, VariantMismatchNamesTheTensors) {
  expect_error(
      [](auto&, auto& meta) {
        auto j = config::parse(meta["relnwm.config"], "test");
        j["action_fusion"] = "concat";
        meta["relnwm.config"] = j.dump();
      },
      "missing 'concat.weight' [16,28]");
}

TEST(WorldModelCompatibility, RefusesAnotherEncoderNamingTheField) {
  const VitConfig vits;  // ViT-S/16: embed_dim 384, grid 14 at 224
  EXPECT_NO_THROW(check_compatible(WorldModelConfig{}, vits));
  WorldModelConfig wide;
  wide.state_dim = 768;
  RELNWM_EXPECT_THROW_MESSAGE(check_compatible(wide, vits), Error,
                              "state_dim 768 differs from the encoder's embed_dim 384");
  WorldModelConfig coarse;
  coarse.grid = 7;
  coarse.state_pool = 1;
  RELNWM_EXPECT_THROW_MESSAGE(check_compatible(coarse, vits), Error, "grid 7 differs from the encoder's patch grid 14");
  EXPECT_NO_THROW(check_compatible(coarse, vits, 112));
}

TEST(WorldModelCompatibility, FitsThePlannerToTheModelsUnitsAndTimeStep) {
  WorldModelConfig m;
  m.metric_waypoint_spacing = 0.2;
  m.frame_rate_hz = 2.0;
  PlannerConfig p;
  p.samples = 7;
  p.step_seconds = 0.25;
  p.metric_waypoint_spacing = 1.0;
  const PlannerConfig f = fit_to_model(p, m);
  EXPECT_EQ(f.step_seconds, 0.5);
  EXPECT_EQ(f.metric_waypoint_spacing, 0.2);
  EXPECT_EQ(f.samples, 7);  // the rest is the caller's
}

}  // namespace
}  // namespace relnwm::engine
