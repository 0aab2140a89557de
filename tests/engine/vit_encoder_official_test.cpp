// Reference values of the official DINOv3 ViT-S/16 (dinov3-vits16.md §10) for engine/vit_encoder.cpp.
// The weights and the COCO "two cats" image cannot be downloaded here, so this test runs only when
// RELNWM_DINOV3_WEIGHTS names the official model.safetensors (HF) or a converted .pth, and
// RELNWM_DINOV3_TEST_IMAGE names 000000039769.png (HF's test fixture) or .jpg (COCO val2017);
// otherwise it is skipped and says so.
#include <gtest/gtest.h>

#include <cstdlib>

#include "engine/preprocess.hpp"
#include "engine/vit_encoder.hpp"
#include "robot/image_io.hpp"

namespace relnwm::engine {
namespace {

TEST(VitEncoderOfficial, MatchesTheHfReferenceValues) {
  const char* weights = std::getenv("RELNWM_DINOV3_WEIGHTS");
  const char* image = std::getenv("RELNWM_DINOV3_TEST_IMAGE");
  if (!weights || !image) GTEST_SKIP() << "set RELNWM_DINOV3_WEIGHTS and RELNWM_DINOV3_TEST_IMAGE to run";
  const std::string path(image);
  const bool png = path.size() > 4 && path.substr(path.size() - 4) == ".png";
  // Test A (HF integration test, PNG, 4 decimals) or Test B (converter self-check, JPEG)
  const float cls_ref[5] = {png ? 0.4637f : 0.463561f, png ? -0.4160f : -0.415609f, png ? 0.4086f : 0.408236f,
                            png ? -0.1265f : -0.126613f, png ? -0.2865f : -0.286636f};
  const float patch_ref[5] = {png ? -0.0386f : -0.038754f, png ? -0.2509f : -0.250895f, png ? -0.0161f : -0.016392f,
                              png ? -0.4556f : -0.455473f, png ? 0.5716f : 0.571582f};
  // PNG: the published 4-decimal values; JPEG: decoders differ slightly (PIL vs libjpeg-turbo IDCT)
  const float tol = png ? 2e-4f : 3e-3f;

  const auto enc = VitEncoder::load(weights);
  const auto img = robot::load_image(path);
  const auto px = preprocess_rgb(img.data, img.height, img.width);
  VitWorkspace ws(enc, {.max_batch = 1, .max_height = 224, .max_width = 224, .threads = 2});
  enc.forward(px, 1, 224, 224, ws);
  ASSERT_EQ(ws.num_tokens(), 201);
  for (int i = 0; i < 5; ++i) {
    EXPECT_NEAR(ws.cls(0)[i], cls_ref[i], tol) << "CLS " << i;
    EXPECT_NEAR(ws.patches(0)[i], patch_ref[i], tol) << "patch 0, " << i;
  }
}

}  // namespace
}  // namespace relnwm::engine
