#include "engine/gemm.hpp"

#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <cstring>

#include "engine/core/error.hpp"

// Eigen's blocked GEMM (Goto's algorithm with the packed kernels of the target ISA), driven
// directly so that we own the packing buffers: Eigen's product expressions allocate them per call.
namespace relnwm::engine {

namespace ei = Eigen::internal;
using Index = Eigen::Index;

struct GemmAccess {
  // level3_blocking whose buffers and block sizes we set.
  class Blocking : public ei::level3_blocking<float, float> {
   public:
    Blocking(float* a, float* b, Index mc, Index nc, Index kc) {
      m_blockA = a;
      m_blockB = b;
      m_mc = mc;
      m_nc = nc;
      m_kc = kc;
    }
  };

  // Block sizes for a column-major product rows x cols x depth, clamped to the buffers.
  static Blocking blocking(GemmScratch& s, Index rows, Index cols, Index depth) {
    Index kc = depth, mc = rows, nc = cols;
    ei::computeProductBlockingSizes<float, float, 1, Index>(kc, mc, nc, 1);
    const Index cap_a = static_cast<Index>(s.block_a_.size());
    const Index cap_b = static_cast<Index>(s.block_b_.size());
    RELNWM_DEMAND(cap_a > 0 && cap_b > 0);  // reserve() was never called
    // a shape larger than reserved runs with smaller blocks: slower, never out of bounds
    kc = std::min({kc, cap_a, cap_b});
    mc = std::min(mc, cap_a / kc);
    nc = std::min(nc, cap_b / kc);
    return Blocking(s.block_a_.data(), s.block_b_.data(), mc, nc, kc);
  }
};

void GemmScratch::reserve(int m, int n, int k) {
  // Products are computed as column-major Cᵀ[n,m] = B'[n,k] · Aᵀ[k,m].
  Index kc = k, mc = n, nc = m;
  ei::computeProductBlockingSizes<float, float, 1, Index>(kc, mc, nc, 1);
  const auto a = static_cast<std::size_t>(kc * mc), b = static_cast<std::size_t>(kc * nc);
  if (block_a_.size() < a) block_a_.resize(a);
  if (block_b_.size() < b) block_b_.resize(b);
}

namespace {

void scale_or_clear(int m, int n, float* c, int ldc, float beta) {
  if (beta == 1.0f) return;
  RELNWM_DEMAND(beta == 0.0f);
  for (int i = 0; i < m; ++i) std::fill_n(c + static_cast<std::ptrdiff_t>(i) * ldc, n, 0.0f);
}

}  // namespace

void gemm_nt(int m, int n, int k, const float* a, int lda, const float* b, int ldb, float* c, int ldc,
             GemmScratch& scratch, float alpha, float beta) {
  scale_or_clear(m, n, c, ldc, beta);
  if (m == 0 || n == 0 || k == 0) return;
  auto blk = GemmAccess::blocking(scratch, n, m, k);
  // Cᵀ (col-major n x m) = B (row-major n x k) · Aᵀ (col-major k x m)
  ei::general_matrix_matrix_product<Index, float, Eigen::RowMajor, false, float, Eigen::ColMajor, false,
                                    Eigen::ColMajor, 1>::run(n, m, k, b, ldb, a, lda, c, 1, ldc, alpha, blk);
}

void gemm_nn(int m, int n, int k, const float* a, int lda, const float* b, int ldb, float* c, int ldc,
             GemmScratch& scratch, float alpha, float beta) {
  scale_or_clear(m, n, c, ldc, beta);
  if (m == 0 || n == 0 || k == 0) return;
  auto blk = GemmAccess::blocking(scratch, n, m, k);
  // Cᵀ (col-major n x m) = Bᵀ (col-major n x k) · Aᵀ (col-major k x m)
  ei::general_matrix_matrix_product<Index, float, Eigen::ColMajor, false, float, Eigen::ColMajor, false,
                                    Eigen::ColMajor, 1>::run(n, m, k, b, ldb, a, lda, c, 1, ldc, alpha, blk);
}

namespace {

// Output features per thread, a multiple of the kernel's row block so no thread gets a ragged edge.
int chunk_of(int n, int threads) {
  constexpr int kAlign = 48;
  const int per = (n + threads - 1) / threads;
  return std::min(n, (per + kAlign - 1) / kAlign * kAlign);
}

}  // namespace

void linear_reserve(int m, int n, int k, std::span<GemmScratch> scratch) {
  const int chunk = chunk_of(n, static_cast<int>(scratch.size()));
  const int last = n - (n - 1) / chunk * chunk;
  for (auto& s : scratch) {
    s.reserve(m, chunk, k);
    s.reserve(m, last, k);
  }
}

void linear(int m, int n, int k, const float* x, int ldx, const float* w, const float* bias, float* y, int ldy,
            std::span<GemmScratch> scratch) {
  const int threads = static_cast<int>(scratch.size());
  RELNWM_DEMAND(threads >= 1);
  const int chunk = chunk_of(n, threads);
  const int n_chunks = (n + chunk - 1) / chunk;
  auto run = [&](int t) {
    const int n0 = t * chunk, nn = std::min(n, n0 + chunk) - n0;
    if (nn <= 0) return;
    for (int i = 0; i < m; ++i) {
      float* row = y + static_cast<std::ptrdiff_t>(i) * ldy + n0;
      if (bias)
        std::copy_n(bias + n0, nn, row);
      else
        std::fill_n(row, nn, 0.0f);
    }
    gemm_nt(m, nn, k, x, ldx, w + static_cast<std::ptrdiff_t>(n0) * k, k, y + n0, ldy, scratch[t], 1.0f, 1.0f);
  };
  if (n_chunks == 1) {
    run(0);
    return;
  }
#pragma omp parallel for num_threads(std::min(threads, n_chunks)) schedule(static, 1)
  for (int t = 0; t < n_chunks; ++t) run(t);
}

}  // namespace relnwm::engine

