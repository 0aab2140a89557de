#include "engine/kernels.hpp"

#include <Eigen/Core>
#include <cmath>
#include <numbers>
#include <unsupported/Eigen/SpecialFunctions>

#include "engine/float16.hpp"

namespace relnwm::engine {

namespace {
using RowArray = Eigen::Map<Eigen::ArrayXf>;
using ConstRowArray = Eigen::Map<const Eigen::ArrayXf>;
}  // namespace

void layer_norm(int rows, int dim, const float* x, int ldx, const float* w, const float* b, float eps, float* y,
                int ldy) {
  const ConstRowArray gamma(w, dim), beta(b, dim);
  for (int r = 0; r < rows; ++r) {
    const ConstRowArray in(x + static_cast<std::ptrdiff_t>(r) * ldx, dim);
    RowArray out(y + static_cast<std::ptrdiff_t>(r) * ldy, dim);
    // two passes: the mean first, then the variance about it (no cancellation)
    const float mean = in.mean();
    const float var = (in - mean).square().mean();
    const float inv = 1.0f / std::sqrt(var + eps);
    out = (in - mean) * inv * gamma + beta;
  }
}

void gelu_erf(float* x, int n) {
  RowArray v(x, n);
  // Eigen's vectorised erf for float agrees with std::erf to a few ulp (kernels_test checks).
  v = 0.5f * v * (1.0f + (v * static_cast<float>(std::numbers::sqrt2 / 2)).erf());
}

void softmax_rows(int rows, int cols, float* x, int ldx) {
  for (int r = 0; r < rows; ++r) {
    RowArray v(x + static_cast<std::ptrdiff_t>(r) * ldx, cols);
    v = (v - v.maxCoeff()).exp();
    v *= 1.0f / v.sum();
  }
}

std::vector<float> rope_periods(int head_dim, float base, bool bf16) {
  const int n = head_dim / 4;
  std::vector<float> p(n);
  for (int k = 0; k < n; ++k) {
    // torch: base ** (2 * arange(n) / (head_dim / 2)) in fp32
    const float e = static_cast<float>(2 * k) / static_cast<float>(head_dim / 2);
    p[k] = std::pow(base, e);
    if (bf16) p[k] = round_to_bf16(p[k]);
  }
  return p;
}

void rope_tables(int grid_h, int grid_w, std::span<const float> periods, int head_dim, float* sin, float* cos) {
  const int q = head_dim / 4;
  const float two_pi = 2.0f * std::numbers::pi_v<float>;
  for (int i = 0; i < grid_h; ++i) {
    const float cy = 2.0f * ((static_cast<float>(i) + 0.5f) / static_cast<float>(grid_h)) - 1.0f;
    for (int j = 0; j < grid_w; ++j) {
      const float cx = 2.0f * ((static_cast<float>(j) + 0.5f) / static_cast<float>(grid_w)) - 1.0f;
      const std::ptrdiff_t row = static_cast<std::ptrdiff_t>(i * grid_w + j) * head_dim;
      for (int k = 0; k < q; ++k) {
        const float ay = two_pi * cy / periods[k];
        const float ax = two_pi * cx / periods[k];
        for (int rep = 0; rep < 2; ++rep) {
          const int base = rep * 2 * q;
          sin[row + base + k] = std::sin(ay);
          cos[row + base + k] = std::cos(ay);
          sin[row + base + q + k] = std::sin(ax);
          cos[row + base + q + k] = std::cos(ax);
        }
      }
    }
  }
}

void rope_apply(int rows, int head_dim, float* v, int ld, const float* sin, const float* cos) {
  const int half = head_dim / 2;
  for (int r = 0; r < rows; ++r) {
    float* x = v + static_cast<std::ptrdiff_t>(r) * ld;
    const float* s = sin + static_cast<std::ptrdiff_t>(r) * head_dim;
    const float* c = cos + static_cast<std::ptrdiff_t>(r) * head_dim;
    for (int d = 0; d < half; ++d) {
      const float lo = x[d], hi = x[d + half];
      x[d] = lo * c[d] - hi * s[d];
      x[d + half] = hi * c[d + half] + lo * s[d + half];
    }
  }
}

void attention(int nq, int nk, int hd, const float* q, int ldq, const float* k, int ldk, const float* v, int ldv,
               float scale, float* out, int ldo, float* scores, GemmScratch& scratch) {
  gemm_nt(nq, nk, hd, q, ldq, k, ldk, scores, nk, scratch, scale);
  softmax_rows(nq, nk, scores, nk);
  gemm_nn(nq, hd, nk, scores, nk, v, ldv, out, ldo, scratch);
}

void attention_head(int n, int hd, const float* q, const float* k, const float* v, int ld, float scale, float* out,
                    int ldo, float* scores, GemmScratch& scratch) {
  attention(n, n, hd, q, ld, k, ld, v, ld, scale, out, ldo, scores, scratch);
}

}  // namespace relnwm::engine
