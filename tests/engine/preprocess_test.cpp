// Tests for engine/preprocess.cpp (against libtorch: preprocess_parity_test.cpp)
#include "engine/preprocess.hpp"

#include <gtest/gtest.h>

#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

std::vector<float> resize_row(const std::vector<float>& in, int out) {
  std::vector<float> o(out);
  resize_bilinear_antialias(in, 1, 1, static_cast<int>(in.size()), o, 1, out);
  return o;
}

TEST(Preprocess, DownscaleByTwoUsesTheWidenedTriangle) {
  // scale 2: support 2, taps (1, 3, 3, 1)/8 inside, (3, 3, 1)/7 at the left edge (PIL's weights)
  const std::vector<float> in = {0, 1, 2, 3, 4, 5, 6, 7};
  const auto o = resize_row(in, 4);
  EXPECT_NEAR(o[0], 5.0f / 7.0f, 1e-6);
  EXPECT_NEAR(o[1], (1 * 1 + 3 * 2 + 3 * 3 + 1 * 4) / 8.0f, 1e-6);
  EXPECT_NEAR(o[2], (1 * 3 + 3 * 4 + 3 * 5 + 1 * 6) / 8.0f, 1e-6);
}

TEST(Preprocess, UpscaleIsHalfPixelBilinearWithClampedEdges) {
  const auto o = resize_row({0, 1}, 4);
  EXPECT_NEAR(o[0], 0.0f, 1e-7);
  EXPECT_NEAR(o[1], 0.25f, 1e-7);
  EXPECT_NEAR(o[2], 0.75f, 1e-7);
  EXPECT_NEAR(o[3], 1.0f, 1e-7);
}

TEST(Preprocess, SameSizeIsIdentityAndConstantsStayConstant) {
  const auto img = test::random_normal(3 * 20 * 30, 1);
  std::vector<float> out(img.size());
  resize_bilinear_antialias(img, 3, 20, 30, out, 20, 30);
  EXPECT_EQ(test::max_abs_diff(img, out), 0.0f);
  std::vector<float> flat(57 * 83, 0.3f), small(9 * 11);
  resize_bilinear_antialias(flat, 1, 57, 83, small, 9, 11);
  for (float v : small) EXPECT_NEAR(v, 0.3f, 1e-6);
}

TEST(Preprocess, InterleavedRgbBecomesNormalisedPlanes) {
  const int h = 4, w = 6;
  std::vector<float> rgb(h * w * 3);
  for (int i = 0; i < h * w; ++i) {
    rgb[3 * i + 0] = 1.0f;  // red
    rgb[3 * i + 1] = 0.5f;
    rgb[3 * i + 2] = 0.0f;
  }
  const auto out = preprocess_rgb(rgb, h, w, 16, 32);
  ASSERT_EQ(out.size(), 3u * 16 * 32);
  EXPECT_NEAR(out[0], (1.0f - 0.485f) / 0.229f, 1e-6);
  EXPECT_NEAR(out[16 * 32], (0.5f - 0.456f) / 0.224f, 1e-6);
  EXPECT_NEAR(out[2 * 16 * 32 + 5], (0.0f - 0.406f) / 0.225f, 1e-6);
}

TEST(Preprocess, RejectsMismatchedBuffers) {
  std::vector<float> rgb(10), out(3 * 224 * 224);
  RELNWM_EXPECT_THROW_MESSAGE(preprocess_rgb(rgb, 4, 4, out), Error, "10 values for a 4x4 RGB image");
}

}  // namespace
}  // namespace relnwm::engine
