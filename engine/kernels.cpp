#include "engine/kernels.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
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

constexpr int kKeyTile = 2 * kLanes;  // keys per score tile (queries × keys)
// queries per score tile (keys × queries): 64 with AVX-512, 16 with AVX2 (16 registers), 16 with NEON
constexpr int kQueryVecs = kLanes == 8 ? 2 : 4;
constexpr int kQueryTile = kQueryVecs * kLanes;

int padded(int n, int tile) { return (n + tile - 1) / tile * tile; }
int padded_keys(int nk) { return padded(nk, kKeyTile); }

// scores[r, :] = q[r, :]·ktᵀ for R rows of q, over all nkp columns of kt [hd, nkp] (NV vectors per
// tile); colmax (nkp values, or null) takes the maximum of each column of scores written.
template <int R, int NV>
void score_rows(int hd, int nkp, const float* q, int ldq, const float* kt, float* s, float* colmax = nullptr) {
  for (int l = 0; l < nkp; l += NV * kLanes) {
    VecF acc[R][NV] = {};
    for (int d = 0; d < hd; ++d) {
      VecF kv[NV];
      for (int j = 0; j < NV; ++j) kv[j] = load(kt + static_cast<std::ptrdiff_t>(d) * nkp + l + j * kLanes);
      for (int r = 0; r < R; ++r) {
        const float qv = q[static_cast<std::ptrdiff_t>(r) * ldq + d];
        for (int j = 0; j < NV; ++j) acc[r][j] += qv * kv[j];
      }
    }
    for (int r = 0; r < R; ++r)
      for (int j = 0; j < NV; ++j) store(s + static_cast<std::ptrdiff_t>(r) * nkp + l + j * kLanes, acc[r][j]);
    if (colmax)
      for (int j = 0; j < NV; ++j) {
        VecF mx = load(colmax + l + j * kLanes);
        for (int r = 0; r < R; ++r) mx = acc[r][j] > mx ? acc[r][j] : mx;
        store(colmax + l + j * kLanes, mx);
      }
  }
}

// out[r, :] = scale[r]·Σ_l p(r, l)·v[l, :] for R rows, hd = HV vectors; p(r, l) = p[r·prs + l·pls];
// scale null: 1.
template <int R, int HV>
void weighted_rows(int nk, const float* p, int prs, int pls, const float* v, int ldv, const float* scale, float* out,
                   int ldo) {
  VecF acc[R][HV] = {};
  for (int l = 0; l < nk; ++l) {
    VecF vv[HV];
    for (int h = 0; h < HV; ++h) vv[h] = load(v + static_cast<std::ptrdiff_t>(l) * ldv + h * kLanes);
    for (int r = 0; r < R; ++r) {
      const float pr = p[static_cast<std::ptrdiff_t>(r) * prs + static_cast<std::ptrdiff_t>(l) * pls];
      for (int h = 0; h < HV; ++h) acc[r][h] += pr * vv[h];
    }
  }
  for (int r = 0; r < R; ++r) {
    const float sr = scale ? scale[r] : 1.0f;
    for (int h = 0; h < HV; ++h) store(out + static_cast<std::ptrdiff_t>(r) * ldo + h * kLanes, sr * acc[r][h]);
  }
}

template <int HV>
void weighted_all(int nq, int nk, const float* p, int prs, int pls, const float* v, int ldv, const float* scale,
                  float* out, int ldo) {
  // accumulators: half the register file (32 vector registers with AVX-512 and NEON, 16 with AVX2)
  constexpr int kAccumulators = kLanes == 8 ? 8 : 16;
  constexpr int R = HV >= kAccumulators ? 1 : kAccumulators / HV;
  int i = 0;
  for (; i + R <= nq; i += R)
    weighted_rows<R, HV>(nk, p + static_cast<std::ptrdiff_t>(i) * prs, prs, pls, v, ldv, scale ? scale + i : nullptr,
                         out + static_cast<std::ptrdiff_t>(i) * ldo, ldo);
  for (; i < nq; ++i)
    weighted_rows<1, HV>(nk, p + static_cast<std::ptrdiff_t>(i) * prs, prs, pls, v, ldv, scale ? scale + i : nullptr,
                         out + static_cast<std::ptrdiff_t>(i) * ldo, ldo);
}

