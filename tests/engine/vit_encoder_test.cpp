// Tests for engine/vit_encoder.cpp (parity with libtorch: vit_encoder_parity_test.cpp)
#include "engine/vit_encoder.hpp"

#include <gtest/gtest.h>

#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::max_abs_diff;
using test::random_normal;

VitConfig small_config() {
  VitConfig c;
  c.embed_dim = 32;
  c.num_heads = 2;
  c.ffn_dim = 64;
  c.depth = 2;
  c.num_registers = 3;
  return c;
}

std::vector<float> run(const VitEncoder& enc, const std::vector<float>& px, int b, int h, int w, int threads,
                       std::vector<float>* patches = nullptr) {
  VitWorkspace ws(enc, {.max_batch = b, .max_height = h, .max_width = w, .threads = threads});
  enc.forward(px, b, h, w, ws);
  std::vector<float> all;
  for (int i = 0; i < b; ++i) {
    const auto t = ws.tokens(i);
    all.insert(all.end(), t.begin(), t.end());
    if (patches) patches->insert(patches->end(), ws.patches(i).begin(), ws.patches(i).end());
  }
  return all;
}

TEST(VitEncoder, TokenLayoutIsClsThenRegisters) {
  // With the layer scales at zero every block is the identity, so the outputs are the final
  // LayerNorm of the input tokens and the prefix can be read off directly.
  const VitConfig c = small_config();
  VitWeights w = init_vit_weights(c, 1);
  for (auto& b : w.blocks) {
    std::fill(b.ls1.begin(), b.ls1.end(), 0.0f);
    std::fill(b.ls2.begin(), b.ls2.end(), 0.0f);
  }
  std::fill(w.norm_w.begin(), w.norm_w.end(), 1.0f);
  std::fill(w.norm_b.begin(), w.norm_b.end(), 0.0f);
  const VitEncoder enc(c, w);
  const int h = 32, wd = 48;  // a 2 x 3 grid
  const auto px = random_normal(3 * h * wd, 2);
  VitWorkspace ws(enc, {.max_batch = 1, .max_height = h, .max_width = wd});
  enc.forward(px, 1, h, wd, ws);
  ASSERT_EQ(ws.num_tokens(), 1 + 3 + 6);
  EXPECT_EQ(ws.grid_h(), 2);
  EXPECT_EQ(ws.grid_w(), 3);
  EXPECT_EQ(ws.patches(0).size(), 6u * 32);
  auto ln = [&](std::span<const float> v) {
    std::vector<float> o(v.size());
    double m = 0, s = 0;
    for (float x : v) m += x;
    m /= v.size();
    for (float x : v) s += (x - m) * (x - m);
    s /= v.size();
    for (std::size_t i = 0; i < v.size(); ++i) o[i] = static_cast<float>((v[i] - m) / std::sqrt(s + 1e-5));
    return o;
  };
  EXPECT_LT(max_abs_diff(ws.cls(0), ln(w.cls)), 1e-5);
  for (int r = 0; r < 3; ++r)
    EXPECT_LT(max_abs_diff(ws.registers(0).subspan(r * 32, 32), ln(std::span(w.registers).subspan(r * 32, 32))), 1e-5);
}

TEST(VitEncoder, PatchOrderFollowsTheImageRowMajor) {
  // Identity blocks and a patch embedding that copies a patch's mean into channel 0 plus a fixed
  // offset pattern, so that LN keeps the mean's effect visible and monotone.
  const VitConfig c = small_config();
  VitWeights w = init_vit_weights(c, 2);
  for (auto& b : w.blocks) {
    std::fill(b.ls1.begin(), b.ls1.end(), 0.0f);
    std::fill(b.ls2.begin(), b.ls2.end(), 0.0f);
  }
  std::fill(w.patch_w.begin(), w.patch_w.end(), 0.0f);
  for (int k = 0; k < 16 * 16; ++k) w.patch_w[k] = 1.0f / 256;     // channel 0: mean of red
  for (int i = 1; i < 32; ++i) w.patch_b[i] = (i % 2 ? 1.0f : -1.0f);  // fixed ±1 pattern
  w.patch_b[0] = 0.0f;
  const VitEncoder enc(c, w);
  const int h = 32, wd = 48;
  std::vector<float> px(3 * h * wd, 0.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < wd; ++x) px[y * wd + x] = static_cast<float>((y / 16) * 3 + x / 16);  // patch index
  VitWorkspace ws(enc, {.max_batch = 1, .max_height = h, .max_width = wd});
  enc.forward(px, 1, h, wd, ws);
  // LN(v, ±1...) is increasing in v in channel 0 once the final norm's gain is positive
  std::vector<float> ch0;
  for (int p = 0; p < 6; ++p) ch0.push_back(ws.patches(0)[p * 32] / w.norm_w[0] - w.norm_b[0] / w.norm_w[0]);
  for (int p = 1; p < 6; ++p) EXPECT_GT(ch0[p], ch0[p - 1]) << "patch " << p << " is out of row-major order";
}

