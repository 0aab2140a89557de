// The libtorch world model (spec world-model.md §3), the twin of engine/world_model.cpp's naive pass.
#include "engine/train/world_model_torch.hpp"

#include <cmath>
#include <cstring>
#include <set>
#include <type_traits>
#include <utility>
#include <vector>

#include "engine/core/error.hpp"
#include "engine/safetensors.hpp"

namespace relnwm::train {

namespace nn = torch::nn;
namespace F = torch::nn::functional;
using engine::WorldModelConfig;
using engine::WorldModelWeights;

namespace {

using Shape = std::vector<std::int64_t>;

std::string shape_str(c10::IntArrayRef s) {
  std::string out = "[";
  for (std::size_t i = 0; i < s.size(); ++i) out += (i ? "," : "") + std::to_string(s[i]);
  return out + "]";
}

nn::LayerNorm layer_norm(const WorldModelConfig& c) {
  return nn::LayerNorm(nn::LayerNormOptions({c.dim}).eps(c.layer_norm_eps).elementwise_affine(true));
}

nn::Linear linear(std::int64_t in, std::int64_t out) { return nn::Linear(nn::LinearOptions(in, out).bias(true)); }

// Linear(in→hidden) → GELU (exact erf) or SiLU → Linear(hidden→out): indices 0, 1, 2.
nn::Sequential mlp(std::int64_t in, std::int64_t hidden, std::int64_t out, bool silu = false) {
  nn::Sequential s;
  s->push_back(linear(in, hidden));
  if (silu) s->push_back(nn::SiLU());
  else s->push_back(nn::GELU(nn::GELUOptions().approximate("none")));
  s->push_back(linear(hidden, out));
  return s;
}

void zero_(nn::Linear& l) {
  torch::NoGradGuard g;
  l->weight.zero_();
  l->bias.zero_();
}

// Multi-head softmax attention of projected q [B, n, D] on k, v [B, l, D]; heads are contiguous
// column blocks of D (the engine's layout).
torch::Tensor attention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v, int heads) {
  const auto b = q.size(0), n = q.size(1), l = k.size(1), d = q.size(2), hd = d / heads;
  auto split = [&](const torch::Tensor& x, std::int64_t rows) { return x.view({b, rows, heads, hd}).transpose(1, 2); };
  const auto qh = split(q, n), kh = split(k, l), vh = split(v, l);  // [B, H, ·, hd]
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  const auto a = torch::softmax(torch::matmul(qh, kh.transpose(-2, -1)) * scale, -1);
  return torch::matmul(a, vh).transpose(1, 2).reshape({b, n, d});
}

// The engine-side storage of every manifest tensor, in the manifest's order. Checked against
// world_model_manifest on every use, so a drift fails loudly.
// With a mutable `w` the block vector is sized to the config first; a const one must already fit.
template <class W>
auto engine_slots(const WorldModelConfig& c, W& w) {
  using Vec = std::conditional_t<std::is_const_v<W>, const std::vector<float>, std::vector<float>>;
  std::vector<std::pair<std::string, Vec*>> out;
  auto lin = [&](const std::string& n, auto& l) {  // a Linear or a Norm
    out.emplace_back(n + ".weight", &l.weight);
    out.emplace_back(n + ".bias", &l.bias);
  };
  auto& norm = lin;
  auto mlp2 = [&](const std::string& n, auto& m) {
    lin(n + ".0", m.fc0);
    lin(n + ".2", m.fc2);
  };
  if constexpr (!std::is_const_v<W>) w.blocks.resize(static_cast<std::size_t>(c.depth));
  RELNWM_DEMAND(w.blocks.size() == static_cast<std::size_t>(c.depth));
  lin("input_proj", w.input_proj);
  out.emplace_back("pos_time", &w.pos_time);
  out.emplace_back("pos_space", &w.pos_space);
  norm("ln_pos", w.ln_pos);
  mlp2("action_encoder.mlp_x", w.action[0]);
  mlp2("action_encoder.mlp_y", w.action[1]);
  mlp2("action_encoder.mlp_theta", w.action[2]);
  norm("tokenlearner.ln", w.tl_ln);
  mlp2("tokenlearner.mlp", w.tl_mlp);
  if (c.action_fusion == engine::ActionFusion::film) lin("film", w.film);
  else lin("concat", w.concat);
  for (int i = 0; i < c.depth; ++i) {
    auto& b = w.blocks[static_cast<std::size_t>(i)];
    const std::string p = "blocks." + std::to_string(i) + ".";
    norm(p + "ln1", b.ln1);
    lin(p + "attn.qkv", b.qkv);
    lin(p + "attn.proj", b.proj);
    norm(p + "ln2", b.ln2);
    mlp2(p + "mlp", b.mlp);
  }
  norm("tokenfuser.ln_tf", w.tf_ln);
  mlp2("tokenfuser.mlp", w.tf_mlp);
  norm("tokenfuser.ln_mix1", w.mix_ln1);
  lin("tokenfuser.mix", w.mix);
  norm("tokenfuser.ln_mix2", w.mix_ln2);
  if (c.history_block == engine::HistoryBlock::cross_attention) {
    norm("cross_attn.ln_q", w.ln_q);
    lin("cross_attn.q_proj", w.q_proj);
    lin("cross_attn.k_proj", w.k_proj);
    lin("cross_attn.v_proj", w.v_proj);
    lin("cross_attn.o_proj", w.o_proj);
  } else {
    lin("cnn.conv1", w.conv1);
    lin("cnn.conv2", w.conv2);
  }
  norm("head.ln", w.head_ln);
  mlp2("head.mlp", w.head_mlp);
  lin("head.out", w.head_out);

  const auto manifest = engine::world_model_manifest(c);
  bool same = manifest.size() == out.size();
  for (std::size_t i = 0; same && i < out.size(); ++i) same = manifest[i].name == out[i].first;
  if (!same)
    throw Error("train::WorldModelTorch: the engine weight slots no longer follow engine::world_model_manifest "
                "(engine/world_model.cpp changed; update engine_slots in engine/train/world_model_torch.cpp)");
  return out;
}

}  // namespace