// ---- PackedLinear: a BLIS-style micro-kernel over pre-packed weight panels ------------------
//
// Y[m, n] = X[m, k]·Wᵀ with the vector dimension along the output features n (contiguous in Y):
// a register tile of kMr tokens x kNr features, kMr·kNr/kLanes accumulators, one broadcast of X
// per token and kNr/kLanes loads of the weight panel per step of k. Loops, outermost first:
// token chunks of kMc (packed X stays in L2), k blocks of kKc (a weight panel block stays in L1),
// the thread's feature panels, the chunk's token tiles.
#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
#include <immintrin.h>
#define RELNWM_MICRO_KERNEL 1
#elif defined(__aarch64__) && defined(__ARM_NEON)
#include <arm_neon.h>
#include <asm/hwcap.h>
#include <sys/auxv.h>
#define RELNWM_MICRO_KERNEL 1
#define RELNWM_NEON_KERNEL 1
#endif

namespace relnwm::engine {

namespace {

constexpr int kKc = 256;
#if defined(__AVX512F__)
constexpr int kLanes = 16, kNr = 32, kMr = 12;
#elif defined(RELNWM_NEON_KERNEL)
// 32 128-bit registers: 8 x 3 = 24 accumulators, 3 weight vectors, the broadcasts (docs/design/arm64.md)
constexpr int kLanes = 4, kNr = 12, kMr = 8;
#elif defined(RELNWM_MICRO_KERNEL)
constexpr int kLanes = 8, kNr = 16, kMr = 6;
#else
constexpr int kLanes = 1, kNr = 1, kMr = 1;
#endif
constexpr int kMc = 16 * kMr;

#if defined(RELNWM_MICRO_KERNEL)
#if defined(__AVX512F__)
using Vec = __m512;
inline Vec vzero() { return _mm512_setzero_ps(); }
inline Vec vload(const float* p) { return _mm512_load_ps(p); }
inline Vec vloadu(const float* p) { return _mm512_loadu_ps(p); }
inline void vstoreu(float* p, Vec v) { _mm512_storeu_ps(p, v); }
inline Vec vbroadcast(const float* p) { return _mm512_set1_ps(*p); }
inline Vec vfmadd(Vec a, Vec b, Vec c) { return _mm512_fmadd_ps(a, b, c); }
#elif defined(RELNWM_NEON_KERNEL)
using Vec = float32x4_t;
inline Vec vzero() { return vdupq_n_f32(0.0f); }
inline Vec vload(const float* p) { return vld1q_f32(p); }
inline Vec vloadu(const float* p) { return vld1q_f32(p); }
inline void vstoreu(float* p, Vec v) { vst1q_f32(p, v); }
inline Vec vbroadcast(const float* p) { return vld1q_dup_f32(p); }
inline Vec vfmadd(Vec a, Vec b, Vec c) { return vfmaq_f32(c, a, b); }
#else
using Vec = __m256;
inline Vec vzero() { return _mm256_setzero_ps(); }
inline Vec vload(const float* p) { return _mm256_load_ps(p); }
inline Vec vloadu(const float* p) { return _mm256_loadu_ps(p); }
inline void vstoreu(float* p, Vec v) { _mm256_storeu_ps(p, v); }
inline Vec vbroadcast(const float* p) { return _mm256_broadcast_ss(p); }
inline Vec vfmadd(Vec a, Vec b, Vec c) { return _mm256_fmadd_ps(a, b, c); }
#endif
constexpr int kVecs = kNr / kLanes;

// The epilogue of a tile: C = acc (+ init) (+ C).
template <int V>
inline void store_tile(Vec (&acc)[kMr][V], float* __restrict c, int ldc, int rows, const float* __restrict init, bool add) {
  for (int i = 0; i < rows; ++i)
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v) {
      float* dst = c + static_cast<std::ptrdiff_t>(i) * ldc + v * kLanes;
      Vec r = acc[i][v];
      if (init) r = r + vloadu(init + v * kLanes);
      if (add) r = r + vloadu(dst);
      vstoreu(dst, r);
    }
}

// C[rows, kNr] (stride ldc) = Xp[kc][kMr]ᵀ · Wp[kc][kNr] + init (kNr values, if any: the bias in
// the first k block) + C (if `add`: later k blocks, or accumulating); rows <= kMr, Xp zero-padded.
void micro_kernel(int kc, const float* __restrict wp, const float* __restrict xp, float* __restrict c, int ldc,
                  int rows, const float* __restrict init, bool add) {
  Vec acc[kMr][kVecs];
#pragma GCC unroll 16
  for (int i = 0; i < kMr; ++i)
#pragma GCC unroll 4
    for (int v = 0; v < kVecs; ++v) acc[i][v] = vzero();
  for (int p = 0; p < kc; ++p) {
    Vec w[kVecs];
#pragma GCC unroll 4
    for (int v = 0; v < kVecs; ++v) w[v] = vload(wp + v * kLanes);
#pragma GCC unroll 16
    for (int i = 0; i < kMr; ++i) {
      const Vec b = vbroadcast(xp + i);
#pragma GCC unroll 4
      for (int v = 0; v < kVecs; ++v) acc[i][v] = vfmadd(w[v], b, acc[i][v]);
    }
    wp += kNr;
    xp += kMr;
  }
  store_tile<kVecs>(acc, c, ldc, rows, init, add);
}
#endif

#if defined(RELNWM_MICRO_KERNEL) && defined(__AVX512F__) && defined(__AVX512BF16__)
#define RELNWM_BF16_KERNEL 1
// Round to nearest even, as vcvtneps2bf16 does (no NaNs reach here: weights are checked finite
// and an activation NaN stays a NaN through the truncation's exponent bits).
inline std::uint16_t to_bf16(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  u += 0x7FFFu + ((u >> 16) & 1u);
  return static_cast<std::uint16_t>(u >> 16);
}

// The same tile with vdpbf16ps: each step consumes a pair of k. Wp holds [pairs][kNr][2] bf16;
// Xp the tile's rows one after another, `stride` pairs of bf16 each (the even k in the low half),
// broadcast from memory as the kernel walks along k, so packing X is a row-wise conversion with no
// transpose. Products are exact in fp32 and accumulate in fp32.
void micro_kernel_bf16(int pairs, const std::uint16_t* __restrict wp, const std::uint32_t* __restrict xp, int stride,
                       float* __restrict c, int ldc, int rows, const float* __restrict init, bool add) {
  __m512 acc[kMr][2];
#pragma GCC unroll 16
  for (int i = 0; i < kMr; ++i) acc[i][0] = acc[i][1] = _mm512_setzero_ps();
  for (int p = 0; p < pairs; ++p) {
    const __m512bh w0 = (__m512bh)_mm512_load_si512(wp), w1 = (__m512bh)_mm512_load_si512(wp + 32);
#pragma GCC unroll 16
    for (int i = 0; i < kMr; ++i) {
      const __m512bh b = (__m512bh)_mm512_set1_epi32(static_cast<int>(xp[static_cast<std::ptrdiff_t>(i) * stride + p]));
      acc[i][0] = _mm512_dpbf16_ps(acc[i][0], w0, b);
      acc[i][1] = _mm512_dpbf16_ps(acc[i][1], w1, b);
    }
    wp += 2 * kNr;
  }
  store_tile<2>(acc, c, ldc, rows, init, add);
}

// One row of X as bf16 pairs: kc floats -> (kc + 1) / 2 words, vcvtne2ps2bf16 (nearest even) on
// 32 floats at a time, the ragged end through masked loads (zeros beyond kc).
void pack_row_bf16(const float* src, int kc, std::uint32_t* dst) {
  int q = 0;
  for (; q + 32 <= kc; q += 32) {
    const __m512bh h = _mm512_cvtne2ps_pbh(_mm512_loadu_ps(src + q + 16), _mm512_loadu_ps(src + q));
    _mm512_storeu_si512(dst + q / 2, (__m512i)h);
  }
  if (q < kc) {
    const int left = kc - q;
    const __mmask16 lo = static_cast<__mmask16>(left >= 16 ? 0xFFFF : (1u << left) - 1);
    const __mmask16 hi = static_cast<__mmask16>(left <= 16 ? 0 : (1u << (left - 16)) - 1);
    const __m512bh h = _mm512_cvtne2ps_pbh(_mm512_maskz_loadu_ps(hi, src + q + 16), _mm512_maskz_loadu_ps(lo, src + q));
    const int words = (left + 1) / 2;
    _mm512_mask_storeu_epi32(dst + q / 2, static_cast<__mmask16>(words >= 16 ? 0xFFFF : (1u << words) - 1), (__m512i)h);
  }
}
#endif

#if defined(RELNWM_NEON_KERNEL)
#define RELNWM_FP16_KERNEL 1
// Armv8.2-A FP16 arithmetic, compiled for that architecture function by function and used only
// where the CPU says it has it (HWCAP_ASIMDHP), so one aarch64 build runs on every Armv8-A.
// Tile: 8 tokens x 24 features = 24 half-precision accumulators (8 lanes each), 3 weight vectors
// and the 8 tokens' values of one k in one register, multiplied by lane (FMLA by element). The
// half sums of every kSub16 steps are converted and added into an fp32 tile: a block's rounding
// grows with its length, the fp32 tile keeps it from growing with k.
constexpr int kMr16 = 8, kNr16 = 24, kVecs16 = kNr16 / 8, kSub16 = 32, kMc16 = 16 * kMr16;
static_assert(kNr16 % kNr == 0, "the fp16 panels pad the bias to a multiple of the fp32 panels");

bool cpu_has_fp16() {
  static const bool has = (getauxval(AT_HWCAP) & HWCAP_ASIMDHP) && (getauxval(AT_HWCAP) & HWCAP_FPHP);
  return has;
}

#define RELNWM_FP16_TARGET __attribute__((target("arch=armv8.2-a+fp16")))

template <int I>
RELNWM_FP16_TARGET inline void fma_row16(float16x8_t (&acc)[kMr16][kVecs16], const float16x8_t (&w)[kVecs16], float16x8_t x) {
#pragma GCC unroll 4
  for (int v = 0; v < kVecs16; ++v) acc[I][v] = vfmaq_laneq_f16(acc[I][v], w[v], x, I);
}

// C[rows, kNr16] (stride ldc) = Xp[kc][kMr16]ᵀ · Wp[kc][kNr16] (+ init) (+ C if `add`).
RELNWM_FP16_TARGET void micro_kernel_fp16(int kc, const __fp16* __restrict wp, const __fp16* __restrict xp,
                                          float* __restrict c, int ldc, int rows, const float* __restrict init,
                                          bool add) {
  alignas(16) float tile[kMr16 * kNr16] = {};
  for (int p0 = 0; p0 < kc; p0 += kSub16) {
    const int pe = std::min(kc, p0 + kSub16);
    float16x8_t acc[kMr16][kVecs16];
#pragma GCC unroll 8
    for (int i = 0; i < kMr16; ++i)
#pragma GCC unroll 4
      for (int v = 0; v < kVecs16; ++v) acc[i][v] = vdupq_n_f16(0);
    for (int p = p0; p < pe; ++p) {
      const float16x8_t x = vld1q_f16(xp + static_cast<std::ptrdiff_t>(p) * kMr16);
      float16x8_t w[kVecs16];
#pragma GCC unroll 4
      for (int v = 0; v < kVecs16; ++v) w[v] = vld1q_f16(wp + static_cast<std::ptrdiff_t>(p) * kNr16 + v * 8);
      fma_row16<0>(acc, w, x), fma_row16<1>(acc, w, x), fma_row16<2>(acc, w, x), fma_row16<3>(acc, w, x);
      fma_row16<4>(acc, w, x), fma_row16<5>(acc, w, x), fma_row16<6>(acc, w, x), fma_row16<7>(acc, w, x);
    }
#pragma GCC unroll 8
    for (int i = 0; i < kMr16; ++i)
#pragma GCC unroll 4
      for (int v = 0; v < kVecs16; ++v) {
        float* t = tile + i * kNr16 + v * 8;
        vst1q_f32(t, vaddq_f32(vld1q_f32(t), vcvt_f32_f16(vget_low_f16(acc[i][v]))));
        vst1q_f32(t + 4, vaddq_f32(vld1q_f32(t + 4), vcvt_high_f32_f16(acc[i][v])));
      }
  }
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < kNr16; j += 4) {
      float* dst = c + static_cast<std::ptrdiff_t>(i) * ldc + j;
      float32x4_t r = vld1q_f32(tile + i * kNr16 + j);
      if (init) r = vaddq_f32(r, vld1q_f32(init + j));
      if (add) r = vaddq_f32(r, vld1q_f32(dst));
      vst1q_f32(dst, r);
    }
}
#endif

