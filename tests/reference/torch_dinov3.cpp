// The libtorch reference of the DINOv3 ViT (spec §3-§5, §7), modelled on HF's modeling_dinov3_vit.py.
#include "tests/reference/torch_dinov3.hpp"

#include <dlfcn.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <numbers>
#include <type_traits>

#include "engine/core/error.hpp"
#include "engine/safetensors.hpp"

namespace relnwm::testref {

namespace F = torch::nn::functional;

TorchVitConfig torch_config(const engine::VitConfig& c) {
  TorchVitConfig t;
  t.patch_size = c.patch_size;
  t.embed_dim = c.embed_dim;
  t.depth = c.depth;
  t.num_heads = c.num_heads;
  t.ffn_dim = c.ffn_dim;
  t.num_registers = c.num_registers;
  t.eps = c.layer_norm_eps;
  t.rope_base = c.rope_base;
  t.bf16_periods = c.rope_periods == engine::RopePeriods::bf16;
  return t;
}

std::map<std::string, torch::Tensor> load_hf_weights(const std::string& safetensors_path) {
  const auto file = engine::SafetensorsFile::open(safetensors_path);
  std::map<std::string, torch::Tensor> out;
  for (const auto& info : file.tensors()) {
    if (info.dtype != engine::DType::F32 && info.dtype != engine::DType::F16 && info.dtype != engine::DType::BF16)
      continue;
    auto t = torch::empty(info.shape, torch::kFloat32);
    file.read_f32(info, std::span<float>(t.data_ptr<float>(), static_cast<std::size_t>(t.numel())));
    out.emplace(info.name, std::move(t));
  }
  return out;
}

TorchVitConfig infer_torch_config(const std::string& safetensors_path) {
  const auto file = engine::SafetensorsFile::open(safetensors_path);
  TorchVitConfig c;
  const auto md = file.metadata().find("relnwm.vit_config");
  if (md != file.metadata().end()) {
    const auto j = nlohmann::json::parse(md->second, nullptr, /*allow_exceptions=*/false);
    if (!j.is_object()) throw Error(safetensors_path + ": metadata relnwm.vit_config is not a JSON object");
    auto get = [&](const char* key, auto& field) {
      if (j.contains(key) && j[key].is_number()) field = j[key].get<std::remove_reference_t<decltype(field)>>();
    };
    get("patch_size", c.patch_size);
    get("embed_dim", c.embed_dim);
    get("depth", c.depth);
    get("num_heads", c.num_heads);
    get("ffn_dim", c.ffn_dim);
    get("num_registers", c.num_registers);
    get("layer_norm_eps", c.eps);
    get("rope_base", c.rope_base);
    if (j.contains("rope_periods") && j["rope_periods"].is_string())
      c.bf16_periods = j["rope_periods"].get<std::string>() == "bf16";
  }
  // the shapes are the truth for every size they determine
  auto shape = [&](const std::string& name) -> const std::vector<std::int64_t>* {
    const auto* t = file.find(name);
    return t ? &t->shape : nullptr;
  };
  if (const auto* s = shape("embeddings.patch_embeddings.weight"); s && s->size() == 4) {
    c.embed_dim = static_cast<int>((*s)[0]);
    c.patch_size = static_cast<int>((*s)[2]);
  }
  if (const auto* s = shape("embeddings.register_tokens"); s && s->size() == 3) c.num_registers = static_cast<int>((*s)[1]);
  if (const auto* s = shape("layer.0.mlp.up_proj.weight"); s && s->size() == 2) c.ffn_dim = static_cast<int>((*s)[0]);
  int depth = 0;
  while (file.find("layer." + std::to_string(depth) + ".norm1.weight")) ++depth;
  if (depth > 0) c.depth = depth;
  return c;
}

namespace {

std::string shape_str(c10::IntArrayRef shape) {
  std::string s = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ',';
    s += std::to_string(shape[i]);
  }
  s += ']';
  return s;
}

torch::Tensor take(std::map<std::string, torch::Tensor>& w, const std::string& name, std::vector<int64_t> shape) {
  const auto it = w.find(name);
  if (it == w.end()) throw Error("TorchDinov3: missing tensor '" + name + "'");
  auto t = it->second.to(torch::kFloat32).contiguous().clone();  // owned: later edits of the map don't leak in
  if (t.sizes() != c10::IntArrayRef(shape))
    throw Error("TorchDinov3: tensor '" + name + "' is " + shape_str(t.sizes()) + ", expected " + shape_str(shape));
  return t;
}

torch::Tensor rotate_half(const torch::Tensor& x) {
  const auto half = x.size(-1) / 2;
  const auto x1 = x.slice(-1, 0, half);
  const auto x2 = x.slice(-1, half);
  return torch::cat({-x2, x1}, -1);
}

// HF apply_rotary_pos_emb: the leading tokens beyond the patches (CLS, registers) pass unchanged
torch::Tensor apply_rope(const torch::Tensor& x, const torch::Tensor& sin, const torch::Tensor& cos) {
  const auto num_tokens = x.size(-2);
  const auto num_patches = sin.size(-2);
  const auto num_prefix = num_tokens - num_patches;
  const auto prefix = x.slice(-2, 0, num_prefix);
  const auto patches = x.slice(-2, num_prefix);
  return torch::cat({prefix, patches * cos + rotate_half(patches) * sin}, -2);
}

torch::Tensor layer_norm(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b, double eps) {
  return F::layer_norm(x, F::LayerNormFuncOptions({x.size(-1)}).weight(w).bias(b).eps(eps));
}

}  // namespace