// ---- modules ------------------------------------------------------------------------------

ActionEncoderTorch::ActionEncoderTorch(int frequencies, int part) {
  mlp_x = register_module("mlp_x", mlp(2 * frequencies, part, part, /*silu=*/true));
  mlp_y = register_module("mlp_y", mlp(2 * frequencies, part, part, /*silu=*/true));
  mlp_theta = register_module("mlp_theta", mlp(2 * frequencies, part, part, /*silu=*/true));
}

TokenLearnerTorch::TokenLearnerTorch(const WorldModelConfig& c) {
  ln = register_module("ln", layer_norm(c));
  mlp = register_module("mlp", relnwm::train::mlp(c.dim, c.tl_hidden, c.tokens));
}

SelfAttentionTorch::SelfAttentionTorch(int dim) {
  qkv = register_module("qkv", linear(dim, 3 * dim));
  proj = register_module("proj", linear(dim, dim));
}

BlockTorch::BlockTorch(const WorldModelConfig& c) {
  ln1 = register_module("ln1", layer_norm(c));
  attn = register_module("attn", std::make_shared<SelfAttentionTorch>(c.dim));
  ln2 = register_module("ln2", layer_norm(c));
  mlp = register_module("mlp", relnwm::train::mlp(c.dim, c.hidden(), c.dim));
}

TokenFuserTorch::TokenFuserTorch(const WorldModelConfig& c) {
  ln_tf = register_module("ln_tf", layer_norm(c));
  mlp = register_module("mlp", relnwm::train::mlp(c.dim, c.tl_hidden, c.tokens));
  ln_mix1 = register_module("ln_mix1", layer_norm(c));
  mix = register_module("mix", linear(c.tokens, c.tokens));
  ln_mix2 = register_module("ln_mix2", layer_norm(c));
}

CrossAttentionTorch::CrossAttentionTorch(const WorldModelConfig& c) {
  ln_q = register_module("ln_q", layer_norm(c));
  q_proj = register_module("q_proj", linear(c.dim, c.dim));
  k_proj = register_module("k_proj", linear(c.dim, c.dim));
  v_proj = register_module("v_proj", linear(c.dim, c.dim));
  o_proj = register_module("o_proj", linear(c.dim, c.dim));
}

