#include "engine/preprocess.hpp"

#include <algorithm>
#include <cstdint>
#include <string>

#include "engine/core/error.hpp"

namespace relnwm::engine {

namespace {

// The taps of one output sample along one axis: PIL's / torch's antialiased triangle filter.
struct Taps {
  std::vector<int> first;      // first input index per output index
  std::vector<int> count;      // number of taps
  std::vector<float> weights;  // out_size x max_taps, normalised to sum 1
  int max_taps = 0;
};

Taps make_taps(int in, int out) {
  // in float, with torch's promotions (_compute_weights_aa, scalar_t = float)
  const float scale = static_cast<float>(in) / out;
  const float support = scale >= 1.0f ? scale : 1.0f;
  const float inv = scale >= 1.0f ? static_cast<float>(1.0 / scale) : 1.0f;
  Taps t;
  t.max_taps = static_cast<int>(support * 2 + 2);
  t.first.resize(out);
  t.count.resize(out);
  t.weights.assign(static_cast<std::size_t>(out) * t.max_taps, 0.0f);
  std::vector<float> w(t.max_taps);
  for (int o = 0; o < out; ++o) {
    const float center = static_cast<float>(scale * (o + 0.5));
    const int lo = std::max(static_cast<int>(center - support + 0.5), 0);
    const int hi = std::min(static_cast<int>(center + support + 0.5), in);
    const int n = std::min(hi - lo, t.max_taps);
    float total = 0;
    for (int j = 0; j < n; ++j) {
      const float x = std::abs(static_cast<float>((static_cast<float>(j + lo) - center + 0.5) * inv));
      w[j] = x < 1.0f ? 1.0f - x : 0.0f;
      total += w[j];
    }
    for (int j = 0; j < n; ++j)
      t.weights[static_cast<std::size_t>(o) * t.max_taps + j] = total != 0.0f ? w[j] / total : 0.0f;
    t.first[o] = lo;
    t.count[o] = n;
  }
  return t;
}

}  // namespace

void resize_bilinear_antialias(std::span<const float> in, int channels, int in_h, int in_w, std::span<float> out,
                               int out_h, int out_w) {
  if (channels < 1 || in_h < 1 || in_w < 1 || out_h < 1 || out_w < 1)
    throw Error("resize: empty image (" + std::to_string(in_w) + "x" + std::to_string(in_h) + " -> " +
                std::to_string(out_w) + "x" + std::to_string(out_h) + ")");
  if (in.size() != static_cast<std::size_t>(channels) * in_h * in_w ||
      out.size() != static_cast<std::size_t>(channels) * out_h * out_w)
    throw Error("resize: buffer sizes do not match the image sizes");
  const Taps tx = make_taps(in_w, out_w), ty = make_taps(in_h, out_h);
  // horizontal pass first, then vertical, as torch does
  std::vector<float> mid(static_cast<std::size_t>(in_h) * out_w);
  for (int c = 0; c < channels; ++c) {
    const float* src = in.data() + static_cast<std::size_t>(c) * in_h * in_w;
    for (int y = 0; y < in_h; ++y) {
      const float* row = src + static_cast<std::size_t>(y) * in_w;
      for (int x = 0; x < out_w; ++x) {
        const float* w = tx.weights.data() + static_cast<std::size_t>(x) * tx.max_taps;
        float acc = 0;
        for (int j = 0; j < tx.count[x]; ++j) acc += w[j] * row[tx.first[x] + j];
        mid[static_cast<std::size_t>(y) * out_w + x] = acc;
      }
    }
    float* dst = out.data() + static_cast<std::size_t>(c) * out_h * out_w;
    for (int y = 0; y < out_h; ++y) {
      const float* w = ty.weights.data() + static_cast<std::size_t>(y) * ty.max_taps;
      float* row = dst + static_cast<std::size_t>(y) * out_w;
      std::fill_n(row, out_w, 0.0f);
      for (int j = 0; j < ty.count[y]; ++j) {
        const float* m = mid.data() + static_cast<std::size_t>(ty.first[y] + j) * out_w;
        for (int x = 0; x < out_w; ++x) row[x] += w[j] * m[x];
      }
    }
  }
}

void preprocess_rgb(std::span<const float> rgb_hwc, int height, int width, std::span<float> out_chw, int out_h,
                    int out_w) {
  if (height < 1 || width < 1) throw Error("preprocess: empty image");
  const std::size_t n = static_cast<std::size_t>(height) * width;
  if (rgb_hwc.size() != 3 * n)
    throw Error("preprocess: " + std::to_string(rgb_hwc.size()) + " values for a " + std::to_string(width) + "x" +
                std::to_string(height) + " RGB image");
  std::vector<float> planar(3 * n);
  for (std::size_t i = 0; i < n; ++i)
    for (int c = 0; c < 3; ++c) planar[c * n + i] = rgb_hwc[3 * i + c];
  resize_bilinear_antialias(planar, 3, height, width, out_chw, out_h, out_w);
  const std::size_t m = static_cast<std::size_t>(out_h) * out_w;
  for (int c = 0; c < 3; ++c)
    for (std::size_t i = 0; i < m; ++i) out_chw[c * m + i] = (out_chw[c * m + i] - kImageNetMean[c]) / kImageNetStd[c];
}

std::vector<float> preprocess_rgb(std::span<const float> rgb_hwc, int height, int width, int out_h, int out_w) {
  std::vector<float> out(static_cast<std::size_t>(3) * out_h * out_w);
  preprocess_rgb(rgb_hwc, height, width, out, out_h, out_w);
  return out;
}

}  // namespace relnwm::engine
