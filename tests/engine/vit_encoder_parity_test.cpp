// Parity tests for engine/vit_encoder.cpp: the Eigen encoder against the independent libtorch
// reference (tests/reference/torch_dinov3.cpp), on random weights written to a file in either
// layout and loaded by both sides. Tolerance 1e-4 max-abs on CLS, registers and patches apart.
#include "engine/vit_encoder.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include "engine/preprocess.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "tests/reference/torch_dinov3.hpp"

namespace relnwm {
namespace {

using engine::RopePeriods;
using engine::VitConfig;
using engine::VitEncoder;
using engine::VitWeights;
using engine::VitWorkspace;
using engine::WeightsLayout;
using testref::TorchDinov3;

constexpr double kTol = 1e-4;

// A file in the test's temporary directory, removed when the test ends.
class TempFile {
 public:
  explicit TempFile(const std::string& stem) {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    path_ = ::testing::TempDir() + "relnwm_parity_" + std::to_string(::getpid()) + "_" + info->name() + "_" + stem +
            ".safetensors";
  }
  ~TempFile() { std::remove(path_.c_str()); }
  TempFile(const TempFile&) = delete;
  TempFile& operator=(const TempFile&) = delete;
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// A smaller architecture with a head width other than 64 and a register count other than 4.
VitConfig small_config() {
  VitConfig c;
  c.embed_dim = 128;
  c.depth = 3;
  c.num_heads = 4;  // head_dim 32: 8 RoPE periods
  c.ffn_dim = 320;
  c.num_registers = 2;
  return c;
}

// Random normalised images [B,3,H,W]: uniform RGB in [0,1] through the ImageNet normalisation.
std::vector<float> random_pixels(int batch, int h, int w, std::uint64_t seed) {
  std::vector<float> px(static_cast<std::size_t>(batch) * 3 * h * w);
  engine::Rng rng(seed, engine::Rng::stream_of("pixels"));
  for (int b = 0; b < batch; ++b)
    for (int c = 0; c < 3; ++c)
      for (int i = 0; i < h * w; ++i) {
        float& v = px[((static_cast<std::size_t>(b) * 3 + c) * h * w) + i];
        v = (rng.uniform() - engine::kImageNetMean[c]) / engine::kImageNetStd[c];
      }
  return px;
}

struct Outputs {
  torch::Tensor cls, registers, patches;  // [B,D], [B,R,D], [B,P,D]
};

// The engine's outputs copied into tensors of the reference's shapes.
Outputs engine_forward(const VitEncoder& enc, std::vector<float>& pixels, int batch, int h, int w) {
  VitWorkspace ws(enc, {.max_batch = batch, .max_height = h, .max_width = w, .threads = 2});
  enc.forward(std::span<const float>(pixels), batch, h, w, ws);
  const auto& c = enc.config();
  const int64_t d = c.embed_dim, r = c.num_registers, p = static_cast<int64_t>(h / c.patch_size) * (w / c.patch_size);
  EXPECT_EQ(ws.batch(), batch);
  EXPECT_EQ(ws.grid_h(), h / c.patch_size);
  EXPECT_EQ(ws.grid_w(), w / c.patch_size);
  EXPECT_EQ(ws.num_tokens(), 1 + r + p);
  Outputs o{torch::empty({batch, d}), torch::empty({batch, r, d}), torch::empty({batch, p, d})};
  auto copy = [](std::span<const float> src, torch::Tensor dst) {
    EXPECT_EQ(static_cast<int64_t>(src.size()), dst.numel());
    if (static_cast<int64_t>(src.size()) == dst.numel())
      std::copy(src.begin(), src.end(), dst.data_ptr<float>());
  };
  for (int b = 0; b < batch; ++b) {
    copy(ws.cls(b), o.cls[b]);
    copy(ws.registers(b), o.registers[b]);
    copy(ws.patches(b), o.patches[b]);
  }
  return o;
}

Outputs reference_forward(const TorchDinov3& ref, std::vector<float>& pixels, int batch, int h, int w) {
  const auto x = torch::from_blob(pixels.data(), {batch, 3, h, w}, torch::kFloat32).clone();
  const auto out = ref.forward(x);
  return {out.cls, out.registers, out.patches};
}

double max_abs(const torch::Tensor& a, const torch::Tensor& b) {
  EXPECT_EQ(a.sizes(), b.sizes());
  if (a.sizes() != b.sizes()) return 1e30;
  return (a - b).abs().max().item<double>();
}

struct Diff {
  double cls, registers, patches;
  double max() const { return std::max({cls, registers, patches}); }
};

Diff diff(const Outputs& a, const Outputs& b) {
  return {max_abs(a.cls, b.cls), max_abs(a.registers, b.registers), max_abs(a.patches, b.patches)};
}

// Prints the measured figures into the test log and the XML report.
void report(const std::string& what, const Diff& d) {
  std::cout << "[ parity   ] " << what << ": max-abs cls " << d.cls << ", registers " << d.registers << ", patches "
            << d.patches << "\n";
  ::testing::Test::RecordProperty(what + ".cls", std::to_string(d.cls));
  ::testing::Test::RecordProperty(what + ".registers", std::to_string(d.registers));
  ::testing::Test::RecordProperty(what + ".patches", std::to_string(d.patches));
}

void expect_within(const Diff& d, double tol) {
  EXPECT_LE(d.cls, tol);
  EXPECT_LE(d.registers, tol);
  EXPECT_LE(d.patches, tol);
}

class VitEncoderParity : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    testref::set_torch_threads(1);  // the reference need not be fast
  }