[[maybe_unused]] int round_up(int v, int to) { return (v + to - 1) / to * to; }

// A ragged last panel's tile, computed into `tmp` [rows, ld]: written, or added, to the `cols`
// valid columns of C.
[[maybe_unused]] void store_ragged(const float* tmp, int ld, float* c, int ldc, int rows, int cols, bool add) {
  for (int i = 0; i < rows; ++i)
    for (int f = 0; f < cols; ++f) {
      float& d = c[static_cast<std::ptrdiff_t>(i) * ldc + f];
      d = add ? d + tmp[i * ld + f] : tmp[i * ld + f];
    }
}

// run(t, p0, p1) for the threads that share `panels` weight panels equally: t's are [p0, p1).
template <class Run>
[[maybe_unused]] void over_panel_threads(int panels, int threads, const Run& run) {
  const int per_thread = (panels + threads - 1) / threads;
  const int n_threads = (panels + per_thread - 1) / per_thread;
  auto one = [&](int t) { run(t, t * per_thread, std::min(panels, (t + 1) * per_thread)); };
  if (n_threads == 1) {
    one(0);
    return;
  }
#pragma omp parallel for num_threads(n_threads) schedule(static, 1)
  for (int t = 0; t < n_threads; ++t) one(t);
}

}  // namespace

