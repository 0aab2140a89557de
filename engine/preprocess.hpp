// Image preprocessing identical to the HF DINOv3 processor (spec §7): float RGB in [0, 1] ->
// antialiased bilinear resize (PIL / torch antialias=True) -> ImageNet normalisation -> [3,H,W].
// Decoding and colour conversion happen at the boundary (robot/image_io); this takes float RGB.
#pragma once

#include <span>
#include <vector>

namespace relnwm::engine {

constexpr float kImageNetMean[3] = {0.485f, 0.456f, 0.406f};
constexpr float kImageNetStd[3] = {0.229f, 0.224f, 0.225f};

/// Separable antialiased bilinear resize of a planar image [C, in_h, in_w] to [C, out_h, out_w],
/// the algorithm of PIL and torch's interpolate(mode="bilinear", antialias=True, align_corners=False).
void resize_bilinear_antialias(std::span<const float> in, int channels, int in_h, int in_w,
                               std::span<float> out, int out_h, int out_w);

/// RGB interleaved [H, W, 3] floats in [0, 1] -> normalised planar [3, out_h, out_w].
void preprocess_rgb(std::span<const float> rgb_hwc, int height, int width, std::span<float> out_chw,
                    int out_h = 224, int out_w = 224);
std::vector<float> preprocess_rgb(std::span<const float> rgb_hwc, int height, int width, int out_h = 224,
                                  int out_w = 224);

}  // namespace relnwm::engine
