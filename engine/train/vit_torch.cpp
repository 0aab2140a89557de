#include "engine/train/vit_torch.hpp"

#include <cmath>
#include <numbers>

#include "engine/core/error.hpp"
#include "engine/kernels.hpp"

namespace relnwm::train {

namespace F = torch::nn::functional;
using engine::VitConfig;

namespace {

// Modules named as the HF port's tensor paths: embeddings.*, layer.{i}.*, norm.*
struct EmbeddingsT : torch::nn::Module {
  EmbeddingsT(const VitConfig& c) {
    cls_token = register_parameter("cls_token", torch::zeros({1, 1, c.embed_dim}));
    register_tokens = register_parameter("register_tokens", torch::zeros({1, c.num_registers, c.embed_dim}));
    patch_embeddings = register_module(
        "patch_embeddings",
        torch::nn::Conv2d(torch::nn::Conv2dOptions(3, c.embed_dim, c.patch_size).stride(c.patch_size).bias(true)));
  }
  torch::Tensor cls_token, register_tokens;
  torch::nn::Conv2d patch_embeddings{nullptr};
};

struct AttentionT : torch::nn::Module {
  explicit AttentionT(int d) {
    q_proj = register_module("q_proj", torch::nn::Linear(d, d));
    k_proj = register_module("k_proj", torch::nn::Linear(torch::nn::LinearOptions(d, d).bias(false)));
    v_proj = register_module("v_proj", torch::nn::Linear(d, d));
    o_proj = register_module("o_proj", torch::nn::Linear(d, d));
  }
  torch::nn::Linear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr}, o_proj{nullptr};
};

struct LayerScaleT : torch::nn::Module {
  explicit LayerScaleT(int d) { lambda1 = register_parameter("lambda1", torch::ones({d})); }
  torch::Tensor lambda1;
};

struct MlpT : torch::nn::Module {
  MlpT(int d, int f) {
    up_proj = register_module("up_proj", torch::nn::Linear(d, f));
    down_proj = register_module("down_proj", torch::nn::Linear(f, d));
  }
  torch::nn::Linear up_proj{nullptr}, down_proj{nullptr};
};

struct LayerT : torch::nn::Module {
  explicit LayerT(const VitConfig& c) {
    const auto ln = [&] {
      return torch::nn::LayerNorm(torch::nn::LayerNormOptions({c.embed_dim}).eps(c.layer_norm_eps));
    };
    norm1 = register_module("norm1", ln());
    attention = register_module("attention", std::make_shared<AttentionT>(c.embed_dim));
    layer_scale1 = register_module("layer_scale1", std::make_shared<LayerScaleT>(c.embed_dim));
    norm2 = register_module("norm2", ln());
    mlp = register_module("mlp", std::make_shared<MlpT>(c.embed_dim, c.ffn_dim));
    layer_scale2 = register_module("layer_scale2", std::make_shared<LayerScaleT>(c.embed_dim));
  }
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr};
  std::shared_ptr<AttentionT> attention;
  std::shared_ptr<LayerScaleT> layer_scale1, layer_scale2;
  std::shared_ptr<MlpT> mlp;
};

torch::Tensor rotate_half(const torch::Tensor& x) {
  const auto half = x.size(-1) / 2;
  return torch::cat({-x.slice(-1, half), x.slice(-1, 0, half)}, -1);
}

// RoPE on the patch rows [.., prefix:, :] only; the prefix tokens pass unchanged (spec §5)
torch::Tensor apply_rope(const torch::Tensor& x, int prefix, const torch::Tensor& sin, const torch::Tensor& cos) {
  const auto patches = x.slice(-2, prefix);
  return torch::cat({x.slice(-2, 0, prefix), patches * cos + rotate_half(patches) * sin}, -2);
}

void copy_into(torch::Tensor dst, const std::vector<float>& src, const std::string& name) {
  if (static_cast<std::int64_t>(src.size()) != dst.numel())
    throw Error("VitTorch: " + name + " has " + std::to_string(src.size()) + " values, expected " +
                std::to_string(dst.numel()));
  torch::NoGradGuard no_grad;
  dst.copy_(torch::from_blob(const_cast<float*>(src.data()), dst.sizes(), torch::kFloat32));
}

std::vector<float> values_of(const torch::Tensor& t) {
  const auto c = t.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  return {c.data_ptr<float>(), c.data_ptr<float>() + c.numel()};
}

}  // namespace