TEST(VitEncoder, BatchesAndThreadsGiveTheSameResult) {
  const VitEncoder enc(small_config(), init_vit_weights(small_config(), 3));
  const int h = 48, w = 32;
  const auto px = random_normal(2 * 3 * h * w, 4);
  const auto both = run(enc, px, 2, h, w, 1);
  const std::vector<float> first(px.begin(), px.begin() + 3 * h * w), second(px.begin() + 3 * h * w, px.end());
  auto a = run(enc, first, 1, h, w, 1), b = run(enc, second, 1, h, w, 1);
  a.insert(a.end(), b.begin(), b.end());
  EXPECT_LT(max_abs_diff(both, a), 1e-5);
  EXPECT_LT(max_abs_diff(both, run(enc, px, 2, h, w, 2)), 1e-5);
  EXPECT_LT(max_abs_diff(both, run(enc, px, 2, h, w, 3)), 1e-5);
}

TEST(VitEncoder, WorkspaceServesSmallerImagesAndBatches) {
  const VitEncoder enc(small_config(), init_vit_weights(small_config(), 5));
  const auto px = random_normal(3 * 32 * 32, 6);
  VitWorkspace big(enc, {.max_batch = 4, .max_height = 64, .max_width = 64, .threads = 2});
  enc.forward(px, 1, 32, 32, big);
  const std::vector<float> got(big.tokens(0).begin(), big.tokens(0).end());
  EXPECT_LT(max_abs_diff(got, run(enc, px, 1, 32, 32, 1)), 1e-5);
  // the RoPE tables follow the grid: a 16x64 image on the same workspace
  const auto wide = random_normal(3 * 16 * 64, 7);
  enc.forward(wide, 1, 16, 64, big);
  EXPECT_EQ(big.grid_h(), 1);
  EXPECT_EQ(big.grid_w(), 4);
}

TEST(VitEncoder, PositionMattersThroughRope) {
  // Same patches in another order give different features, and the two period tables differ.
  const VitConfig c = small_config();
  const auto w = init_vit_weights(c, 8);
  const VitEncoder enc(c, w);
  const auto px = random_normal(3 * 16 * 32, 9);
  std::vector<float> swapped(px.size());
  for (int ch = 0; ch < 3; ++ch)
    for (int y = 0; y < 16; ++y)
      for (int x = 0; x < 32; ++x) swapped[(ch * 16 + y) * 32 + (x + 16) % 32] = px[(ch * 16 + y) * 32 + x];
  std::vector<float> pa, pb;
  run(enc, px, 1, 16, 32, 1, &pa);
  run(enc, swapped, 1, 16, 32, 1, &pb);
  const std::vector<float> a0(pa.begin(), pa.begin() + 32), b1(pb.begin() + 32, pb.end());
  EXPECT_GT(max_abs_diff(a0, b1), 1e-3);  // patch 0 moved to position 1: its feature changed
  VitConfig cb = c;
  cb.rope_periods = RopePeriods::bf16;
  const VitEncoder enc_bf16(cb, w);
  EXPECT_GT(max_abs_diff(run(enc, px, 1, 16, 32, 1), run(enc_bf16, px, 1, 16, 32, 1)), 1e-7);
}

TEST(VitEncoder, BadInputsAreClearErrors) {
  const VitEncoder enc(small_config(), init_vit_weights(small_config(), 10));
  VitWorkspace ws(enc, {.max_batch = 1, .max_height = 32, .max_width = 32});
  const auto px = random_normal(3 * 32 * 32, 11);
  RELNWM_EXPECT_THROW_MESSAGE(enc.forward(px, 2, 32, 32, ws), Error, "batch 2 outside [1, 1]");
  RELNWM_EXPECT_THROW_MESSAGE(enc.forward(px, 1, 30, 32, ws), Error, "not a positive multiple of the patch size 16");
  RELNWM_EXPECT_THROW_MESSAGE(enc.forward(random_normal(3 * 48 * 48, 1), 1, 48, 48, ws), Error, "larger than the workspace");
  RELNWM_EXPECT_THROW_MESSAGE(enc.forward(px, 1, 16, 32, ws), Error, "expected 1536");
  RELNWM_EXPECT_THROW_MESSAGE(VitWorkspace(enc, {.max_height = 20}), Error, "not a positive multiple");
  VitWeights w = init_vit_weights(small_config(), 10);
  w.blocks[1].fc1_b.pop_back();
  RELNWM_EXPECT_THROW_MESSAGE(VitEncoder(small_config(), w), Error, "fc1_b has 63 values, expected 64");
}

TEST(VitEncoder, FlopsOfViTS16At224) {
  const VitEncoder enc(VitConfig{}, init_vit_weights(VitConfig{}, 0));
  // 12 blocks of 2·201·(3·384² + 384² + 2·384·1536) + 4·201²·384, plus the patch embedding 2·196·768·384
  EXPECT_DOUBLE_EQ(enc.flops(224, 224), 9396209664.0);
}

TEST(VitEncoder, PoolPatchGridAverages) {
  // 2x4 grid of dim 1 -> 1x2
  const std::vector<float> p = {1, 2, 3, 4, 5, 6, 7, 8};
  std::vector<float> out(2);
  pool_patch_grid(p, 2, 4, 1, 2, out);
  EXPECT_FLOAT_EQ(out[0], (1 + 2 + 5 + 6) / 4.0f);
  EXPECT_FLOAT_EQ(out[1], (3 + 4 + 7 + 8) / 4.0f);
  RELNWM_EXPECT_THROW_MESSAGE(pool_patch_grid(p, 2, 4, 1, 3, out), Error, "does not divide by pool 3");
}

}  // namespace
}  // namespace relnwm::engine
