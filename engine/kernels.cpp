#include "engine/kernels.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstring>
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
  for (int r = 0; r < rows; ++r) {
    const ConstRowArray in(x + static_cast<std::ptrdiff_t>(r) * ldx, dim);
    RowArray out(y + static_cast<std::ptrdiff_t>(r) * ldy, dim);
    // two passes: the mean first, then the variance about it (no cancellation)
    const float mean = in.mean();
    const float var = (in - mean).square().mean();
    const float inv = 1.0f / std::sqrt(var + eps);
    if (w)
      out = (in - mean) * inv * ConstRowArray(w, dim) + ConstRowArray(b, dim);
    else
      out = (in - mean) * inv;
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

namespace {

// GCC/Clang vector extensions: one SIMD register of the build's widest float vectors, lowered to
// AVX-512, AVX2 or SSE/NEON by the compiler.
#if defined(__AVX512F__)
constexpr int kLanes = 16;
#elif defined(__AVX__)
constexpr int kLanes = 8;
#else
constexpr int kLanes = 4;
#endif
typedef float VecF __attribute__((vector_size(kLanes * sizeof(float))));

inline VecF load(const float* p) {
  VecF v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store(float* p, VecF v) { std::memcpy(p, &v, sizeof v); }

constexpr int kKeyTile = 2 * kLanes;  // keys per score tile

int padded_keys(int nk) { return (nk + kKeyTile - 1) / kKeyTile * kKeyTile; }

// scores[r, :] = q[r, :]·ktᵀ for R query rows, over all padded key columns.
template <int R>
void score_rows(int hd, int nkp, const float* q, int ldq, const float* kt, float* s) {
  for (int l = 0; l < nkp; l += kKeyTile) {
    VecF acc[R][2] = {};
    for (int d = 0; d < hd; ++d) {
      const VecF k0 = load(kt + static_cast<std::ptrdiff_t>(d) * nkp + l);
      const VecF k1 = load(kt + static_cast<std::ptrdiff_t>(d) * nkp + l + kLanes);
      for (int r = 0; r < R; ++r) {
        const float qv = q[static_cast<std::ptrdiff_t>(r) * ldq + d];
        acc[r][0] += qv * k0;
        acc[r][1] += qv * k1;
      }
    }
    for (int r = 0; r < R; ++r) {
      store(s + static_cast<std::ptrdiff_t>(r) * nkp + l, acc[r][0]);
      store(s + static_cast<std::ptrdiff_t>(r) * nkp + l + kLanes, acc[r][1]);
    }
  }
}

// out[r, :] = Σ_l p[r, l]·v[l, :] for R rows, hd = HV vectors.
template <int R, int HV>
void weighted_rows(int nk, int nkp, const float* p, const float* v, int ldv, float* out, int ldo) {
  VecF acc[R][HV] = {};
  for (int l = 0; l < nk; ++l) {
    VecF vv[HV];
    for (int h = 0; h < HV; ++h) vv[h] = load(v + static_cast<std::ptrdiff_t>(l) * ldv + h * kLanes);
    for (int r = 0; r < R; ++r) {
      const float pr = p[static_cast<std::ptrdiff_t>(r) * nkp + l];
      for (int h = 0; h < HV; ++h) acc[r][h] += pr * vv[h];
    }
  }
  for (int r = 0; r < R; ++r)
    for (int h = 0; h < HV; ++h) store(out + static_cast<std::ptrdiff_t>(r) * ldo + h * kLanes, acc[r][h]);
}

template <int HV>
void weighted_all(int nq, int nk, int nkp, const float* p, const float* v, int ldv, float* out, int ldo) {
  constexpr int R = HV <= 2 ? 4 : (HV == 4 ? 2 : 1);
  int i = 0;
  for (; i + R <= nq; i += R)
    weighted_rows<R, HV>(nk, nkp, p + static_cast<std::ptrdiff_t>(i) * nkp, v, ldv, out + static_cast<std::ptrdiff_t>(i) * ldo, ldo);
  for (; i < nq; ++i)
    weighted_rows<1, HV>(nk, nkp, p + static_cast<std::ptrdiff_t>(i) * nkp, v, ldv, out + static_cast<std::ptrdiff_t>(i) * ldo, ldo);
}

}  // namespace

std::size_t attention_fused_scratch(int nq, int nk, int hd) {
  return static_cast<std::size_t>(padded_keys(nk)) * (hd + nq);
}

void attention_fused(int nq, int nk, int hd, const float* q, int ldq, const float* k, int ldk, const float* v,
                     int ldv, float scale, float* out, int ldo, float* scratch) {
  const int nkp = padded_keys(nk);
  float* kt = scratch;                                    // [hd, nkp], the keys transposed, scaled
  float* s = scratch + static_cast<std::ptrdiff_t>(hd) * nkp;  // [nq, nkp]
  for (int d = 0; d < hd; ++d) {
    float* row = kt + static_cast<std::ptrdiff_t>(d) * nkp;
    for (int l = 0; l < nk; ++l) row[l] = k[static_cast<std::ptrdiff_t>(l) * ldk + d] * scale;
    std::fill(row + nk, row + nkp, 0.0f);
  }
  int i = 0;
  for (; i + 4 <= nq; i += 4)
    score_rows<4>(hd, nkp, q + static_cast<std::ptrdiff_t>(i) * ldq, ldq, kt, s + static_cast<std::ptrdiff_t>(i) * nkp);
  for (; i < nq; ++i)
    score_rows<1>(hd, nkp, q + static_cast<std::ptrdiff_t>(i) * ldq, ldq, kt, s + static_cast<std::ptrdiff_t>(i) * nkp);
  softmax_rows(nq, nk, s, nkp);
  switch (hd % kLanes == 0 ? hd / kLanes : 0) {
    case 1: return weighted_all<1>(nq, nk, nkp, s, v, ldv, out, ldo);
    case 2: return weighted_all<2>(nq, nk, nkp, s, v, ldv, out, ldo);
    case 4: return weighted_all<4>(nq, nk, nkp, s, v, ldv, out, ldo);
    case 8: return weighted_all<8>(nq, nk, nkp, s, v, ldv, out, ldo);
    default:
      for (int r = 0; r < nq; ++r) {
        float* o = out + static_cast<std::ptrdiff_t>(r) * ldo;
        std::fill_n(o, hd, 0.0f);
        for (int l = 0; l < nk; ++l) {
          const float p = s[static_cast<std::ptrdiff_t>(r) * nkp + l];
          const float* vl = v + static_cast<std::ptrdiff_t>(l) * ldv;
          for (int d = 0; d < hd; ++d) o[d] += p * vl[d];
        }
      }
  }
}

void attention_head(int n, int hd, const float* q, const float* k, const float* v, int ld, float scale, float* out,
                    int ldo, float* scores, GemmScratch& scratch) {
  attention(n, n, hd, q, ld, k, ld, v, ld, scale, out, ldo, scores, scratch);
}

}  // namespace relnwm::engine