VitTorch::VitTorch(VitConfig config) : config_(config) {
  config_.validate();
  const VitConfig& c = config_;
  register_module("embeddings", std::make_shared<EmbeddingsT>(c));
  auto layers = torch::nn::ModuleList();
  for (int i = 0; i < c.depth; ++i) layers->push_back(std::make_shared<LayerT>(c));
  register_module("layer", layers);
  register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({c.embed_dim}).eps(c.layer_norm_eps)));

  const auto periods = engine::rope_periods(c.head_dim(), c.rope_base, c.rope_periods == engine::RopePeriods::bf16);
  inv_freq_ = 1.0 / torch::tensor(periods, torch::kFloat32);

  // init: truncated normal(0, 0.02) for every weight matrix and token, zero biases, LayerNorm 1/0,
  // LayerScale 0.1 (a small residual branch at the start, as DINOv3's layerscale init)
  torch::NoGradGuard no_grad;
  for (auto& item : named_parameters()) {
    const std::string& name = item.key();
    auto& p = item.value();
    if (name.find("layer_scale") != std::string::npos) p.fill_(0.1);
    else if (name.find("norm") != std::string::npos) p.fill_(name.ends_with(".weight") ? 1.0 : 0.0);
    else if (name.ends_with(".bias")) p.zero_();
    else {
      p.normal_(0.0, 0.02);
      p.clamp_(-0.04, 0.04);
    }
  }
}

torch::Tensor VitTorch::forward(const torch::Tensor& pixels) {
  const VitConfig& c = config_;
  const int p = c.patch_size;
  if (pixels.dim() != 4 || pixels.size(1) != 3 || pixels.size(2) % p || pixels.size(3) % p || pixels.size(2) < p ||
      pixels.size(3) < p)
    throw Error("VitTorch::forward(): pixels must be [B,3,H,W] with H, W positive multiples of the patch size " +
                std::to_string(p));
  const auto b = pixels.size(0);
  const int hp = static_cast<int>(pixels.size(2) / p), wp = static_cast<int>(pixels.size(3) / p);
  const int prefix = c.num_prefix(), hd = c.head_dim(), heads = c.num_heads;
  if (hp != rope_h_ || wp != rope_w_ || rope_sin_.device() != pixels.device()) {
    // patch centres (i + 0.5)/n mapped to (-1, 1), (y, x); angles 2π·coord/period, y periods then x, tiled twice
    const auto ch = (torch::arange(0.5, hp, torch::kFloat32) / hp) * 2 - 1;
    const auto cw = (torch::arange(0.5, wp, torch::kFloat32) / wp) * 2 - 1;
    const auto coords = torch::stack(torch::meshgrid({ch, cw}, "ij"), -1).flatten(0, 1);  // [P,2]
    auto angles = 2.0 * std::numbers::pi * coords.unsqueeze(-1) * inv_freq_.view({1, 1, -1});
    angles = angles.flatten(1, 2).tile({2});  // [P, hd]
    rope_sin_ = torch::sin(angles).to(pixels.device());
    rope_cos_ = torch::cos(angles).to(pixels.device());
    rope_h_ = hp;
    rope_w_ = wp;
  }
  auto& emb = *named_children()["embeddings"]->as<EmbeddingsT>();
  auto t = emb.patch_embeddings->forward(pixels).flatten(2).transpose(1, 2);  // [B,P,D]
  auto x = torch::cat({emb.cls_token.expand({b, -1, -1}), emb.register_tokens.expand({b, -1, -1}), t}, 1);
  const auto n = x.size(1);
  const double scale = 1.0 / std::sqrt(static_cast<double>(hd));
  auto& layers = *named_children()["layer"]->as<torch::nn::ModuleList>();
  for (const auto& m : layers) {
    auto& l = *m->as<LayerT>();
    auto& a = *l.attention;
    auto h = l.norm1->forward(x);
    const auto heads_of = [&](const torch::Tensor& y) { return y.view({b, n, heads, hd}).transpose(1, 2); };
    const auto q = apply_rope(heads_of(a.q_proj->forward(h)), prefix, rope_sin_, rope_cos_);
    const auto k = apply_rope(heads_of(a.k_proj->forward(h)), prefix, rope_sin_, rope_cos_);
    const auto v = heads_of(a.v_proj->forward(h));
    const auto w = torch::softmax(torch::matmul(q, k.transpose(2, 3)) * scale, -1);
    const auto o = torch::matmul(w, v).transpose(1, 2).reshape({b, n, c.embed_dim});
    x = x + a.o_proj->forward(o) * l.layer_scale1->lambda1;
    h = l.mlp->down_proj->forward(F::gelu(l.mlp->up_proj->forward(l.norm2->forward(x))));  // exact erf GELU
    x = x + h * l.layer_scale2->lambda1;
  }
  x = named_children()["norm"]->as<torch::nn::LayerNorm>()->forward(x);
  return x.slice(1, prefix);
}