CnnBlockTorch::CnnBlockTorch(const WorldModelConfig& c) {
  conv1 = register_module("conv1", nn::Conv2d(nn::Conv2dOptions(c.history * c.dim, c.dim, 3).padding(1).bias(true)));
  conv2 = register_module("conv2", nn::Conv2d(nn::Conv2dOptions(c.dim, c.dim, 3).padding(1).bias(true)));
}

HeadTorch::HeadTorch(const WorldModelConfig& c) {
  ln = register_module("ln", layer_norm(c));
  mlp = register_module("mlp", relnwm::train::mlp(c.dim, c.hidden(), c.dim));
  out = register_module("out", linear(c.dim, c.state_dim));
}

WorldModelTorch::WorldModelTorch(WorldModelConfig config) : config_(std::move(config)) {
  const WorldModelConfig& c = config_;
  c.validate();
  // registered in the manifest's order, so named_parameters() lists the file's order
  input_proj = register_module("input_proj", linear(c.state_dim, c.dim));
  pos_time = register_parameter("pos_time", torch::randn({c.history, c.dim}) * 0.02);
  pos_space = register_parameter("pos_space", torch::randn({c.state_tokens(), c.dim}) * 0.02);
  ln_pos = register_module("ln_pos", layer_norm(c));
  action_encoder = register_module("action_encoder", std::make_shared<ActionEncoderTorch>(c.frequencies, c.action_part()));
  tokenlearner = register_module("tokenlearner", std::make_shared<TokenLearnerTorch>(c));
  if (c.action_fusion == engine::ActionFusion::film) {
    film = register_module("film", linear(c.action_dim, 2 * c.dim));
    zero_(film);
  } else {
    concat = register_module("concat", linear(c.dim + c.action_dim, c.dim));
  }
  blocks = register_module("blocks", nn::ModuleList());
  for (int i = 0; i < c.depth; ++i) blocks->push_back(std::make_shared<BlockTorch>(c));
  tokenfuser = register_module("tokenfuser", std::make_shared<TokenFuserTorch>(c));
  zero_(tokenfuser->mix);
  if (c.history_block == engine::HistoryBlock::cross_attention)
    cross_attn = register_module("cross_attn", std::make_shared<CrossAttentionTorch>(c));
  else
    cnn = register_module("cnn", std::make_shared<CnnBlockTorch>(c));
  head = register_module("head", std::make_shared<HeadTorch>(c));
  zero_(head->out);

  const auto w = engine::action_frequencies(c.frequencies);
  omegas_ = register_buffer("omegas", torch::tensor(std::vector<float>(w.begin(), w.end()), torch::kFloat32));
  check_against_manifest(*this, c);
}

void WorldModelTorch::check_input(const torch::Tensor& history, const torch::Tensor& action, const char* what) const {
  const WorldModelConfig& c = config_;
  if (history.dim() != 4 || history.size(1) != c.history || history.size(2) != c.state_tokens() ||
      history.size(3) != c.state_dim)
    throw Error(std::string("train::WorldModelTorch::") + what + ": history is " + shape_str(history.sizes()) +
                ", expected [B, T=" + std::to_string(c.history) + ", M=" + std::to_string(c.state_tokens()) +
                ", Ds=" + std::to_string(c.state_dim) + "]");
  const bool steps = std::string(what) == "rollout";
  if (action.dim() != (steps ? 3 : 2) || action.size(0) != history.size(0) || action.size(-1) != 3)
    throw Error(std::string("train::WorldModelTorch::") + what + ": actions are " + shape_str(action.sizes()) +
                (steps ? ", expected [B, H, 3]" : ", expected [B, 3]") + " with B = " +
                std::to_string(history.size(0)));
}