TorchDinov3::TorchDinov3(std::map<std::string, torch::Tensor> w, TorchVitConfig config) : config_(config) {
  const int64_t d = config_.embed_dim, p = config_.patch_size, r = config_.num_registers, f = config_.ffn_dim;
  if (config_.num_heads <= 0 || d % config_.num_heads != 0 || (d / config_.num_heads) % 4 != 0)
    throw Error("TorchDinov3: embed_dim must split into heads whose width is a multiple of 4");
  cls_token_ = take(w, "embeddings.cls_token", {1, 1, d});
  register_tokens_ = take(w, "embeddings.register_tokens", {1, r, d});
  patch_w_ = take(w, "embeddings.patch_embeddings.weight", {d, 3, p, p});
  patch_b_ = take(w, "embeddings.patch_embeddings.bias", {d});
  for (int i = 0; i < config_.depth; ++i) {
    const std::string pre = "layer." + std::to_string(i) + ".";
    Layer l;
    l.norm1_w = take(w, pre + "norm1.weight", {d});
    l.norm1_b = take(w, pre + "norm1.bias", {d});
    l.q_w = take(w, pre + "attention.q_proj.weight", {d, d});
    l.q_b = take(w, pre + "attention.q_proj.bias", {d});
    l.k_w = take(w, pre + "attention.k_proj.weight", {d, d});
    if (w.count(pre + "attention.k_proj.bias")) l.k_b = take(w, pre + "attention.k_proj.bias", {d});  // key_bias=True
    l.v_w = take(w, pre + "attention.v_proj.weight", {d, d});
    l.v_b = take(w, pre + "attention.v_proj.bias", {d});
    l.o_w = take(w, pre + "attention.o_proj.weight", {d, d});
    l.o_b = take(w, pre + "attention.o_proj.bias", {d});
    l.ls1 = take(w, pre + "layer_scale1.lambda1", {d});
    l.norm2_w = take(w, pre + "norm2.weight", {d});
    l.norm2_b = take(w, pre + "norm2.bias", {d});
    l.up_w = take(w, pre + "mlp.up_proj.weight", {f, d});
    l.up_b = take(w, pre + "mlp.up_proj.bias", {f});
    l.down_w = take(w, pre + "mlp.down_proj.weight", {d, f});
    l.down_b = take(w, pre + "mlp.down_proj.bias", {d});
    l.ls2 = take(w, pre + "layer_scale2.lambda1", {d});
    layers_.push_back(std::move(l));
  }
  norm_w_ = take(w, "norm.weight", {d});
  norm_b_ = take(w, "norm.bias", {d});

  // periods[k] = base^(2k / (head_dim/2)) = base^(4k / head_dim), k < head_dim/4 (spec §5)
  const int64_t head_dim = d / config_.num_heads;
  auto periods = torch::pow(config_.rope_base, torch::arange(head_dim / 4, torch::kFloat32) * (4.0 / head_dim));
  if (config_.bf16_periods) periods = periods.to(torch::kBFloat16).to(torch::kFloat32);
  inv_freq_ = 1.0 / periods;
}

torch::Tensor TorchDinov3::periods() const { return 1.0 / inv_freq_; }

std::pair<torch::Tensor, torch::Tensor> TorchDinov3::rope_sin_cos(int64_t hp, int64_t wp) const {
  // HF get_patches_center_coordinates: centres (i + 0.5)/n mapped to (-1, 1), "ij" order (y, x)
  const auto coords_h = torch::arange(0.5, static_cast<double>(hp), torch::kFloat32) / static_cast<double>(hp);
  const auto coords_w = torch::arange(0.5, static_cast<double>(wp), torch::kFloat32) / static_cast<double>(wp);
  auto coords = torch::stack(torch::meshgrid({coords_h, coords_w}, "ij"), -1).flatten(0, 1);  // [P,2]
  coords = 2.0 * coords - 1.0;
  // angles [P, 2, hd/4] -> [P, hd/2] (y periods then x periods) -> tile(2) -> [P, hd]
  auto angles = 2.0 * std::numbers::pi * coords.unsqueeze(-1) * inv_freq_.view({1, 1, -1});
  angles = angles.flatten(1, 2).tile({2});
  return {torch::sin(angles), torch::cos(angles)};
}

