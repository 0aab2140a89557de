// Tests for engine/vit_weights.cpp: the two tensor layouts, and every way a weights file can be wrong.
#include <gtest/gtest.h>

#include <functional>

#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::max_abs_diff;
using test::TempDir;

VitConfig small() {
  VitConfig c;
  c.embed_dim = 16;
  c.num_heads = 2;
  c.ffn_dim = 24;
  c.depth = 2;
  c.num_registers = 4;
  return c;
}

struct Owned {
  std::string name;
  std::vector<std::int64_t> shape;
  std::vector<float> data;
  DType dtype = DType::F32;
};

// Copies `src` to `dst` after `edit` changed its tensors and metadata.
void rewrite(const std::string& src, const std::string& dst,
             const std::function<void(std::vector<Owned>&, std::map<std::string, std::string>&)>& edit) {
  const auto f = SafetensorsFile::open(src);
  std::vector<Owned> ts;
  for (const auto& t : f.tensors()) ts.push_back({t.name, t.shape, f.read_f32(t.name), t.dtype});
  auto meta = f.metadata();
  edit(ts, meta);
  std::vector<TensorToWrite> out;
  for (const auto& t : ts) out.push_back({t.name, t.shape, t.data, t.dtype});
  write_safetensors(dst, out, meta);
}

void expect_same(const VitWeights& a, const VitWeights& b) {
  EXPECT_EQ(a.patch_w, b.patch_w);
  EXPECT_EQ(a.cls, b.cls);
  EXPECT_EQ(a.registers, b.registers);
  ASSERT_EQ(a.blocks.size(), b.blocks.size());
  for (std::size_t i = 0; i < a.blocks.size(); ++i) {
    EXPECT_EQ(a.blocks[i].qkv_w, b.blocks[i].qkv_w) << i;
    EXPECT_EQ(a.blocks[i].qkv_b, b.blocks[i].qkv_b) << i;
    EXPECT_EQ(a.blocks[i].fc2_w, b.blocks[i].fc2_w) << i;
    EXPECT_EQ(a.blocks[i].ls2, b.blocks[i].ls2) << i;
  }
  EXPECT_EQ(a.norm_b, b.norm_b);
}

TEST(VitWeights, HfLayoutRoundTripsWithTheOfficialNames) {
  TempDir dir;
  const auto w = init_vit_weights(small(), 1);
  write_vit_weights(dir.file("w.safetensors"), small(), w, WeightsLayout::hf);
  const auto f = SafetensorsFile::open(dir.file("w.safetensors"));
  EXPECT_EQ(f.tensors().size(), 7u + 2 * 17);  // spec §8.2: 7 global + 17 per block
  for (const char* name : {"embeddings.cls_token", "embeddings.register_tokens", "layer.1.attention.k_proj.weight",
                           "layer.0.layer_scale1.lambda1", "layer.1.mlp.down_proj.bias", "norm.weight"})
    EXPECT_NE(f.find(name), nullptr) << name;
  EXPECT_EQ(f.find("layer.0.attention.k_proj.bias"), nullptr);
  EXPECT_EQ(detect_layout(f), WeightsLayout::hf);
  const auto [c, back] = read_vit_weights(f);
  EXPECT_TRUE(c.same_architecture(small()));
  expect_same(w, back);
}

TEST(VitWeights, PthLayoutMasksTheKBias) {
  TempDir dir;
  const auto w = init_vit_weights(small(), 2);
  write_vit_weights(dir.file("w.safetensors"), small(), w, WeightsLayout::pth);
  const auto f = SafetensorsFile::open(dir.file("w.safetensors"));
  EXPECT_EQ(f.tensors().size(), 8u + 2 * 15);  // spec §8.1: 8 global + 15 per block
  EXPECT_EQ(detect_layout(f), WeightsLayout::pth);
  // the stored K bias is non-zero, as a reader that ignored bias_mask would see it
  const auto stored = f.read_f32("blocks.0.attn.qkv.bias");
  float k_abs = 0;
  for (int j = 16; j < 32; ++j) k_abs += std::abs(stored[j]);
  EXPECT_GT(k_abs, 0.1f);
  const auto [c, back] = read_vit_weights(f);
  expect_same(w, back);  // effective bias: K part zero
}

TEST(VitWeights, PthLayoutKeepsAKBiasTheMaskAllows) {
  TempDir dir;
  auto w = init_vit_weights(small(), 3);
  w.blocks[1].qkv_b[20] = 0.5f;
  write_vit_weights(dir.file("w.safetensors"), small(), w, WeightsLayout::pth);
  const auto [c, back] = read_vit_weights(SafetensorsFile::open(dir.file("w.safetensors")));
  EXPECT_EQ(back.blocks[1].qkv_b[20], 0.5f);
  RELNWM_EXPECT_THROW_MESSAGE(write_vit_weights(dir.file("x.safetensors"), small(), w, WeightsLayout::hf), Error,
                              "block 1 has a K bias");
}

TEST(VitWeights, BothLayoutsEncodeIdentically) {
  TempDir dir;
  const auto w = init_vit_weights(small(), 4);
  write_vit_weights(dir.file("hf.safetensors"), small(), w, WeightsLayout::hf);
  write_vit_weights(dir.file("pth.safetensors"), small(), w, WeightsLayout::pth);
  const auto a = VitEncoder::load(dir.file("hf.safetensors")), b = VitEncoder::load(dir.file("pth.safetensors"));
  const auto px = test::random_normal(3 * 32 * 32, 5);
  VitWorkspace wa(a, {.max_height = 32, .max_width = 32}), wb(b, {.max_height = 32, .max_width = 32});
  a.forward(px, 1, 32, 32, wa);
  b.forward(px, 1, 32, 32, wb);
  EXPECT_EQ(max_abs_diff(wa.tokens(0), wb.tokens(0)), 0.0f);
}