bool PackedLinear::supported(Precision precision) {
  switch (precision) {
    case Precision::fp32: return true;
    case Precision::bf16:
#if defined(RELNWM_BF16_KERNEL)
      return true;
#else
      return false;
#endif
    case Precision::fp16:
#if defined(RELNWM_FP16_KERNEL)
      return cpu_has_fp16();
#else
      return false;
#endif
  }
  return false;
}

const char* PackedLinear::unsupported_reason(Precision precision) {
  if (supported(precision)) return "";
  if (precision == Precision::bf16)
    return "bf16 products need AVX512-BF16: a native build (RELNWM_NATIVE=ON) on an x86 CPU that has it";
#if defined(RELNWM_FP16_KERNEL)
  return "fp16 products need Armv8.2-A FP16 arithmetic, which this CPU does not report (HWCAP_ASIMDHP)";
#else
  return "fp16 products need an aarch64 build on a CPU with Armv8.2-A FP16 arithmetic";
#endif
}

const char* PackedLinear::kernel() {
#if defined(__AVX512F__)
  return "avx512";
#elif defined(RELNWM_NEON_KERNEL)
  return "neon";
#elif defined(RELNWM_MICRO_KERNEL)
  return "avx2";
#else
  return "eigen";
#endif
}

PackedLinear::PackedLinear(std::span<const float> weight, std::span<const float> bias, int n, int k, Precision precision)
    : n_(n), k_(k), precision_(precision), bias_(bias.begin(), bias.end()) {
  if (!supported(precision)) throw Error(unsupported_reason(precision));
  RELNWM_DEMAND(n > 0 && k > 0 && weight.size() == static_cast<std::size_t>(n) * k);
  RELNWM_DEMAND(bias.empty() || bias.size() == static_cast<std::size_t>(n));
#if defined(RELNWM_MICRO_KERNEL)
  // panel j holds features [j·kNr, (j+1)·kNr) as [k][kNr], zero beyond n
  const int panels = round_up(n, kNr) / kNr;
#if defined(RELNWM_FP16_KERNEL)
  bias_panels_.assign(static_cast<std::size_t>(round_up(n, kNr16)), 0.0f);  // whole panels of either kernel
#else
  bias_panels_.assign(static_cast<std::size_t>(panels) * kNr, 0.0f);
#endif
  std::copy(bias.begin(), bias.end(), bias_panels_.begin());
  w_.assign(static_cast<std::size_t>(panels) * k * kNr, 0.0f);
  for (int j = 0; j < panels; ++j)
    for (int f = 0; f < kNr && j * kNr + f < n; ++f) {
      const float* src = weight.data() + static_cast<std::size_t>(j * kNr + f) * k;
      float* dst = w_.data() + static_cast<std::size_t>(j) * k * kNr + f;
      for (int p = 0; p < k; ++p) dst[static_cast<std::size_t>(p) * kNr] = src[p];
    }
#if defined(RELNWM_FP16_KERNEL)
  if (precision_ == Precision::fp16) {  // panel j holds features [j·24, (j+1)·24) as [k][24] halves
    const int panels16 = round_up(n, kNr16) / kNr16;
    wb_.assign(static_cast<std::size_t>(panels16) * k * kNr16, 0);
    auto* wh = reinterpret_cast<__fp16*>(wb_.data());
    for (int j = 0; j < panels16; ++j)
      for (int f = 0; f < kNr16 && j * kNr16 + f < n; ++f)
        for (int q = 0; q < k; ++q)
          wh[(static_cast<std::size_t>(j) * k + q) * kNr16 + f] =
              static_cast<__fp16>(weight[static_cast<std::size_t>(j * kNr16 + f) * k + q]);
  }
#endif
#if defined(RELNWM_BF16_KERNEL)
  if (precision_ == Precision::bf16) {  // panel j as [k/2 pairs][kNr][2], k padded to even with zeros
    const int pairs = (k + 1) / 2;
    wb_.assign(static_cast<std::size_t>(panels) * pairs * kNr * 2, 0);
    for (int j = 0; j < panels; ++j)
      for (int f = 0; f < kNr && j * kNr + f < n; ++f)
        for (int q = 0; q < k; ++q)
          wb_[((static_cast<std::size_t>(j) * pairs + q / 2) * kNr + f) * 2 + q % 2] =
              to_bf16(weight[static_cast<std::size_t>(j * kNr + f) * k + q]);
  }
#endif
#else
  w_.assign(weight.begin(), weight.end());
#endif
}