torch::Tensor TorchDinov3::attention(const Layer& l, const torch::Tensor& x, const torch::Tensor& sin,
                                     const torch::Tensor& cos) const {
  const auto b = x.size(0), n = x.size(1);
  const int64_t heads = config_.num_heads, head_dim = config_.embed_dim / config_.num_heads;
  const double scaling = 1.0 / std::sqrt(static_cast<double>(head_dim));
  auto q = F::linear(x, l.q_w, l.q_b).view({b, n, heads, head_dim}).transpose(1, 2);  // [B,h,N,hd]
  auto k = F::linear(x, l.k_w, l.k_b).view({b, n, heads, head_dim}).transpose(1, 2);
  auto v = F::linear(x, l.v_w, l.v_b).view({b, n, heads, head_dim}).transpose(1, 2);
  q = apply_rope(q, sin, cos);
  k = apply_rope(k, sin, cos);
  // HF eager_attention_forward
  auto weights = torch::matmul(q, k.transpose(2, 3)) * scaling;
  weights = torch::softmax(weights, -1, torch::kFloat32);
  auto o = torch::matmul(weights, v).transpose(1, 2).contiguous().reshape({b, n, config_.embed_dim});
  return F::linear(o, l.o_w, l.o_b);
}

TorchDinov3::Output TorchDinov3::forward(const torch::Tensor& pixel_values) const {
  torch::InferenceMode guard;
  const int64_t p = config_.patch_size;
  if (pixel_values.dim() != 4 || pixel_values.size(1) != 3)
    throw Error("TorchDinov3::forward(): pixel_values must be [B,3,H,W]");
  if (pixel_values.size(2) % p != 0 || pixel_values.size(3) % p != 0 || pixel_values.size(2) < p ||
      pixel_values.size(3) < p)
    throw Error("TorchDinov3::forward(): H and W must be positive multiples of the patch size");
  const auto b = pixel_values.size(0);
  const auto hp = pixel_values.size(2) / p, wp = pixel_values.size(3) / p;

  // embeddings
  auto t = F::conv2d(pixel_values.to(torch::kFloat32), patch_w_, F::Conv2dFuncOptions().bias(patch_b_).stride(p));
  t = t.flatten(2).transpose(1, 2);  // [B,P,D]
  auto x = torch::cat({cls_token_.expand({b, -1, -1}), register_tokens_.expand({b, -1, -1}), t}, 1);

  const auto [sin, cos] = rope_sin_cos(hp, wp);
  for (const auto& l : layers_) {
    auto h = layer_norm(x, l.norm1_w, l.norm1_b, config_.eps);
    x = x + attention(l, h, sin, cos) * l.ls1;
    h = layer_norm(x, l.norm2_w, l.norm2_b, config_.eps);
    h = F::linear(F::gelu(F::linear(h, l.up_w, l.up_b)), l.down_w, l.down_b);  // exact erf GELU
    x = x + h * l.ls2;
  }
  const auto y = layer_norm(x, norm_w_, norm_b_, config_.eps);

  const int64_t r = config_.num_registers;
  Output out;
  out.cls = y.select(1, 0).contiguous();
  out.registers = y.slice(1, 1, 1 + r).contiguous();
  out.patches = y.slice(1, 1 + r).contiguous();
  return out;
}

void set_torch_threads(int n) {
  at::set_num_threads(n);
  using SetThreads = void (*)(int);
  // looked up at run time: libtorch may use another BLAS, and nothing here links OpenBLAS itself
  if (auto* f = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) f(n);
}

torch::Tensor torch_resize_antialias(const torch::Tensor& chw, int out_h, int out_w) {
  torch::InferenceMode guard;
  auto x = chw.to(torch::kFloat32).unsqueeze(0).contiguous();
  x = F::interpolate(x, F::InterpolateFuncOptions()
                            .size(std::vector<int64_t>{out_h, out_w})
                            .mode(torch::kBilinear)
                            .align_corners(false)
                            .antialias(true));
  return x.squeeze(0).contiguous();
}

torch::Tensor torch_preprocess(const torch::Tensor& rgb_hwc01, int out_h, int out_w) {
  torch::InferenceMode guard;
  if (rgb_hwc01.dim() != 3 || rgb_hwc01.size(2) != 3) throw Error("torch_preprocess(): expected [H,W,3]");
  const auto resized = torch_resize_antialias(rgb_hwc01.permute({2, 0, 1}), out_h, out_w);
  const auto mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  const auto std = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  return ((resized - mean) / std).contiguous();
}

}  // namespace relnwm::testref