TEST(VitWeights, HalfPrecisionFilesLoad) {
  TempDir dir;
  const auto w = init_vit_weights(small(), 6);
  write_vit_weights(dir.file("w.safetensors"), small(), w, WeightsLayout::hf);
  rewrite(dir.file("w.safetensors"), dir.file("bf16.safetensors"), [](auto& ts, auto&) {
    for (auto& t : ts) t.dtype = DType::BF16;
  });
  const auto [c, back] = read_vit_weights(SafetensorsFile::open(dir.file("bf16.safetensors")));
  EXPECT_LT(max_abs_diff(back.patch_w, w.patch_w), 4e-3);
  EXPECT_GT(max_abs_diff(back.patch_w, w.patch_w), 0.0f);
}

TEST(VitWeights, MissingTensorIsNamedWithItsShape) {
  TempDir dir;
  write_vit_weights(dir.file("w.safetensors"), small(), init_vit_weights(small(), 7), WeightsLayout::hf);
  rewrite(dir.file("w.safetensors"), dir.file("bad.safetensors"), [](auto& ts, auto&) {
    std::erase_if(ts, [](const Owned& t) { return t.name == "layer.1.norm2.bias"; });
  });
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("bad.safetensors")), Error,
                              "missing 'layer.1.norm2.bias' [16]");
}

TEST(VitWeights, WrongShapeSaysExpectedAndActual) {
  TempDir dir;
  write_vit_weights(dir.file("w.safetensors"), small(), init_vit_weights(small(), 8), WeightsLayout::pth);
  rewrite(dir.file("w.safetensors"), dir.file("bad.safetensors"), [](auto& ts, auto&) {
    for (auto& t : ts)
      if (t.name == "blocks.0.mlp.fc1.weight") t.shape = {16, 24};  // transposed
  });
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("bad.safetensors")), Error,
                              "'blocks.0.mlp.fc1.weight' is [16,24], expected [24,16]");
}

TEST(VitWeights, AnotherArchitectureIsRecognised) {
  // An HF file without relnwm metadata is taken for ViT-S/16; a smaller ViT is refused with its size.
  TempDir dir;
  write_vit_weights(dir.file("w.safetensors"), small(), init_vit_weights(small(), 9), WeightsLayout::hf);
  rewrite(dir.file("w.safetensors"), dir.file("plain.safetensors"), [](auto&, auto& meta) { meta.clear(); });
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("plain.safetensors")), Error,
                              "expected [384,3,16,16]");
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("plain.safetensors")), Error, "The file's embed_dim is 16");
  rewrite(dir.file("w.safetensors"), dir.file("swiglu.safetensors"), [](auto& ts, auto&) {
    ts.push_back({"layer.0.mlp.gate_proj.weight", {24, 16}, std::vector<float>(24 * 16)});
  });
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("swiglu.safetensors")), Error, "SwiGLU");
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("swiglu.safetensors")), Error,
                              "unexpected tensors: layer.0.mlp.gate_proj.weight");
}

TEST(VitWeights, NonFiniteValuesAreRefused) {
  TempDir dir;
  write_vit_weights(dir.file("w.safetensors"), small(), init_vit_weights(small(), 10), WeightsLayout::hf);
  rewrite(dir.file("w.safetensors"), dir.file("nan.safetensors"), [](auto& ts, auto&) {
    for (auto& t : ts)
      if (t.name == "layer.0.attention.o_proj.weight") t.data[5] = std::nanf("");
  });
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("nan.safetensors")), Error,
                              "'layer.0.attention.o_proj.weight' contains non-finite values");
}

TEST(VitWeights, BadConfigMetadataNamesTheKey) {
  TempDir dir;
  write_vit_weights(dir.file("w.safetensors"), small(), init_vit_weights(small(), 11), WeightsLayout::hf);
  rewrite(dir.file("w.safetensors"), dir.file("bad.safetensors"), [](auto&, auto& meta) {
    meta["relnwm.vit_config"] = R"({"embed_dim": 16, "depthh": 2})";
  });
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("bad.safetensors")), Error, "depthh: unknown key");
}

TEST(VitWeights, NotAViTFile) {
  TempDir dir;
  const std::vector<float> v(4);
  const TensorToWrite t[] = {{"weight", {4}, v}};
  write_safetensors(dir.file("other.safetensors"), t, {});
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("other.safetensors")), Error,
                              "neither 'embeddings.patch_embeddings.weight' (HF layout) nor 'patch_embed.proj.weight'");
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder::load(dir.file("absent.safetensors")), Error, "absent.safetensors");
}

TEST(VitWeights, RopePeriodsOverride) {
  TempDir dir;
  VitConfig c = small();
  c.num_heads = 1;  // head width 16: periods 100^(k/4) = 1, 3.1623, 10, 31.623
  write_vit_weights(dir.file("w.safetensors"), c, init_vit_weights(c, 12), WeightsLayout::pth);
  const auto exact = VitEncoder::load(dir.file("w.safetensors"));
  EXPECT_EQ(exact.config().rope_periods, RopePeriods::exact);
  EXPECT_NEAR(exact.periods()[1], 3.16227766f, 1e-6);
  const auto e = VitEncoder::load(dir.file("w.safetensors"), RopePeriods::bf16);
  EXPECT_EQ(e.config().rope_periods, RopePeriods::bf16);
  EXPECT_EQ(e.periods()[1], 3.15625f);
}

}  // namespace
}  // namespace relnwm::engine
