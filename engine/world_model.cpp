// The world model's config, weights file, random init and naive forward pass (spec world-model.md).
#include "engine/world_model.hpp"

#include <Eigen/Core>
#include <cmath>
#include <set>
#include <type_traits>

#include "engine/cem_planner.hpp"
#include "engine/kernels.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"

namespace relnwm::engine {

namespace {

constexpr const char* kFormatKey = "relnwm.format";
constexpr const char* kConfigKey = "relnwm.config";
using Shape = std::vector<std::int64_t>;


std::size_t numel(const Shape& s) {
  std::size_t n = 1;
  for (auto d : s) n *= static_cast<std::size_t>(d);
  return n;
}

// How init fills a tensor. `zero_*` are the tensors §3 zero-initialises.
enum class Init { weight, bias, norm_weight, norm_bias, position, zero_weight, zero_bias };

// THE manifest: every tensor of a model of config `c`, its shape, its init rule and its storage in
// `w` (WorldModelWeights or const WorldModelWeights). Init, read, write and the size check all
// walk this one list. With a mutable `w` the block vector is sized to the config first.
template <class W, class Fn>
void for_each_tensor(const WorldModelConfig& c, W& w, Fn&& fn) {
  using Linear = std::conditional_t<std::is_const_v<W>, const WorldModelWeights::Linear, WorldModelWeights::Linear>;
  using Norm = std::conditional_t<std::is_const_v<W>, const WorldModelWeights::Norm, WorldModelWeights::Norm>;
  using Mlp = std::conditional_t<std::is_const_v<W>, const WorldModelWeights::Mlp, WorldModelWeights::Mlp>;
  const std::int64_t t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, k = c.tokens,
                     f = c.frequencies, dz = c.action_dim, p = c.action_part(), h = c.tl_hidden, r = c.hidden();
  auto linear = [&](const std::string& name, Linear& l, Shape shape, bool zero = false) {
    const std::int64_t out = shape[0];
    fn(name + ".weight", std::move(shape), zero ? Init::zero_weight : Init::weight, l.weight);
    fn(name + ".bias", Shape{out}, zero ? Init::zero_bias : Init::bias, l.bias);
  };
  auto norm = [&](const std::string& name, Norm& n) {
    fn(name + ".weight", Shape{d}, Init::norm_weight, n.weight);
    fn(name + ".bias", Shape{d}, Init::norm_bias, n.bias);
  };
  auto mlp = [&](const std::string& name, Mlp& mm, std::int64_t in, std::int64_t hidden, std::int64_t out) {
    linear(name + ".0", mm.fc0, {hidden, in});
    linear(name + ".2", mm.fc2, {out, hidden});
  };
  if constexpr (!std::is_const_v<W>) w.blocks.resize(static_cast<std::size_t>(c.depth));

  linear("input_proj", w.input_proj, {d, ds});
  fn("pos_time", Shape{t, d}, Init::position, w.pos_time);
  fn("pos_space", Shape{m, d}, Init::position, w.pos_space);
  norm("ln_pos", w.ln_pos);
  const char* parts[] = {"mlp_x", "mlp_y", "mlp_theta"};
  for (std::size_t i = 0; i < 3; ++i) mlp(std::string("action_encoder.") + parts[i], w.action[i], 2 * f, p, p);
  norm("tokenlearner.ln", w.tl_ln);
  mlp("tokenlearner.mlp", w.tl_mlp, d, h, k);
  if (c.action_fusion == ActionFusion::film) linear("film", w.film, {2 * d, dz}, true);
  else linear("concat", w.concat, {d, d + dz});
  for (int i = 0; i < c.depth; ++i) {
    auto& b = w.blocks[static_cast<std::size_t>(i)];
    const std::string l = "blocks." + std::to_string(i) + ".";
    norm(l + "ln1", b.ln1);
    linear(l + "attn.qkv", b.qkv, {3 * d, d});
    linear(l + "attn.proj", b.proj, {d, d});
    norm(l + "ln2", b.ln2);
    mlp(l + "mlp", b.mlp, d, r, d);
  }
  norm("tokenfuser.ln_tf", w.tf_ln);
  mlp("tokenfuser.mlp", w.tf_mlp, d, h, k);
  norm("tokenfuser.ln_mix1", w.mix_ln1);
  linear("tokenfuser.mix", w.mix, {k, k}, true);
  norm("tokenfuser.ln_mix2", w.mix_ln2);
  if (c.history_block == HistoryBlock::cross_attention) {
    norm("cross_attn.ln_q", w.ln_q);
    linear("cross_attn.q_proj", w.q_proj, {d, d});
    linear("cross_attn.k_proj", w.k_proj, {d, d});
    linear("cross_attn.v_proj", w.v_proj, {d, d});
    linear("cross_attn.o_proj", w.o_proj, {d, d});
  } else {
    linear("cnn.conv1", w.conv1, {d, t * d, 3, 3});
    linear("cnn.conv2", w.conv2, {d, d, 3, 3});
  }
  norm("head.ln", w.head_ln);
  mlp("head.mlp", w.head_mlp, d, r, d);
  linear("head.out", w.head_out, {ds, d}, true);
}

// ---- the plain forward pass --------------------------------------------------------------------

using MatR = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RowVec = Eigen::Matrix<float, 1, Eigen::Dynamic>;
using CMap = Eigen::Map<const MatR>;
using CRowMap = Eigen::Map<const RowVec>;
using Lin = WorldModelWeights::Linear;

// x [n, in] -> x·Wᵀ + b [n, out]
MatR linear(const MatR& x, const Lin& l) {
  const auto out = static_cast<Eigen::Index>(l.bias.size());
  MatR y = x * CMap(l.weight.data(), out, x.cols()).transpose();
  y.rowwise() += CRowMap(l.bias.data(), out);
  return y;
}

MatR norm(const MatR& x, const WorldModelWeights::Norm& n, float eps) {
  MatR y(x.rows(), x.cols());
  layer_norm(static_cast<int>(x.rows()), static_cast<int>(x.cols()), x.data(), static_cast<int>(x.cols()),
             n.weight.data(), n.bias.data(), eps, y.data(), static_cast<int>(y.cols()));
  return y;
}

MatR gelu(MatR x) {
  gelu_erf(x.data(), static_cast<int>(x.size()));
  return x;
}

MatR silu(const MatR& x) { return (x.array() / (1.0f + (-x.array()).exp())).matrix(); }

MatR sigmoid(const MatR& x) { return (1.0f / (1.0f + (-x.array()).exp())).matrix(); }

enum class Act { gelu, silu };

MatR mlp(const MatR& x, const WorldModelWeights::Mlp& m, Act act) {
  MatR h = linear(x, m.fc0);
  h = act == Act::gelu ? gelu(std::move(h)) : silu(h);
  return linear(h, m.fc2);
}

// Multi-head softmax attention of projected queries q [n, D] on keys k and values v [l, D].
MatR attention(const MatR& q, const MatR& k, const MatR& v, int heads) {
  const auto hd = q.cols() / heads;
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  MatR out(q.rows(), q.cols());
  for (int h = 0; h < heads; ++h) {
    MatR s = (q.middleCols(h * hd, hd) * k.middleCols(h * hd, hd).transpose()) * scale;
    softmax_rows(static_cast<int>(s.rows()), static_cast<int>(s.cols()), s.data(), static_cast<int>(s.cols()));
    out.middleCols(h * hd, hd) = s * v.middleCols(h * hd, hd);
  }
  return out;
}

// 3×3 convolution, zero padding 1, over a side×side grid x [side², Cin] (row p = i·side + j), with
// a PyTorch weight [Cout, Cin, 3, 3].
MatR conv3x3(const MatR& x, const Lin& l, int side) {
  const auto cin = x.cols();
  const auto cout = static_cast<Eigen::Index>(l.bias.size());
  MatR y(x.rows(), cout);
  y.rowwise() = CRowMap(l.bias.data(), cout);
  for (int dy = 0; dy < 3; ++dy)
    for (int dx = 0; dx < 3; ++dx) {
      MatR tap(cout, cin);  // W[:, :, dy, dx]
      for (Eigen::Index o = 0; o < cout; ++o)
        for (Eigen::Index c = 0; c < cin; ++c) tap(o, c) = l.weight[static_cast<std::size_t>(((o * cin + c) * 3 + dy) * 3 + dx)];
      MatR shifted = MatR::Zero(x.rows(), cin);  // row p holds x at (i + dy - 1, j + dx - 1)
      for (int i = 0; i < side; ++i)
        for (int j = 0; j < side; ++j) {
          const int si = i + dy - 1, sj = j + dx - 1;
          if (si >= 0 && si < side && sj >= 0 && sj < side) shifted.row(i * side + j) = x.row(si * side + sj);
        }
      y += shifted * tap.transpose();
    }
  return y;
}

std::vector<float> to_vector(const MatR& m) { return {m.data(), m.data() + m.size()}; }

}  // namespace

// ---- config --------------------------------------------------------------------------------

void WorldModelConfig::validate() const {
  auto positive = [](int v, const char* name) {
    if (v < 1) throw Error(std::string(name) + ": must be >= 1, got " + std::to_string(v));
  };
  positive(history, "history");
  positive(grid, "grid");
  if (state_pool != 1 && state_pool != 2)
    throw Error("state_pool: must be 1 or 2, got " + std::to_string(state_pool));
  if (grid % state_pool != 0)
    throw Error("state_pool: grid " + std::to_string(grid) + " does not divide by " + std::to_string(state_pool));
  positive(state_dim, "state_dim");
  positive(dim, "dim");
  positive(tokens, "tokens");
  positive(depth, "depth");
  positive(heads, "heads");
  if (dim % heads != 0)
    throw Error("heads: dim " + std::to_string(dim) + " is not a multiple of heads " + std::to_string(heads));
  positive(mlp_ratio, "mlp_ratio");
  if (frequencies < 2) throw Error("frequencies: must be >= 2 (ω spans 1..100), got " + std::to_string(frequencies));
  positive(action_dim, "action_dim");
  if (action_dim % 3 != 0)
    throw Error("action_dim: " + std::to_string(action_dim) + " is not a multiple of 3 (x, y, θ parts)");
  positive(tl_hidden, "tl_hidden");
  if (!(layer_norm_eps > 0)) throw Error("layer_norm_eps: must be > 0");
  if (!(metric_waypoint_spacing > 0)) throw Error("metric_waypoint_spacing: must be > 0");
  if (!(frame_rate_hz > 0)) throw Error("frame_rate_hz: must be > 0");
  if (encoder_id.empty()) throw Error("encoder_id: must not be empty");
}

// ---- manifest, init, check -------------------------------------------------------------------

std::vector<WorldModelTensor> world_model_manifest(const WorldModelConfig& config) {
  config.validate();
  WorldModelWeights w;
  std::vector<WorldModelTensor> out;
  for_each_tensor(config, w, [&](const std::string& name, const Shape& shape, Init, std::vector<float>&) {
    out.push_back({name, shape});
  });
  return out;
}

WorldModelWeights init_world_model_weights(const WorldModelConfig& config, std::uint64_t seed,
                                           bool zero_init_as_spec) {
  config.validate();
  WorldModelWeights w;
  // Each tensor draws from its own stream, so adding a tensor never changes the others.
  for_each_tensor(config, w, [&](const std::string& name, const Shape& shape, Init init, std::vector<float>& v) {
    v.assign(numel(shape), 0.0f);
    if (zero_init_as_spec && (init == Init::zero_weight || init == Init::zero_bias)) return;
    float mean = 0.0f, stddev = 0.0f;
    switch (init) {
      case Init::weight:
      case Init::zero_weight: {
        const std::size_t fan_in = numel(shape) / static_cast<std::size_t>(shape[0]);
        stddev = 1.0f / std::sqrt(static_cast<float>(fan_in));
        break;
      }
      case Init::bias:
      case Init::zero_bias: stddev = 0.05f; break;
      case Init::norm_weight: mean = 1.0f, stddev = 0.1f; break;
      case Init::norm_bias: stddev = 0.05f; break;
      case Init::position: stddev = 0.5f; break;
    }
    Rng rng(seed, Rng::stream_of(name));
    for (auto& x : v) x = mean + rng.normal() * stddev;  // built with -ffp-contract=off: no FMA
  });
  return w;
}

void check_world_model_weights(const WorldModelConfig& config, const WorldModelWeights& weights) {
  config.validate();
  if (weights.blocks.size() != static_cast<std::size_t>(config.depth))
    throw Error("world model weights: " + std::to_string(weights.blocks.size()) + " blocks, expected depth " +
                std::to_string(config.depth));
  for_each_tensor(config, weights, [&](const std::string& name, const Shape& shape, Init, const std::vector<float>& v) {
    if (v.size() != numel(shape))
      throw Error("world model weights: '" + name + "' holds " + std::to_string(v.size()) + " values, expected " +
                  shape_str(shape));
  });
}

// ---- file ------------------------------------------------------------------------------------

void write_world_model(const std::string& path, const WorldModelConfig& config, const WorldModelWeights& weights,
                       const std::map<std::string, std::string>& extra_metadata) {
  check_world_model_weights(config, weights);
  std::vector<TensorToWrite> out;
  for_each_tensor(config, weights, [&](const std::string& name, const Shape& shape, Init, const std::vector<float>& v) {
    out.push_back({name, shape, v, DType::F32});
  });
  std::map<std::string, std::string> meta = extra_metadata;
  meta["format"] = "pt";
  meta[kFormatKey] = kWorldModelFormat;
  meta[kConfigKey] = config::to_json(config).dump();
  write_safetensors(path, out, meta);
}

std::pair<WorldModelConfig, WorldModelWeights> read_world_model(const SafetensorsFile& file) {
  const auto& meta = file.metadata();
  const auto fmt = meta.find(kFormatKey);
  if (fmt == meta.end())
    throw Error(file.source() + ": no '" + kFormatKey + "' metadata: not a relnwm world model file");
  if (fmt->second != kWorldModelFormat)
    throw Error(file.source() + ": metadata '" + kFormatKey + "' is '" + fmt->second + "', expected '" +
                kWorldModelFormat + "'");
  const auto cfg = meta.find(kConfigKey);
  if (cfg == meta.end()) throw Error(file.source() + ": no '" + kConfigKey + "' metadata");
  WorldModelConfig config;
  try {
    config = config::from_json<WorldModelConfig>(config::parse(cfg->second, kConfigKey), "");
  } catch (const Error& e) {
    throw e.with_context(file.source() + ": metadata '" + kConfigKey + "'");
  }

  WorldModelWeights w;
  std::vector<ExpectedTensor> expected;
  for_each_tensor(config, w, [&](const std::string& name, const Shape& shape, Init, std::vector<float>& dest) {
    expected.push_back({name, shape, &dest});
  });
  read_expected(file, expected,
                "the world model its config describes (" + std::string(config::enum_name(config.action_fusion)) + ", " +
                    std::string(config::enum_name(config.history_block)) + ", dim " + std::to_string(config.dim) +
                    ", depth " + std::to_string(config.depth) + ")");
  return {config, std::move(w)};
}

void check_compatible(const WorldModelConfig& model, const VitConfig& encoder, int image_size) {
  if (model.state_dim != encoder.embed_dim)
    throw Error("world model state_dim " + std::to_string(model.state_dim) + " differs from the encoder's embed_dim " +
                std::to_string(encoder.embed_dim) + " (encoder_id '" + model.encoder_id + "')");
  const int grid = image_size / encoder.patch_size;
  if (model.grid != grid)
    throw Error("world model grid " + std::to_string(model.grid) + " differs from the encoder's patch grid " +
                std::to_string(grid) + " at " + std::to_string(image_size) + "x" + std::to_string(image_size) +
                " (patch_size " + std::to_string(encoder.patch_size) + ")");
}

int image_size_for(const WorldModelConfig& model, const VitConfig& encoder, int requested) {
  const int size = requested > 0 ? requested : model.grid * encoder.patch_size;
  check_compatible(model, encoder, size);
  return size;
}

PlannerConfig fit_to_model(PlannerConfig planner, const WorldModelConfig& model) {
  planner.metric_waypoint_spacing = model.metric_waypoint_spacing;
  planner.step_seconds = 1.0 / model.frame_rate_hz;
  return planner;
}

// ---- action encoding ---------------------------------------------------------------------------

std::vector<float> action_frequencies(int frequencies) {
  if (frequencies < 2) throw Error("action_frequencies: frequencies must be >= 2");
  std::vector<float> w(static_cast<std::size_t>(frequencies));
  for (int i = 0; i < frequencies; ++i)
    w[static_cast<std::size_t>(i)] =
        static_cast<float>(std::exp(static_cast<double>(i) / (frequencies - 1) * std::log(100.0)));
  return w;
}

std::vector<float> action_encoding(std::span<const float> omegas, float v) {
  const std::size_t f = omegas.size();
  std::vector<float> e(2 * f);
  for (std::size_t i = 0; i < f; ++i) {
    e[i] = std::sin(omegas[i] * v);
    e[f + i] = std::cos(omegas[i] * v);
  }
  return e;
}

// ---- the model ---------------------------------------------------------------------------------

WorldModel::WorldModel(WorldModelConfig config, WorldModelWeights weights)
    : config_(std::move(config)), weights_(std::move(weights)) {
  check_world_model_weights(config_, weights_);
  omegas_ = action_frequencies(config_.frequencies);
}

WorldModel WorldModel::load(const std::string& path) {
  auto [config, weights] = read_world_model(SafetensorsFile::open(path));
  return WorldModel(std::move(config), std::move(weights));
}

WorldModel::Trace WorldModel::trace_naive(std::span<const float> history, std::array<float, 3> action) const {
  const WorldModelConfig& c = config_;
  const WorldModelWeights& w = weights_;
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, l = c.sequence();
  const float eps = c.layer_norm_eps;
  if (history.size() != static_cast<std::size_t>(l) * ds)
    throw Error("world model: history holds " + std::to_string(history.size()) + " values, expected [T=" +
                std::to_string(t) + ", M=" + std::to_string(m) + ", Ds=" + std::to_string(ds) + "]");
  Trace tr;

  // 1-2. per-frame input projection, positions, LN_pos; row l = τ·M + m
  const CMap s(history.data(), l, ds);
  MatR x = linear(s, w.input_proj);
  const CMap p_time(w.pos_time.data(), t, d), p_space(w.pos_space.data(), m, d);
  for (int tau = 0; tau < t; ++tau)
    for (int j = 0; j < m; ++j) x.row(tau * m + j) += p_time.row(tau) + p_space.row(j);
  const MatR s_pos = norm(x, w.ln_pos, eps);

  // 3. action embedding z = [M_x(ε(x)), M_y(ε(y)), M_θ(ε(θ))]
  MatR z(1, c.action_dim);
  for (int i = 0; i < 3; ++i) {
    const auto e = action_encoding(omegas_, action[static_cast<std::size_t>(i)]);
    const MatR enc = CMap(e.data(), 1, static_cast<Eigen::Index>(e.size()));
    z.middleCols(i * c.action_part(), c.action_part()) = mlp(enc, w.action[static_cast<std::size_t>(i)], Act::silu);
  }

  // 4. TokenLearner: one softmax over all L positions per token, pooling S_pos itself
  MatR a_t = mlp(norm(s_pos, w.tl_ln, eps), w.tl_mlp, Act::gelu).transpose();  // [K, L]
  softmax_rows(static_cast<int>(a_t.rows()), l, a_t.data(), l);
  const MatR s_tl = a_t * s_pos;  // Aᵀ·S_pos [K, D]

  // 5. action fusion
  MatR fused;
  if (c.action_fusion == ActionFusion::film) {
    const MatR gb = linear(z, w.film);  // [1, 2D]: γ | β
    fused = s_tl;
    fused.array().rowwise() *= (1.0f + gb.leftCols(d).array()).row(0);
    fused.rowwise() += gb.rightCols(d).row(0);
  } else {
    MatR cat(c.tokens, d + c.action_dim);
    cat.leftCols(d) = s_tl;
    cat.rightCols(c.action_dim).rowwise() = z.row(0);
    fused = linear(cat, w.concat);
  }

  // 6. pre-LN transformer on the K tokens
  MatR tok = fused;
  for (const auto& b : w.blocks) {
    const MatR qkv = linear(norm(tok, b.ln1, eps), b.qkv);
    tok += linear(attention(qkv.leftCols(d), qkv.middleCols(d, d), qkv.rightCols(d), c.heads), b.proj);
    tok += mlp(norm(tok, b.ln2, eps), b.mlp, Act::gelu);
  }
  const MatR& s_at = tok;

  // 7. TokenFuser: Y = LN_mix2(Mix(LN_mix1(S_at))), Mix over the token axis; S_tf = S_pos + B·Y
  MatR mixed = CMap(w.mix.weight.data(), c.tokens, c.tokens) * norm(s_at, w.mix_ln1, eps);
  mixed.colwise() += Eigen::Map<const Eigen::VectorXf>(w.mix.bias.data(), c.tokens);
  const MatR y = norm(mixed, w.mix_ln2, eps);
  const MatR bmix = sigmoid(mlp(norm(s_pos, w.tf_ln, eps), w.tf_mlp, Act::gelu));  // [L, K]
  const MatR s_tf = s_pos + bmix * y;

  // 8. the newest frame reads the history
  const MatR q = s_tf.bottomRows(m);
  MatR u;
  if (c.history_block == HistoryBlock::cross_attention) {
    // no LayerNorm on keys/values (spec §3 step 8)
    const MatR att = attention(linear(norm(q, w.ln_q, eps), w.q_proj), linear(s_tf, w.k_proj),
                               linear(s_tf, w.v_proj), c.heads);
    u = q + linear(att, w.o_proj);
  } else {
    // the newest frame's grid with every frame's grid as channels: channel τ·D + j, oldest first
    MatR grid(m, static_cast<Eigen::Index>(t) * d);
    for (int tau = 0; tau < t; ++tau) grid.middleCols(tau * d, d) = s_tf.middleRows(tau * m, m);
    u = q + conv3x3(gelu(conv3x3(grid, w.conv1, c.state_side())), w.conv2, c.state_side());
  }

  // 9. head, residual to the last state
  const MatR h = u + mlp(norm(u, w.head_ln, eps), w.head_mlp, Act::gelu);
  const MatR next = s.bottomRows(m) + linear(h, w.head_out);

  tr.s_pos = to_vector(s_pos);
  tr.z = to_vector(z);
  tr.a = to_vector(a_t.transpose());
  tr.s_tl = to_vector(s_tl);
  tr.s_fused = to_vector(fused);
  tr.s_at = to_vector(s_at);
  tr.s_tf = to_vector(s_tf);
  tr.u = to_vector(u);
  tr.next = to_vector(next);
  return tr;
}

std::vector<float> WorldModel::predict_naive(std::span<const float> history, std::array<float, 3> action) const {
  return trace_naive(history, action).next;
}

std::vector<float> WorldModel::rollout_naive(std::span<const float> history, std::span<const float> actions) const {
  const std::size_t frame = static_cast<std::size_t>(config_.state_tokens()) * config_.state_dim;
  if (history.size() != frame * config_.history)
    throw Error("world model: rollout history holds " + std::to_string(history.size()) + " values, expected " +
                std::to_string(frame * config_.history));
  if (actions.size() % 3 != 0)
    throw Error("world model: rollout actions hold " + std::to_string(actions.size()) + " values, not [H, 3]");
  const std::size_t steps = actions.size() / 3;
  std::vector<float> window(history.begin(), history.end());
  std::vector<float> out;
  out.reserve(steps * frame);
  for (std::size_t k = 0; k < steps; ++k) {
    const auto next = predict_naive(window, {actions[3 * k], actions[3 * k + 1], actions[3 * k + 2]});
    out.insert(out.end(), next.begin(), next.end());
    window.erase(window.begin(), window.begin() + static_cast<std::ptrdiff_t>(frame));
    window.insert(window.end(), next.begin(), next.end());
  }
  return out;
}

}  // namespace relnwm::engine