std::vector<float> PackedLinear::unpack() const {
  std::vector<float> w(static_cast<std::size_t>(n_) * k_);
#if defined(RELNWM_MICRO_KERNEL)
  for (int f = 0; f < n_; ++f)
    for (int p = 0; p < k_; ++p)
      w[static_cast<std::size_t>(f) * k_ + p] =
          w_[(static_cast<std::size_t>(f / kNr) * k_ + p) * kNr + f % kNr];
#else
  std::copy(w_.begin(), w_.end(), w.begin());
#endif
  return w;
}

void PackedLinear::reserve(int m, int n, int k, std::span<GemmScratch> scratch) {
#if defined(RELNWM_MICRO_KERNEL)
  (void)n;
  const auto need = static_cast<std::size_t>(std::min(round_up(m, kMr), kMc)) * std::min(k, kKc);
  for (auto& s : scratch) {
    if (s.block_b_.size() < need) s.block_b_.resize(need);
  }
#else
  linear_reserve(m, n, k, scratch);
#endif
}

#if defined(RELNWM_BF16_KERNEL)
void PackedLinear::run_bf16_block(int m, int m0, int mc, int k0, int kc, const float* x, int ldx, float* y, int ldy,
                                  int p0, int p1, bool accumulate, float* scratch) const {
  const int tiles = (mc + kMr - 1) / kMr, pairs = (kc + 1) / 2, all_pairs = (k_ + 1) / 2;
  auto* xp = reinterpret_cast<std::uint32_t*>(scratch);  // [tiles][kMr][pairs]: half the fp32 tile's bytes
  for (int tile = 0; tile < tiles; ++tile)
    for (int i = 0; i < kMr; ++i) {
      const int r = m0 + tile * kMr + i;
      std::uint32_t* dst = xp + (static_cast<std::size_t>(tile) * kMr + i) * pairs;
      if (r < m0 + mc)
        pack_row_bf16(x + static_cast<std::ptrdiff_t>(r) * ldx + k0, kc, dst);
      else
        std::fill_n(dst, pairs, 0u);
    }
  // the first k block adds the bias (if any); later ones, or accumulating, add to C
  const bool add = k0 > 0 || accumulate;
  for (int j = p0; j < p1; ++j) {
    const std::uint16_t* wp = wb_.data() + (static_cast<std::size_t>(j) * all_pairs + k0 / 2) * kNr * 2;
    const float* init = k0 == 0 && !bias_.empty() ? bias_panels_.data() + static_cast<std::size_t>(j) * kNr : nullptr;
    const bool full = (j + 1) * kNr <= n_;
    for (int tile = 0; tile < tiles; ++tile) {
      const int r0 = m0 + tile * kMr, rows = std::min(kMr, m - r0);
      float* c = y + static_cast<std::ptrdiff_t>(r0) * ldy + j * kNr;
      const std::uint32_t* xt = xp + static_cast<std::size_t>(tile) * pairs * kMr;
      if (full) {
        micro_kernel_bf16(pairs, wp, xt, pairs, c, ldy, rows, init, add);
      } else {
        alignas(64) float tmp[kMr * kNr] = {};
        micro_kernel_bf16(pairs, wp, xt, pairs, tmp, kNr, rows, init, false);
        store_ragged(tmp, kNr, c, ldy, rows, n_ - j * kNr, add);
      }
    }
  }
}
#endif