torch::Tensor WorldModelTorch::forward(const torch::Tensor& history, const torch::Tensor& action) {
  check_input(history, action, "forward");
  const WorldModelConfig& c = config_;
  const std::int64_t b = history.size(0), t = c.history, m = c.state_tokens(), d = c.dim, l = c.sequence();

  // 1-2. input projection, positions, LN_pos; row l = τ·M + m
  auto x = input_proj(history) + pos_time.unsqueeze(1) + pos_space;  // [B, T, M, D]
  const auto s_pos = ln_pos(x).reshape({b, l, d});

  // 3. action embedding z = [M_x(ε(x)), M_y(ε(y)), M_θ(ε(θ))]
  const auto arg = action.unsqueeze(-1) * omegas_;                   // [B, 3, F]
  const auto enc = torch::cat({torch::sin(arg), torch::cos(arg)}, -1);  // [B, 3, 2F]
  const auto z = torch::cat({action_encoder->mlp_x->forward(enc.select(1, 0)),
                             action_encoder->mlp_y->forward(enc.select(1, 1)),
                             action_encoder->mlp_theta->forward(enc.select(1, 2))},
                            -1);  // [B, Dz]

  // 4. TokenLearner: one softmax over all L positions per token, pooling S_pos itself
  const auto a = torch::softmax(tokenlearner->mlp->forward(tokenlearner->ln(s_pos)), 1);  // [B, L, K]
  const auto s_tl = torch::matmul(a.transpose(1, 2), s_pos);                              // [B, K, D]

  // 5. action fusion
  torch::Tensor tok;
  if (c.action_fusion == engine::ActionFusion::film) {
    const auto gb = film(z);  // [B, 2D]: γ | β
    tok = (1 + gb.slice(1, 0, d)).unsqueeze(1) * s_tl + gb.slice(1, d, 2 * d).unsqueeze(1);
  } else {
    tok = concat(torch::cat({s_tl, z.unsqueeze(1).expand({b, c.tokens, c.action_dim})}, -1));
  }

  // 6. pre-LN transformer on the K tokens
  for (const auto& mod : *blocks) {
    auto& blk = *mod->as<BlockTorch>();
    const auto qkv = blk.attn->qkv(blk.ln1(tok)).chunk(3, -1);
    tok = tok + blk.attn->proj(attention(qkv[0], qkv[1], qkv[2], c.heads));
    tok = tok + blk.mlp->forward(blk.ln2(tok));
  }

  // 7. TokenFuser: Y = LN_mix2(Mix(LN_mix1(S_at))), Mix a Linear over the token axis; S_tf = S_pos + B·Y
  auto& tf = *tokenfuser;
  const auto y = tf.ln_mix2(tf.mix(tf.ln_mix1(tok).transpose(1, 2)).transpose(1, 2));  // [B, K, D]
  const auto bmix = torch::sigmoid(tf.mlp->forward(tf.ln_tf(s_pos)));                    // [B, L, K]
  const auto s_tf = s_pos + torch::matmul(bmix, y);                                      // [B, L, D]

  // 8. the newest frame reads the history
  const auto q = s_tf.slice(1, (t - 1) * m, t * m);  // [B, M, D]
  torch::Tensor u;
  if (c.history_block == engine::HistoryBlock::cross_attention) {
    auto& ca = *cross_attn;  // no LayerNorm on keys/values
    u = q + ca.o_proj(attention(ca.q_proj(ca.ln_q(q)), ca.k_proj(s_tf), ca.v_proj(s_tf), c.heads));
  } else {
    // [B, T·D, side, side]: channel τ·D + j of frame τ (oldest first), position i·side + j
    const std::int64_t side = c.state_side();
    const auto grid = s_tf.view({b, t, m, d}).permute({0, 1, 3, 2}).reshape({b, t * d, side, side});
    const auto conv = cnn->conv2(F::gelu(cnn->conv1(grid), F::GELUFuncOptions().approximate("none")));
    u = q + conv.reshape({b, d, m}).transpose(1, 2);
  }

  // 9. head, residual to the last state
  const auto h = u + head->mlp->forward(head->ln(u));
  return history.select(1, t - 1) + head->out(h);
}

torch::Tensor WorldModelTorch::rollout(const torch::Tensor& history, const torch::Tensor& actions) {
  check_input(history, actions, "rollout");
  auto window = history;
  std::vector<torch::Tensor> out;
  out.reserve(static_cast<std::size_t>(actions.size(1)));
  for (std::int64_t k = 0; k < actions.size(1); ++k) {
    auto next = forward(window, actions.select(1, k));
    window = torch::cat({window.slice(1, 1), next.unsqueeze(1)}, 1);
    out.push_back(std::move(next));
  }
  return torch::stack(out, 1);
}