// out = diag(scale)·P·V for p(r, l) = p[r·prs + l·pls] (scale null: 1).
void weighted(int nq, int nk, int hd, const float* p, int prs, int pls, const float* v, int ldv, const float* scale,
              float* out, int ldo) {
  switch (hd % kLanes == 0 ? hd / kLanes : 0) {
    case 1: return weighted_all<1>(nq, nk, p, prs, pls, v, ldv, scale, out, ldo);
    case 2: return weighted_all<2>(nq, nk, p, prs, pls, v, ldv, scale, out, ldo);
    case 4: return weighted_all<4>(nq, nk, p, prs, pls, v, ldv, scale, out, ldo);
    case 8: return weighted_all<8>(nq, nk, p, prs, pls, v, ldv, scale, out, ldo);
    default:
      for (int r = 0; r < nq; ++r) {
        float* o = out + static_cast<std::ptrdiff_t>(r) * ldo;
        std::fill_n(o, hd, 0.0f);
        for (int l = 0; l < nk; ++l) {
          const float pr = p[static_cast<std::ptrdiff_t>(r) * prs + static_cast<std::ptrdiff_t>(l) * pls];
          const float* vl = v + static_cast<std::ptrdiff_t>(l) * ldv;
          for (int d = 0; d < hd; ++d) o[d] += pr * vl[d];
        }
        if (scale)
          for (int d = 0; d < hd; ++d) o[d] *= scale[r];
      }
  }
}

typedef std::int32_t VecI __attribute__((vector_size(kLanes * sizeof(std::int32_t))));

inline VecF splat(float x) { return VecF{} + x; }

// e^x, within ~2 ulp of expf for x in [-87, 88] (clamped outside): 2^n·e^r with n = round(x·log₂e),
// r = x − n·ln 2 in two parts and the Cephes polynomial for e^r on [−ln2/2, ln2/2].
inline VecF exp_vec(VecF x) {
  x = x < splat(-87.0f) ? splat(-87.0f) : x;
  x = x > splat(88.0f) ? splat(88.0f) : x;
  const VecF magic = splat(12582912.0f);  // 1.5·2²³: adding it rounds to an integer
  const VecF n = (x * splat(1.44269504f) + magic) - magic;
  const VecF r = (x - n * splat(0.693359375f)) - n * splat(-2.12194440e-4f);
  VecF p = splat(1.9875691500e-4f);
  p = p * r + splat(1.3981999507e-3f);
  p = p * r + splat(8.3334519073e-3f);
  p = p * r + splat(4.1665795894e-2f);
  p = p * r + splat(1.6666665459e-1f);
  p = p * r + splat(5.0000001201e-1f);
  const VecF y = p * (r * r) + r + splat(1.0f);
  const VecI bits = (__builtin_convertvector(n, VecI) + 127) << 23;
  VecF scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return y * scale;
}

// The softmax of each column of s[rows, cols] (cols a multiple of kLanes) but for its normalisation,
// given each column's maximum mx: s = exp(s − mx) in place, inv[c] = 1 / the column's sum. Row by
// row, up to eight vectors of columns at a time (independent chains, sequential memory).
void exp_columns(int rows, int cols, float* s, const float* mx, float* inv) {
  constexpr int kChunk = 8;
  for (int c0 = 0; c0 < cols; c0 += kChunk * kLanes) {
    const int nv = std::min(kChunk, (cols - c0) / kLanes);
    VecF m[kChunk], sum[kChunk] = {};
    for (int j = 0; j < nv; ++j) m[j] = load(mx + c0 + j * kLanes);
    for (int l = 0; l < rows; ++l)
      for (int j = 0; j < nv; ++j) {
        float* p = s + static_cast<std::ptrdiff_t>(l) * cols + c0 + j * kLanes;
        const VecF e = exp_vec(load(p) - m[j]);
        store(p, e);
        sum[j] += e;
      }
    for (int j = 0; j < nv; ++j) store(inv + c0 + j * kLanes, splat(1.0f) / sum[j]);
  }
}