  // Random weights for `config` written in the HF layout.
  static void write_random(const std::string& path, const VitConfig& config, std::uint64_t seed) {
    engine::write_vit_weights(path, config, engine::init_vit_weights(config, seed), WeightsLayout::hf);
  }

  // Engine and reference loaded from the same HF-layout file, run on the same images.
  static Diff run_case(const std::string& name, const VitConfig& config, int batch, int h, int w,
                       RopePeriods periods, std::uint64_t seed) {
    TempFile file("hf");
    write_random(file.path(), config, seed);
    const auto enc = VitEncoder::load(file.path(), periods);
    auto ref_config = testref::torch_config(config);
    ref_config.bf16_periods = periods == RopePeriods::bf16;
    const TorchDinov3 ref(testref::load_hf_weights(file.path()), ref_config);
    auto pixels = random_pixels(batch, h, w, seed + 1);
    const auto d = diff(engine_forward(enc, pixels, batch, h, w), reference_forward(ref, pixels, batch, h, w));
    report(name, d);
    return d;
  }
};

TEST_F(VitEncoderParity, FullVitS16At224Batch1) {
  expect_within(run_case("vits16_224_b1", VitConfig{}, 1, 224, 224, RopePeriods::exact, 11), kTol);
}

TEST_F(VitEncoderParity, FullVitS16At224Batch2) {
  expect_within(run_case("vits16_224_b2", VitConfig{}, 2, 224, 224, RopePeriods::exact, 12), kTol);
}

TEST_F(VitEncoderParity, FullVitS16At224Bf16Periods) {
  expect_within(run_case("vits16_224_b1_bf16", VitConfig{}, 1, 224, 224, RopePeriods::bf16, 13), kTol);
}

TEST_F(VitEncoderParity, FullVitS16NonSquare160x96) {
  expect_within(run_case("vits16_160x96_b1", VitConfig{}, 1, 160, 96, RopePeriods::exact, 14), kTol);
}

TEST_F(VitEncoderParity, FullVitS16NonSquare96x160Bf16Periods) {
  expect_within(run_case("vits16_96x160_b2_bf16", VitConfig{}, 2, 96, 160, RopePeriods::bf16, 15), kTol);
}

TEST_F(VitEncoderParity, SmallConfigNonSquare) {
  expect_within(run_case("small_112x208_b2", small_config(), 2, 112, 208, RopePeriods::exact, 16), kTol);
  expect_within(run_case("small_208x112_b1_bf16", small_config(), 1, 208, 112, RopePeriods::bf16, 17), kTol);
}

// What relnwm-torch-reference reads from a file: sizes from the shapes, the rest from metadata.
TEST_F(VitEncoderParity, ReferenceInfersConfigFromFile) {
  for (const auto periods : {RopePeriods::exact, RopePeriods::bf16}) {
    VitConfig config = small_config();
    config.rope_periods = periods;
    config.rope_base = 50.0f;
    config.layer_norm_eps = 1e-6f;
    TempFile file("hf");
    write_random(file.path(), config, 3);
    const auto got = testref::infer_torch_config(file.path());
    const auto want = testref::torch_config(config);
    EXPECT_EQ(got.patch_size, want.patch_size);
    EXPECT_EQ(got.embed_dim, want.embed_dim);
    EXPECT_EQ(got.depth, want.depth);
    EXPECT_EQ(got.num_heads, want.num_heads);
    EXPECT_EQ(got.ffn_dim, want.ffn_dim);
    EXPECT_EQ(got.num_registers, want.num_registers);
    EXPECT_FLOAT_EQ(static_cast<float>(got.eps), config.layer_norm_eps);
    EXPECT_FLOAT_EQ(static_cast<float>(got.rope_base), config.rope_base);
    EXPECT_EQ(got.bf16_periods, periods == RopePeriods::bf16);
    // and the engine agrees with a reference built from the inferred config
    const auto enc = VitEncoder::load(file.path());
    const TorchDinov3 ref(testref::load_hf_weights(file.path()), got);
    auto pixels = random_pixels(1, 64, 96, 4);
    const auto d = diff(engine_forward(enc, pixels, 1, 64, 96), reference_forward(ref, pixels, 1, 64, 96));
    report(std::string("small_inferred_config_") + (periods == RopePeriods::bf16 ? "bf16" : "exact"), d);
    expect_within(d, kTol);
  }
}

// Both sides against the period table printed in the spec (§5), exact and bf16 columns.
TEST_F(VitEncoderParity, RopePeriodsMatchSpecTable) {
  const double exact[16] = {1.0,           1.3335214853,  1.7782794237,  2.3713736534,  3.1622776985,  4.2169651985,
                            5.6234130859,  7.4989418983,  10.0,          13.3352146149, 17.7827949524, 23.7137374878,
                            31.6227760315, 42.1696510315, 56.2341308594, 74.9894180298};
  const double bf16[16] = {1.0,  1.3359375, 1.78125, 2.375,  3.15625, 4.21875, 5.625, 7.5,
                           10.0, 13.3125,   17.75,   23.75,  31.625,  42.25,   56.25, 75.0};
  VitConfig config;  // head_dim 64 as in ViT-S/16, on a small model
  config.embed_dim = 128;
  config.num_heads = 2;
  config.depth = 1;
  config.ffn_dim = 256;
  TempFile file("hf");
  write_random(file.path(), config, 1);
  for (const bool use_bf16 : {false, true}) {
    const double* want = use_bf16 ? bf16 : exact;
    const auto enc = VitEncoder::load(file.path(), use_bf16 ? RopePeriods::bf16 : RopePeriods::exact);
    auto cfg = testref::torch_config(config);
    cfg.bf16_periods = use_bf16;
    const TorchDinov3 ref(testref::load_hf_weights(file.path()), cfg);
    const auto ref_periods = ref.periods();
    ASSERT_EQ(enc.periods().size(), 16u);
    ASSERT_EQ(ref_periods.numel(), 16);
    for (int k = 0; k < 16; ++k) {
      const double tol = use_bf16 ? 0.0 : 2e-7 * want[k];  // exact: the table's 10 digits, about 1 ulp
      EXPECT_NEAR(enc.periods()[k], want[k], tol) << "engine, k=" << k << (use_bf16 ? " bf16" : " exact");
      // the reference stores 1/periods; its periods() inverts again, within an ulp or two
      EXPECT_NEAR(ref_periods[k].item<double>(), want[k], 4e-7 * want[k] + (use_bf16 ? 0 : 2e-7 * want[k]))
          << "reference, k=" << k << (use_bf16 ? " bf16" : " exact");
    }
  }
}

// The original checkpoint's names (fused qkv with bias_mask, ls*.gamma, …) give the same encoder.
TEST_F(VitEncoderParity, PthLayoutGivesIdenticalOutputs) {
  const VitConfig config;
  const VitWeights w = engine::init_vit_weights(config, 21);
  TempFile hf("hf"), pth("pth");
  engine::write_vit_weights(hf.path(), config, w, WeightsLayout::hf);
  engine::write_vit_weights(pth.path(), config, w, WeightsLayout::pth);
  ASSERT_EQ(engine::detect_layout(engine::SafetensorsFile::open(pth.path())), WeightsLayout::pth);
  ASSERT_EQ(engine::detect_layout(engine::SafetensorsFile::open(hf.path())), WeightsLayout::hf);
  for (const auto periods : {RopePeriods::exact, RopePeriods::bf16}) {
    const auto enc_hf = VitEncoder::load(hf.path(), periods);
    const auto enc_pth = VitEncoder::load(pth.path(), periods);
    auto pixels = random_pixels(1, 224, 224, 22);
    const auto d = diff(engine_forward(enc_hf, pixels, 1, 224, 224), engine_forward(enc_pth, pixels, 1, 224, 224));
    report(std::string("pth_vs_hf_") + (periods == RopePeriods::bf16 ? "bf16" : "exact"), d);
    EXPECT_EQ(d.max(), 0.0);
  }
  // and without an override each layout uses what its file says
  const auto enc_hf = VitEncoder::load(hf.path());
  const auto enc_pth = VitEncoder::load(pth.path());
  EXPECT_EQ(enc_hf.periods(), enc_pth.periods());
}

// A .pth file with a real (unmasked) K bias, which the HF layout cannot hold: the reference gets
// it as an HF k_proj.bias (key_bias=True).
TEST_F(VitEncoderParity, PthLayoutWithKeyBias) {
  VitConfig config = small_config();
  VitWeights w = engine::init_vit_weights(config, 31);
  const std::size_t dim = config.embed_dim;
  engine::Rng rng(31, engine::Rng::stream_of("k_bias"));
  for (auto& b : w.blocks)
    for (std::size_t j = dim; j < 2 * dim; ++j) b.qkv_b[j] = 0.1f * rng.uniform_pm1();
  TempFile pth("pth");
  engine::write_vit_weights(pth.path(), config, w, WeightsLayout::pth);
  const auto enc = VitEncoder::load(pth.path(), RopePeriods::exact);

  // the HF tensors by hand from the engine's weights (spec §8.3)
  auto vec = [](const std::vector<float>& v, std::vector<int64_t> shape) {
    return torch::from_blob(const_cast<float*>(v.data()), shape, torch::kFloat32).clone();
  };
  const int64_t D = config.embed_dim, F = config.ffn_dim, P = config.patch_size, R = config.num_registers;
  std::map<std::string, torch::Tensor> hfw;
  hfw["embeddings.cls_token"] = vec(w.cls, {1, 1, D});
  hfw["embeddings.register_tokens"] = vec(w.registers, {1, R, D});
  hfw["embeddings.patch_embeddings.weight"] = vec(w.patch_w, {D, 3, P, P});
  hfw["embeddings.patch_embeddings.bias"] = vec(w.patch_b, {D});
  for (int i = 0; i < config.depth; ++i) {
    const auto& b = w.blocks[i];
    const std::string l = "layer." + std::to_string(i) + ".";
    const auto qkv_w = vec(b.qkv_w, {3 * D, D}).chunk(3, 0);
    const auto qkv_b = vec(b.qkv_b, {3 * D}).chunk(3, 0);
    hfw[l + "norm1.weight"] = vec(b.norm1_w, {D});
    hfw[l + "norm1.bias"] = vec(b.norm1_b, {D});
    hfw[l + "attention.q_proj.weight"] = qkv_w[0];
    hfw[l + "attention.k_proj.weight"] = qkv_w[1];
    hfw[l + "attention.v_proj.weight"] = qkv_w[2];
    hfw[l + "attention.q_proj.bias"] = qkv_b[0];
    hfw[l + "attention.k_proj.bias"] = qkv_b[1];
    hfw[l + "attention.v_proj.bias"] = qkv_b[2];
    hfw[l + "attention.o_proj.weight"] = vec(b.proj_w, {D, D});
    hfw[l + "attention.o_proj.bias"] = vec(b.proj_b, {D});
    hfw[l + "layer_scale1.lambda1"] = vec(b.ls1, {D});
    hfw[l + "norm2.weight"] = vec(b.norm2_w, {D});
    hfw[l + "norm2.bias"] = vec(b.norm2_b, {D});
    hfw[l + "mlp.up_proj.weight"] = vec(b.fc1_w, {F, D});
    hfw[l + "mlp.up_proj.bias"] = vec(b.fc1_b, {F});
    hfw[l + "mlp.down_proj.weight"] = vec(b.fc2_w, {D, F});
    hfw[l + "mlp.down_proj.bias"] = vec(b.fc2_b, {D});
    hfw[l + "layer_scale2.lambda1"] = vec(b.ls2, {D});
  }
  hfw["norm.weight"] = vec(w.norm_w, {D});
  hfw["norm.bias"] = vec(w.norm_b, {D});
  const TorchDinov3 ref(hfw, testref::torch_config(config));
  auto pixels = random_pixels(2, 96, 128, 32);
  const auto d = diff(engine_forward(enc, pixels, 2, 96, 128), reference_forward(ref, pixels, 2, 96, 128));
  report("pth_key_bias_small_96x128_b2", d);
  expect_within(d, kTol);

  // the K bias matters: without it the reference moves well outside the tolerance
  for (int i = 0; i < config.depth; ++i) hfw.erase("layer." + std::to_string(i) + ".attention.k_proj.bias");
  const TorchDinov3 no_kbias(hfw, testref::torch_config(config));
  EXPECT_GT(diff(reference_forward(no_kbias, pixels, 2, 96, 128), reference_forward(ref, pixels, 2, 96, 128)).max(),
            100 * kTol);
}

// Guards against a comparison that cannot fail: one changed weight, or the other period table,
// moves the reference far beyond the tolerance, and the images of a batch are encoded apart.
TEST_F(VitEncoderParity, ReferenceIsSensitive) {
  TempFile file("hf");
  write_random(file.path(), VitConfig{}, 41);
  const auto enc = VitEncoder::load(file.path(), RopePeriods::exact);
  const auto weights = testref::load_hf_weights(file.path());
  EXPECT_TRUE(weights.count("embeddings.mask_token"));  // present and ignored
  const TorchDinov3 ref(weights, testref::torch_config(VitConfig{}));
  auto pixels = random_pixels(2, 224, 224, 42);
  const auto base = reference_forward(ref, pixels, 2, 224, 224);
  const auto eng = engine_forward(enc, pixels, 2, 224, 224);
  expect_within(diff(eng, base), kTol);

  // distinct images give distinct outputs (and so the batch test compares something)
  EXPECT_GT(max_abs(base.cls[0], base.cls[1]), 100 * kTol);

  for (const char* name : {"layer.0.mlp.up_proj.weight", "layer.11.attention.k_proj.weight",
                           "embeddings.register_tokens", "norm.bias"}) {
    auto changed = testref::load_hf_weights(file.path());
    changed.at(name).view(-1)[7] += 0.5f;
    const TorchDinov3 perturbed(changed, testref::torch_config(VitConfig{}));
    const auto out = reference_forward(perturbed, pixels, 2, 224, 224);
    const auto d = diff(out, base);
    std::cout << "[ parity   ] perturbed " << name << ": max-abs " << d.max() << "\n";
    EXPECT_GT(d.max(), 10 * kTol) << name;
    EXPECT_GT(diff(eng, out).max(), 10 * kTol) << name;
  }

  // the period tables differ enough that the bf16 cases test something
  auto cfg = testref::torch_config(VitConfig{});
  cfg.bf16_periods = true;
  const TorchDinov3 bf16(weights, cfg);
  const auto d = diff(reference_forward(bf16, pixels, 2, 224, 224), base);
  report("reference_bf16_vs_exact_periods", d);
  EXPECT_GT(d.patches, kTol);
}

}  // namespace
}  // namespace relnwm