// ---- manifest check, load, export ---------------------------------------------------------

void check_against_manifest(const torch::nn::Module& module, const WorldModelConfig& config) {
  std::map<std::string, Shape> have;
  for (const auto& p : module.named_parameters(/*recurse=*/true)) {
    const auto s = p.value().sizes();
    have.emplace(p.key(), Shape(s.begin(), s.end()));
  }
  std::vector<std::string> problems;
  std::set<std::string> expected;
  for (const auto& t : engine::world_model_manifest(config)) {
    expected.insert(t.name);
    const auto it = have.find(t.name);
    if (it == have.end()) problems.push_back("missing '" + t.name + "' " + shape_str(t.shape));
    else if (it->second != t.shape)
      problems.push_back("'" + t.name + "' is " + shape_str(it->second) + ", expected " + shape_str(t.shape));
  }
  for (const auto& [name, shape] : have)
    if (!expected.count(name)) problems.push_back("unexpected '" + name + "' " + shape_str(shape));
  if (problems.empty()) return;
  std::string msg = "train::WorldModelTorch: parameters differ from engine::world_model_manifest (" +
                    std::string(config::enum_name(config.action_fusion)) + ", " +
                    std::string(config::enum_name(config.history_block)) + ", dim " + std::to_string(config.dim) +
                    ", depth " + std::to_string(config.depth) + "): ";
  for (std::size_t i = 0; i < problems.size() && i < 16; ++i) msg += (i ? "; " : "") + problems[i];
  if (problems.size() > 16) msg += "; ... (" + std::to_string(problems.size()) + " differences in all)";
  throw Error(msg);
}

void load_from_engine(WorldModelTorch& model, const WorldModelWeights& weights) {
  const WorldModelConfig& c = model.config();
  engine::check_world_model_weights(c, weights);
  check_against_manifest(model, c);
  auto params = model.named_parameters(/*recurse=*/true);
  torch::NoGradGuard guard;
  for (const auto& [name, src] : engine_slots(c, weights)) {
    auto& p = params[name];
    if (static_cast<std::size_t>(p.numel()) != src->size())
      throw Error("train::load_from_engine: '" + name + "' holds " + std::to_string(src->size()) +
                  " values, the module's is " + shape_str(p.sizes()));
    p.copy_(torch::from_blob(const_cast<float*>(src->data()), p.sizes(), torch::kFloat32));  // read only
  }
}

std::shared_ptr<WorldModelTorch> load_world_model_torch(const std::string& path) {
  auto [config, weights] = engine::read_world_model(engine::SafetensorsFile::open(path));
  auto model = std::make_shared<WorldModelTorch>(config);
  load_from_engine(*model, weights);
  return model;
}

engine::WorldModelWeights to_engine_weights(const WorldModelTorch& model) {
  const WorldModelConfig& c = model.config();
  check_against_manifest(model, c);
  WorldModelWeights w;
  const auto params = model.named_parameters(/*recurse=*/true);
  for (const auto& [name, dest] : engine_slots(c, w)) {
    const auto p = params[name].detach().to(torch::kCPU, torch::kFloat32).contiguous();
    dest->resize(static_cast<std::size_t>(p.numel()));
    std::memcpy(dest->data(), p.data_ptr<float>(), dest->size() * sizeof(float));
  }
  engine::check_world_model_weights(c, w);
  return w;
}

void export_world_model(const WorldModelTorch& model, const std::string& path, const WorldModelConfig& config,
                        const std::map<std::string, std::string>& extra_metadata) {
  check_against_manifest(model, config);
  // what the shapes do not show must match too
  if (config.heads != model.config().heads || config.layer_norm_eps != model.config().layer_norm_eps)
    throw Error("train::export_world_model: config (heads " + std::to_string(config.heads) + ", layer_norm_eps " +
                std::to_string(config.layer_norm_eps) + ") differs from the module's (heads " +
                std::to_string(model.config().heads) + ", layer_norm_eps " +
                std::to_string(model.config().layer_norm_eps) + ")");
  engine::write_world_model(path, config, to_engine_weights(model), extra_metadata);
}

}  // namespace relnwm::train