// Many more keys than queries (the cross-attention: 49 queries on 196 keys): the queries are
// transposed instead of the keys (a quarter of the values moved), the scores formed keys × queries
// and the softmax taken down the columns, vectors across queries.
bool queries_transposed(int nq, int nk) { return nk >= 2 * nq; }

}  // namespace

std::size_t attention_fused_scratch(int nq, int nk, int hd) {
  if (queries_transposed(nq, nk)) return static_cast<std::size_t>(padded(nq, kQueryTile)) * (hd + nk + 1);
  return static_cast<std::size_t>(padded_keys(nk)) * (hd + nq);
}

void attention_fused(int nq, int nk, int hd, const float* q, int ldq, const float* k, int ldk, const float* v,
                     int ldv, float scale, float* out, int ldo, float* scratch) {
  if (queries_transposed(nq, nk)) {
    const int nqp = padded(nq, kQueryTile);
    float* qt = scratch;                                          // [hd, nqp], the queries transposed, scaled
    float* st = scratch + static_cast<std::ptrdiff_t>(hd) * nqp;  // [nk, nqp]
    float* mx = st + static_cast<std::ptrdiff_t>(nk) * nqp;  // [nqp], each query's highest score, then 1 / its sum
    for (int d = 0; d < hd; ++d) {
      float* row = qt + static_cast<std::ptrdiff_t>(d) * nqp;
      for (int r = 0; r < nq; ++r) row[r] = q[static_cast<std::ptrdiff_t>(r) * ldq + d] * scale;
      std::fill(row + nq, row + nqp, 0.0f);
    }
    std::fill_n(mx, nqp, -std::numeric_limits<float>::infinity());
    int l = 0;
    for (; l + 4 <= nk; l += 4)
      score_rows<4, kQueryVecs>(hd, nqp, k + static_cast<std::ptrdiff_t>(l) * ldk, ldk, qt,
                                st + static_cast<std::ptrdiff_t>(l) * nqp, mx);
    for (; l < nk; ++l)
      score_rows<1, kQueryVecs>(hd, nqp, k + static_cast<std::ptrdiff_t>(l) * ldk, ldk, qt,
                                st + static_cast<std::ptrdiff_t>(l) * nqp, mx);
    exp_columns(nk, nqp, st, mx, mx);  // the padding columns are scores of zero queries: finite, unused
    return weighted(nq, nk, hd, st, 1, nqp, v, ldv, mx, out, ldo);
  }
  const int nkp = padded_keys(nk);
  float* kt = scratch;                                          // [hd, nkp], the keys transposed, scaled
  float* s = scratch + static_cast<std::ptrdiff_t>(hd) * nkp;  // [nq, nkp]
  for (int d = 0; d < hd; ++d) {
    float* row = kt + static_cast<std::ptrdiff_t>(d) * nkp;
    for (int l = 0; l < nk; ++l) row[l] = k[static_cast<std::ptrdiff_t>(l) * ldk + d] * scale;
    std::fill(row + nk, row + nkp, 0.0f);
  }
  int i = 0;
  for (; i + 4 <= nq; i += 4)
    score_rows<4, 2>(hd, nkp, q + static_cast<std::ptrdiff_t>(i) * ldq, ldq, kt, s + static_cast<std::ptrdiff_t>(i) * nkp);
  for (; i < nq; ++i)
    score_rows<1, 2>(hd, nkp, q + static_cast<std::ptrdiff_t>(i) * ldq, ldq, kt, s + static_cast<std::ptrdiff_t>(i) * nkp);
  softmax_rows(nq, nk, s, nkp);
  weighted(nq, nk, hd, s, nkp, 1, v, ldv, nullptr, out, ldo);
}

void attention_head(int n, int hd, const float* q, const float* k, const float* v, int ld, float scale, float* out,
                    int ldo, float* scores, GemmScratch& scratch) {
  attention(n, n, hd, q, ld, k, ld, v, ld, scale, out, ldo, scores, scratch);
}

}  // namespace relnwm::engine