void PackedLinear::forward(int m, const float* x, int ldx, float* y, int ldy, std::span<GemmScratch> scratch,
                           bool accumulate) const {
  const int threads = static_cast<int>(scratch.size());
  RELNWM_DEMAND(threads >= 1);
  if (precision_ == Precision::fp16) return forward_fp16(m, x, ldx, y, ldy, scratch, accumulate);
#if defined(RELNWM_MICRO_KERNEL)
  const int panels = round_up(n_, kNr) / kNr;
  auto run = [&](int t, int p0, int p1) {
    float* xp = scratch[t].block_b_.data();
    RELNWM_DEMAND(scratch[t].block_b_.size() >= static_cast<std::size_t>(std::min(round_up(m, kMr), kMc)) *
                                                    std::min(k_, kKc));
    for (int m0 = 0; m0 < m; m0 += kMc) {
      const int mc = std::min(kMc, m - m0), tiles = (mc + kMr - 1) / kMr;
      for (int k0 = 0; k0 < k_; k0 += kKc) {
        const int kc = std::min(kKc, k_ - k0);
        // pack X[m0 .. m0+mc, k0 .. k0+kc] as tiles of [kc][kMr], zero-padded
#if defined(RELNWM_BF16_KERNEL)
        if (precision_ == Precision::bf16) {
          run_bf16_block(m, m0, mc, k0, kc, x, ldx, y, ldy, p0, p1, accumulate, xp);
          continue;
        }
#endif
        for (int tile = 0; tile < tiles; ++tile) {
          float* dst = xp + static_cast<std::size_t>(tile) * kc * kMr;
          for (int i = 0; i < kMr; ++i) {
            const int r = m0 + tile * kMr + i;
            if (r < m0 + mc) {
              const float* src = x + static_cast<std::ptrdiff_t>(r) * ldx + k0;
              for (int p = 0; p < kc; ++p) dst[p * kMr + i] = src[p];
            } else {
              for (int p = 0; p < kc; ++p) dst[p * kMr + i] = 0.0f;
            }
          }
        }
        // the first k block adds the bias (if any); later ones, or accumulating, add to C
        const bool add = k0 > 0 || accumulate;
        for (int j = p0; j < p1; ++j) {
          const float* wp = w_.data() + (static_cast<std::size_t>(j) * k_ + k0) * kNr;
          const float* init = k0 == 0 && !bias_.empty() ? bias_panels_.data() + static_cast<std::size_t>(j) * kNr : nullptr;
          const bool full = (j + 1) * kNr <= n_;
          for (int tile = 0; tile < tiles; ++tile) {
            const int r0 = m0 + tile * kMr, rows = std::min(kMr, m - r0);
            float* c = y + static_cast<std::ptrdiff_t>(r0) * ldy + j * kNr;
            if (full) {
              micro_kernel(kc, wp, xp + static_cast<std::size_t>(tile) * kc * kMr, c, ldy, rows, init, add);
            } else {
              // a ragged last panel: compute into a full tile, write or add the valid columns
              alignas(64) float tmp[kMr * kNr] = {};
              micro_kernel(kc, wp, xp + static_cast<std::size_t>(tile) * kc * kMr, tmp, kNr, rows, init, false);
              store_ragged(tmp, kNr, c, ldy, rows, n_ - j * kNr, add);
            }
          }
        }
      }
    }
  };
  over_panel_threads(panels, threads, run);
#else
  if (accumulate) {
    gemm_nt(m, n_, k_, x, ldx, w_.data(), k_, y, ldy, scratch[0], 1.0f, 1.0f);
    if (!bias_.empty())
      for (int i = 0; i < m; ++i)
        for (int j = 0; j < n_; ++j) y[static_cast<std::ptrdiff_t>(i) * ldy + j] += bias_[j];
  } else
    linear(m, n_, k_, x, ldx, w_.data(), bias_.empty() ? nullptr : bias_.data(), y, ldy, scratch);
#endif
}

