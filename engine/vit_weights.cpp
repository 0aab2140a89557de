// Reading, writing and initialising VitWeights in the two tensor layouts of spec §8.
#include <cmath>
#include <set>

#include "engine/float16.hpp"
#include "engine/kernels.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"

namespace relnwm::engine {

namespace {

constexpr const char* kConfigKey = "relnwm.vit_config";
using Shape = std::vector<std::int64_t>;


// One tensor of a layout: its name, shape, and where its values go (or come from).
struct Slot {
  std::string name;
  Shape shape;
  std::vector<float>* dest;  // nullptr: read and checked, then handled by `post`
  bool optional = false;
};

// The manifest of a layout for a config: every tensor the file must (or may) hold.
struct Manifest {
  std::vector<Slot> slots;
  // layout-specific pieces (q/k/v split, bias mask) assembled after reading
  std::map<std::string, std::vector<float>> extra;
};

Manifest manifest(WeightsLayout layout, const VitConfig& c, VitWeights& w) {
  const std::int64_t d = c.embed_dim, f = c.ffn_dim, p = c.patch_size, r = c.num_registers;
  Manifest m;
  w.blocks.resize(c.depth);
  auto add = [&](std::string name, Shape shape, std::vector<float>* dest, bool optional = false) {
    m.slots.push_back({std::move(name), std::move(shape), dest, optional});
  };
  auto extra = [&](const std::string& name) { return &m.extra[name]; };
  if (layout == WeightsLayout::hf) {
    add("embeddings.cls_token", {1, 1, d}, &w.cls);
    add("embeddings.register_tokens", {1, r, d}, &w.registers);
    add("embeddings.mask_token", {1, 1, d}, extra("mask_token"), true);
    add("embeddings.patch_embeddings.weight", {d, 3, p, p}, &w.patch_w);
    add("embeddings.patch_embeddings.bias", {d}, &w.patch_b);
    for (int i = 0; i < c.depth; ++i) {
      auto& b = w.blocks[i];
      const std::string l = "layer." + std::to_string(i) + ".";
      add(l + "norm1.weight", {d}, &b.norm1_w);
      add(l + "norm1.bias", {d}, &b.norm1_b);
      for (const char* s : {"q", "k", "v"})
        add(l + "attention." + s + "_proj.weight", {d, d}, extra(l + s + ".w"));
      add(l + "attention.q_proj.bias", {d}, extra(l + "q.b"));
      add(l + "attention.v_proj.bias", {d}, extra(l + "v.b"));
      add(l + "attention.o_proj.weight", {d, d}, &b.proj_w);
      add(l + "attention.o_proj.bias", {d}, &b.proj_b);
      add(l + "layer_scale1.lambda1", {d}, &b.ls1);
      add(l + "norm2.weight", {d}, &b.norm2_w);
      add(l + "norm2.bias", {d}, &b.norm2_b);
      add(l + "mlp.up_proj.weight", {f, d}, &b.fc1_w);
      add(l + "mlp.up_proj.bias", {f}, &b.fc1_b);
      add(l + "mlp.down_proj.weight", {d, f}, &b.fc2_w);
      add(l + "mlp.down_proj.bias", {d}, &b.fc2_b);
      add(l + "layer_scale2.lambda1", {d}, &b.ls2);
    }
  } else {
    add("cls_token", {1, 1, d}, &w.cls);
    add("storage_tokens", {1, r, d}, &w.registers);
    add("mask_token", {1, d}, extra("mask_token"), true);
    add("patch_embed.proj.weight", {d, 3, p, p}, &w.patch_w);
    add("patch_embed.proj.bias", {d}, &w.patch_b);
    add("rope_embed.periods", {c.head_dim() / 4}, extra("periods"), true);
    for (int i = 0; i < c.depth; ++i) {
      auto& b = w.blocks[i];
      const std::string l = "blocks." + std::to_string(i) + ".";
      add(l + "norm1.weight", {d}, &b.norm1_w);
      add(l + "norm1.bias", {d}, &b.norm1_b);
      add(l + "attn.qkv.weight", {3 * d, d}, &b.qkv_w);
      add(l + "attn.qkv.bias", {3 * d}, &b.qkv_b);
      add(l + "attn.qkv.bias_mask", {3 * d}, extra(l + "bias_mask"), true);
      add(l + "attn.proj.weight", {d, d}, &b.proj_w);
      add(l + "attn.proj.bias", {d}, &b.proj_b);
      add(l + "ls1.gamma", {d}, &b.ls1);
      add(l + "norm2.weight", {d}, &b.norm2_w);
      add(l + "norm2.bias", {d}, &b.norm2_b);
      add(l + "mlp.fc1.weight", {f, d}, &b.fc1_w);
      add(l + "mlp.fc1.bias", {f}, &b.fc1_b);
      add(l + "mlp.fc2.weight", {d, f}, &b.fc2_w);
      add(l + "mlp.fc2.bias", {d}, &b.fc2_b);
      add(l + "ls2.gamma", {d}, &b.ls2);
    }
  }
  add("norm.weight", {d}, &w.norm_w);
  add("norm.bias", {d}, &w.norm_b);
  return m;
}

// What a file that fails the manifest probably is, to make the error actionable.
std::string diagnose(const SafetensorsFile& file, WeightsLayout layout, const VitConfig& c) {
  std::string hint;
  const char* patch = layout == WeightsLayout::hf ? "embeddings.patch_embeddings.weight" : "patch_embed.proj.weight";
  if (const auto* t = file.find(patch); t && t->shape.size() == 4 && t->shape[0] != c.embed_dim)
    hint += " The file's embed_dim is " + std::to_string(t->shape[0]) + " (expected " +
            std::to_string(c.embed_dim) + "): a different ViT size.";
  if (file.find(layout == WeightsLayout::hf ? "layer.0.mlp.gate_proj.weight" : "blocks.0.mlp.w1.weight"))
    hint += " It has a SwiGLU MLP (ViT-S+/16 or larger), which relnwm does not support.";
  return hint;
}

}  // namespace

WeightsLayout detect_layout(const SafetensorsFile& file) {
  if (file.find("embeddings.patch_embeddings.weight")) return WeightsLayout::hf;
  if (file.find("patch_embed.proj.weight")) return WeightsLayout::pth;
  throw Error(file.source() +
              ": not a DINOv3 ViT weights file: neither 'embeddings.patch_embeddings.weight' (HF layout) nor "
              "'patch_embed.proj.weight' (original .pth layout) is present");
}

std::pair<VitConfig, VitWeights> read_vit_weights(const SafetensorsFile& file) {
  const WeightsLayout layout = detect_layout(file);
  VitConfig config;  // DINOv3 ViT-S/16 unless the file says otherwise
  if (auto it = file.metadata().find(kConfigKey); it != file.metadata().end()) {
    try {
      config = config::from_json<VitConfig>(config::parse(it->second, kConfigKey), "");
    } catch (const Error& e) {
      throw e.with_context(file.source() + ": metadata '" + kConfigKey + "'");
    }
  }
  VitWeights w;
  Manifest m = manifest(layout, config, w);

  std::vector<ExpectedTensor> expected;
  for (const Slot& s : m.slots) expected.push_back({s.name, s.shape, s.dest, s.optional});
  read_expected(file, expected,
                "the expected DINOv3 ViT (patch " + std::to_string(config.patch_size) + ", dim " +
                    std::to_string(config.embed_dim) + ", depth " + std::to_string(config.depth) + ", heads " +
                    std::to_string(config.num_heads) + ", " + std::to_string(config.num_registers) + " registers, " +
                    (layout == WeightsLayout::hf ? "HF" : ".pth") + " layout)",
                diagnose(file, layout, config));

  // assemble the fused qkv projection with its effective bias (K bias masked, spec §4)
  const std::size_t d = config.embed_dim;
  for (int i = 0; i < config.depth; ++i) {
    auto& b = w.blocks[i];
    if (layout == WeightsLayout::hf) {
      const std::string l = "layer." + std::to_string(i) + ".";
      b.qkv_w.clear();
      for (const char* s : {"q", "k", "v"}) {
        const auto& part = m.extra[l + s + ".w"];
        b.qkv_w.insert(b.qkv_w.end(), part.begin(), part.end());
      }
      b.qkv_b.assign(3 * d, 0.0f);  // HF has no K bias
      std::copy_n(m.extra[l + "q.b"].begin(), d, b.qkv_b.begin());
      std::copy_n(m.extra[l + "v.b"].begin(), d, b.qkv_b.begin() + 2 * d);
    } else {
      const std::string key = "blocks." + std::to_string(i) + ".bias_mask";
      std::vector<float> mask = m.extra[key];
      if (mask.empty()) {  // absent: the mask of the fixed DINOv3 init, K bias zeroed
        mask.assign(3 * d, 1.0f);
        std::fill_n(mask.begin() + d, d, 0.0f);
      }
      for (std::size_t j = 0; j < 3 * d; ++j) b.qkv_b[j] *= mask[j];
    }
  }
  return {config, std::move(w)};
}

VitWeights init_vit_weights(const VitConfig& c, std::uint64_t seed) {
  c.validate();
  const std::size_t d = c.embed_dim, f = c.ffn_dim, p = c.patch_size;
  VitWeights w;
  // Each tensor draws from its own stream, so adding a tensor never changes the others.
  auto fill = [&](const std::string& name, std::size_t n, float mean, float stddev) {
    Rng rng(seed, Rng::stream_of(name));
    std::vector<float> v(n);
    for (auto& x : v) x = mean + rng.normal() * stddev;  // built with -ffp-contract=off: no FMA
    return v;
  };
  const float sd_in = 1.0f / std::sqrt(static_cast<float>(d));
  w.patch_w = fill("patch_w", d * 3 * p * p, 0.0f, 1.0f / std::sqrt(3.0f * p * p));
  w.patch_b = fill("patch_b", d, 0.0f, 0.1f);
  w.cls = fill("cls", d, 0.0f, 1.0f);
  w.registers = fill("registers", d * c.num_registers, 0.0f, 1.0f);
  w.blocks.resize(c.depth);
  for (int i = 0; i < c.depth; ++i) {
    auto& b = w.blocks[i];
    const std::string l = "blocks." + std::to_string(i) + ".";
    b.norm1_w = fill(l + "norm1_w", d, 1.0f, 0.1f);
    b.norm1_b = fill(l + "norm1_b", d, 0.0f, 0.05f);
    b.qkv_w = fill(l + "qkv_w", 3 * d * d, 0.0f, sd_in);
    b.qkv_b = fill(l + "qkv_b", 3 * d, 0.0f, 0.1f);
    std::fill_n(b.qkv_b.begin() + d, d, 0.0f);  // DINOv3 masks the K bias
    b.proj_w = fill(l + "proj_w", d * d, 0.0f, sd_in);
    b.proj_b = fill(l + "proj_b", d, 0.0f, 0.02f);
    b.ls1 = fill(l + "ls1", d, 0.2f, 0.05f);
    b.norm2_w = fill(l + "norm2_w", d, 1.0f, 0.1f);
    b.norm2_b = fill(l + "norm2_b", d, 0.0f, 0.05f);
    b.fc1_w = fill(l + "fc1_w", f * d, 0.0f, sd_in);
    b.fc1_b = fill(l + "fc1_b", f, 0.0f, 0.05f);
    b.fc2_w = fill(l + "fc2_w", d * f, 0.0f, 1.0f / std::sqrt(static_cast<float>(f)));
    b.fc2_b = fill(l + "fc2_b", d, 0.0f, 0.02f);
    b.ls2 = fill(l + "ls2", d, 0.2f, 0.05f);
  }
  w.norm_w = fill("norm_w", d, 1.0f, 0.1f);
  w.norm_b = fill("norm_b", d, 0.0f, 0.05f);
  return w;
}

void write_vit_weights(const std::string& path, const VitConfig& config, const VitWeights& weights,
                       WeightsLayout layout, const std::map<std::string, std::string>& extra_metadata,
                       DType storage) {
  check_vit_weights(config, weights);
  if (storage != DType::F32 && storage != DType::F16 && storage != DType::BF16)
    throw Error(path + ": weights are stored as F32, F16 or BF16, not " + std::string(dtype_name(storage)));
  const std::size_t d = config.embed_dim;
  VitWeights w = weights;  // manifest() wants mutable destinations; we only read them
  Manifest m = manifest(layout, config, w);
  std::vector<TensorToWrite> out;
  for (int i = 0; i < config.depth; ++i) {
    const auto& b = weights.blocks[i];
    if (layout == WeightsLayout::hf) {
      for (std::size_t j = d; j < 2 * d; ++j)
        if (b.qkv_b[j] != 0.0f)
          throw Error(path + ": block " + std::to_string(i) +
                      " has a K bias, which the HF layout cannot hold (write the pth layout)");
      const std::string l = "layer." + std::to_string(i) + ".";
      const char* parts[] = {"q", "k", "v"};
      for (std::size_t s = 0; s < 3; ++s)
        m.extra[l + parts[s] + ".w"].assign(b.qkv_w.begin() + s * d * d, b.qkv_w.begin() + (s + 1) * d * d);
      m.extra[l + "q.b"].assign(b.qkv_b.begin(), b.qkv_b.begin() + d);
      m.extra[l + "v.b"].assign(b.qkv_b.begin() + 2 * d, b.qkv_b.end());
    } else {
      // Like the released checkpoints: a mask that zeroes K. The stored K bias is then arbitrary;
      // write random values there so that readers which forget the mask are caught by tests.
      auto& mask = m.extra["blocks." + std::to_string(i) + ".bias_mask"];
      mask.assign(3 * d, 1.0f);
      std::fill_n(mask.begin() + d, d, 0.0f);
      bool k_bias = false;
      for (std::size_t j = d; j < 2 * d; ++j) k_bias |= b.qkv_b[j] != 0.0f;
      if (k_bias) std::fill_n(mask.begin() + d, d, 1.0f);
      else {
        Rng rng(0x6b62, static_cast<std::uint64_t>(i));
        auto& qkv_b = w.blocks[i].qkv_b;
        for (std::size_t j = d; j < 2 * d; ++j) qkv_b[j] = rng.uniform_pm1();
      }
    }
  }
  if (layout == WeightsLayout::pth) {
    m.extra["periods"] = rope_periods(config.head_dim(), config.rope_base, true);  // the .pth stores bf16 periods
  }
  m.extra["mask_token"].assign(d, 0.0f);
  // every slot points at a member of w or an entry of m.extra, filled above
  for (const Slot& s : m.slots) out.push_back({s.name, s.shape, *s.dest, storage});
  std::map<std::string, std::string> meta = extra_metadata;
  meta["format"] = "pt";
  meta[kConfigKey] = config::to_json(config).dump();
  write_safetensors(path, out, meta);
}

}  // namespace relnwm::engine
