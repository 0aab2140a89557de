// Parity tests for engine/preprocess.cpp: the engine's antialiased bilinear resize and HF
// preprocessing against torch's interpolate(bilinear, align_corners=false, antialias=true) and
// ImageNet normalisation (tests/reference/torch_dinov3.cpp). Tolerance 1e-5 max-abs.
#include "engine/preprocess.hpp"

#include <gtest/gtest.h>

#include <iostream>
#include <string>
#include <vector>

#include "engine/rng.hpp"
#include "tests/reference/torch_dinov3.hpp"

namespace relnwm {
namespace {

constexpr double kTol = 1e-5;

std::vector<float> random_image(int h, int w, int channels, std::uint64_t seed) {
  std::vector<float> v(static_cast<std::size_t>(h) * w * channels);
  engine::Rng rng(seed, engine::Rng::stream_of("image"));
  for (auto& x : v) x = rng.uniform();
  return v;
}

torch::Tensor as_tensor(std::vector<float>& v, std::vector<int64_t> shape) {
  return torch::from_blob(v.data(), shape, torch::kFloat32).clone();
}

double max_abs(const torch::Tensor& a, const torch::Tensor& b) {
  EXPECT_EQ(a.sizes(), b.sizes());
  if (a.sizes() != b.sizes()) return 1e30;
  return (a - b).abs().max().item<double>();
}

void report(const std::string& what, double d) {
  std::cout << "[ parity   ] " << what << ": max-abs " << d << "\n";
  ::testing::Test::RecordProperty(what, std::to_string(d));
}

struct Size {
  int in_h, in_w, out_h, out_w;
  std::string name() const {
    return std::to_string(in_w) + "x" + std::to_string(in_h) + "_to_" + std::to_string(out_w) + "x" +
           std::to_string(out_h);
  }
  friend void PrintTo(const Size& s, std::ostream* os) { *os << s.name(); }
};

class PreprocessParity : public ::testing::TestWithParam<Size> {
 protected:
  static void SetUpTestSuite() { testref::set_torch_threads(1); }
};

// HF processor on float RGB: engine::preprocess_rgb against torch_preprocess.
TEST_P(PreprocessParity, PreprocessRgbMatchesTorch) {
  const Size s = GetParam();
  auto rgb = random_image(s.in_h, s.in_w, 3, static_cast<std::uint64_t>(s.in_h * 1000 + s.in_w));
  const auto engine_out = engine::preprocess_rgb(std::span<const float>(rgb), s.in_h, s.in_w, s.out_h, s.out_w);
  ASSERT_EQ(engine_out.size(), static_cast<std::size_t>(3) * s.out_h * s.out_w);
  auto got = std::vector<float>(engine_out);
  const auto want = testref::torch_preprocess(as_tensor(rgb, {s.in_h, s.in_w, 3}), s.out_h, s.out_w);
  ASSERT_EQ(want.sizes(), (std::vector<int64_t>{3, s.out_h, s.out_w}));
  const double d = max_abs(as_tensor(got, {3, s.out_h, s.out_w}), want);
  report("preprocess_" + s.name(), d);
  EXPECT_LE(d, kTol);

  // the span overload writes the same values
  std::vector<float> out(engine_out.size(), -1.0f);
  engine::preprocess_rgb(std::span<const float>(rgb), s.in_h, s.in_w, std::span<float>(out), s.out_h, s.out_w);
  EXPECT_EQ(out, engine_out);
}

// One channel through engine::resize_bilinear_antialias against interpolate(antialias=true).
TEST_P(PreprocessParity, ResizeSingleChannelMatchesTorch) {
  const Size s = GetParam();
  auto img = random_image(s.in_h, s.in_w, 1, static_cast<std::uint64_t>(s.in_h * 7 + s.in_w));
  std::vector<float> out(static_cast<std::size_t>(s.out_h) * s.out_w);
  engine::resize_bilinear_antialias(std::span<const float>(img), 1, s.in_h, s.in_w, std::span<float>(out), s.out_h,
                                    s.out_w);
  const auto want = testref::torch_resize_antialias(as_tensor(img, {1, s.in_h, s.in_w}), s.out_h, s.out_w);
  const double d = max_abs(as_tensor(out, {1, s.out_h, s.out_w}), want);
  report("resize_1ch_" + s.name(), d);
  EXPECT_LE(d, kTol);
}

INSTANTIATE_TEST_SUITE_P(Sizes, PreprocessParity,
                         ::testing::Values(Size{480, 640, 224, 224},   // COCO 640x480 down
                                           Size{517, 333, 224, 224},   // non-integer factors
                                           Size{333, 517, 224, 224},
                                           Size{100, 150, 224, 224},   // upscale
                                           Size{224, 224, 224, 224},   // identity
                                           Size{37, 530, 160, 96},     // up in one axis, down in the other
                                           Size{300, 300, 7, 5}),      // strong downscale, wide filters
                         [](const ::testing::TestParamInfo<Size>& info) { return info.param.name(); });

// Multi-channel resize and the identity size, which must reproduce the input exactly.
TEST(PreprocessParityExtra, ResizeThreeChannelsAndIdentity) {
  testref::set_torch_threads(1);
  auto img = random_image(61, 83, 3, 5);
  std::vector<float> out(3 * 45 * 97);
  engine::resize_bilinear_antialias(std::span<const float>(img), 3, 61, 83, std::span<float>(out), 45, 97);
  const auto want = testref::torch_resize_antialias(as_tensor(img, {3, 61, 83}), 45, 97);
  const double d = max_abs(as_tensor(out, {3, 45, 97}), want);
  report("resize_3ch_83x61_to_97x45", d);
  EXPECT_LE(d, kTol);

  std::vector<float> same(img.size());
  engine::resize_bilinear_antialias(std::span<const float>(img), 3, 61, 83, std::span<float>(same), 61, 83);
  EXPECT_LE(max_abs(as_tensor(same, {3, 61, 83}), as_tensor(img, {3, 61, 83})), 1e-7);
}

// Guards against a comparison that cannot fail: plain bilinear (no antialias) is far from the
// antialiased result on a downscale, so the tolerance above does discriminate.
TEST(PreprocessParityExtra, AntialiasMatters) {
  testref::set_torch_threads(1);
  auto img = random_image(480, 640, 1, 9);
  const auto x = as_tensor(img, {1, 1, 480, 640});
  namespace F = torch::nn::functional;
  const auto plain = F::interpolate(x, F::InterpolateFuncOptions()
                                           .size(std::vector<int64_t>{224, 224})
                                           .mode(torch::kBilinear)
                                           .align_corners(false)
                                           .antialias(false))
                         .squeeze(0);
  const auto aa = testref::torch_resize_antialias(x.squeeze(0), 224, 224);
  EXPECT_GT(max_abs(plain, aa), 1000 * kTol);
}

}  // namespace
}  // namespace relnwm