void PackedLinear::forward_fp16(int m, const float* x, int ldx, float* y, int ldy, std::span<GemmScratch> scratch,
                                bool accumulate) const {
#if defined(RELNWM_FP16_KERNEL)
  const int threads = static_cast<int>(scratch.size());
  const int panels = round_up(n_, kNr16) / kNr16;
  const auto* wh = reinterpret_cast<const __fp16*>(wb_.data());
  auto run = [&](int t, int p0, int p1) {
    // X as halves: [tiles][kc][kMr16], within the fp32 tile buffer reserve() sized (kMr16 = kMr)
    auto* xp = reinterpret_cast<__fp16*>(scratch[t].block_b_.data());
    RELNWM_DEMAND(scratch[t].block_b_.size() >= static_cast<std::size_t>(std::min(round_up(m, kMr), kMc)) * std::min(k_, kKc));
    for (int m0 = 0; m0 < m; m0 += kMc16) {
      const int mc = std::min(kMc16, m - m0), tiles = (mc + kMr16 - 1) / kMr16;
      for (int k0 = 0; k0 < k_; k0 += kKc) {
        const int kc = std::min(kKc, k_ - k0);
        for (int tile = 0; tile < tiles; ++tile) {
          __fp16* dst = xp + static_cast<std::size_t>(tile) * kc * kMr16;
          for (int i = 0; i < kMr16; ++i) {
            const int r = m0 + tile * kMr16 + i;
            const float* src = r < m0 + mc ? x + static_cast<std::ptrdiff_t>(r) * ldx + k0 : nullptr;
            for (int p = 0; p < kc; ++p) dst[p * kMr16 + i] = src ? static_cast<__fp16>(src[p]) : static_cast<__fp16>(0.0f);
          }
        }
        const bool add = k0 > 0 || accumulate;
        for (int j = p0; j < p1; ++j) {
          const __fp16* wp = wh + (static_cast<std::size_t>(j) * k_ + k0) * kNr16;
          const float* init = k0 == 0 && !bias_.empty() ? bias_panels_.data() + static_cast<std::size_t>(j) * kNr16 : nullptr;
          const bool full = (j + 1) * kNr16 <= n_;
          for (int tile = 0; tile < tiles; ++tile) {
            const int r0 = m0 + tile * kMr16, rows = std::min(kMr16, m - r0);
            float* c = y + static_cast<std::ptrdiff_t>(r0) * ldy + j * kNr16;
            const __fp16* xt = xp + static_cast<std::size_t>(tile) * kc * kMr16;
            if (full) {
              micro_kernel_fp16(kc, wp, xt, c, ldy, rows, init, add);
            } else {
              alignas(16) float tmp[kMr16 * kNr16];
              micro_kernel_fp16(kc, wp, xt, tmp, kNr16, rows, init, false);
              store_ragged(tmp, kNr16, c, ldy, rows, n_ - j * kNr16, add);
            }
          }
        }
      }
    }
  };
  over_panel_threads(panels, threads, run);
#else
  (void)m, (void)x, (void)ldx, (void)y, (void)ldy, (void)scratch, (void)accumulate;
  RELNWM_DEMAND(false);  // the constructor refuses fp16 where there is no such kernel
#endif
}

}  // namespace relnwm::engine