void VitTorch::load_engine_weights(const engine::VitWeights& w) {
  const VitConfig& c = config_;
  engine::check_vit_weights(c, w);
  auto params = named_parameters();
  const std::size_t d = c.embed_dim;
  auto put = [&](const std::string& name, const std::vector<float>& v) { copy_into(params[name], v, name); };
  put("embeddings.cls_token", w.cls);
  put("embeddings.register_tokens", w.registers);
  put("embeddings.patch_embeddings.weight", w.patch_w);
  put("embeddings.patch_embeddings.bias", w.patch_b);
  for (int i = 0; i < c.depth; ++i) {
    const auto& b = w.blocks[i];
    for (std::size_t j = d; j < 2 * d; ++j)
      if (b.qkv_b[j] != 0.0f) throw Error("VitTorch: block " + std::to_string(i) + " has a K bias (the HF layout has none)");
    const std::string l = "layer." + std::to_string(i) + ".";
    put(l + "norm1.weight", b.norm1_w);
    put(l + "norm1.bias", b.norm1_b);
    const char* parts[] = {"q_proj", "k_proj", "v_proj"};
    for (std::size_t s = 0; s < 3; ++s)
      put(l + "attention." + parts[s] + ".weight", {b.qkv_w.begin() + s * d * d, b.qkv_w.begin() + (s + 1) * d * d});
    put(l + "attention.q_proj.bias", {b.qkv_b.begin(), b.qkv_b.begin() + d});
    put(l + "attention.v_proj.bias", {b.qkv_b.begin() + 2 * d, b.qkv_b.end()});
    put(l + "attention.o_proj.weight", b.proj_w);
    put(l + "attention.o_proj.bias", b.proj_b);
    put(l + "layer_scale1.lambda1", b.ls1);
    put(l + "norm2.weight", b.norm2_w);
    put(l + "norm2.bias", b.norm2_b);
    put(l + "mlp.up_proj.weight", b.fc1_w);
    put(l + "mlp.up_proj.bias", b.fc1_b);
    put(l + "mlp.down_proj.weight", b.fc2_w);
    put(l + "mlp.down_proj.bias", b.fc2_b);
    put(l + "layer_scale2.lambda1", b.ls2);
  }
  put("norm.weight", w.norm_w);
  put("norm.bias", w.norm_b);
}

engine::VitWeights VitTorch::to_engine_weights() const {
  const VitConfig& c = config_;
  const auto params = named_parameters();
  auto get = [&](const std::string& name) { return values_of(params[name]); };
  engine::VitWeights w;
  w.cls = get("embeddings.cls_token");
  w.registers = get("embeddings.register_tokens");
  w.patch_w = get("embeddings.patch_embeddings.weight");
  w.patch_b = get("embeddings.patch_embeddings.bias");
  for (int i = 0; i < c.depth; ++i) {
    const std::string l = "layer." + std::to_string(i) + ".";
    engine::VitWeights::Block b;
    b.norm1_w = get(l + "norm1.weight");
    b.norm1_b = get(l + "norm1.bias");
    for (const char* part : {"q_proj", "k_proj", "v_proj"}) {
      const auto v = get(l + "attention." + part + ".weight");
      b.qkv_w.insert(b.qkv_w.end(), v.begin(), v.end());
    }
    b.qkv_b = get(l + "attention.q_proj.bias");
    b.qkv_b.resize(2 * static_cast<std::size_t>(c.embed_dim), 0.0f);  // no K bias
    const auto vb = get(l + "attention.v_proj.bias");
    b.qkv_b.insert(b.qkv_b.end(), vb.begin(), vb.end());
    b.proj_w = get(l + "attention.o_proj.weight");
    b.proj_b = get(l + "attention.o_proj.bias");
    b.ls1 = get(l + "layer_scale1.lambda1");
    b.norm2_w = get(l + "norm2.weight");
    b.norm2_b = get(l + "norm2.bias");
    b.fc1_w = get(l + "mlp.up_proj.weight");
    b.fc1_b = get(l + "mlp.up_proj.bias");
    b.fc2_w = get(l + "mlp.down_proj.weight");
    b.fc2_b = get(l + "mlp.down_proj.bias");
    b.ls2 = get(l + "layer_scale2.lambda1");
    w.blocks.push_back(std::move(b));
  }
  w.norm_w = get("norm.weight");
  w.norm_b = get("norm.bias");
  return w;
}

void export_vit(const VitTorch& vit, const std::string& path, engine::DType storage,
                const std::map<std::string, std::string>& extra_metadata) {
  engine::write_vit_weights(path, vit.config(), vit.to_engine_weights(), engine::WeightsLayout::hf, extra_metadata,
                            storage);
}

}  // namespace relnwm::train
