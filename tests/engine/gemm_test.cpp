// Tests for engine/gemm.cpp
#include "engine/gemm.hpp"

#include <gtest/gtest.h>

#include <string>

#include "engine/core/error.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::random_normal;

// C[m,n] = A[m,k]·op(B) the slow way, in double.
std::vector<float> naive(int m, int n, int k, const std::vector<float>& a, int lda, const std::vector<float>& b,
                         int ldb, bool b_transposed) {
  std::vector<float> c(static_cast<std::size_t>(m) * n);
  for (int i = 0; i < m; ++i)
    for (int j = 0; j < n; ++j) {
      double s = 0;
      for (int p = 0; p < k; ++p)
        s += static_cast<double>(a[i * lda + p]) * (b_transposed ? b[j * ldb + p] : b[p * ldb + j]);
      c[i * n + j] = static_cast<float>(s);
    }
  return c;
}

struct Shape {
  int m, n, k;
};

class GemmShapes : public ::testing::TestWithParam<Shape> {};

TEST_P(GemmShapes, NtMatchesNaive) {
  const auto [m, n, k] = GetParam();
  const int lda = k + 3, ldb = k + 5, ldc = n + 7;  // strided, as the attention heads are
  const auto a = random_normal(static_cast<std::size_t>(m) * lda, 1), b = random_normal(static_cast<std::size_t>(n) * ldb, 2);
  std::vector<float> c(static_cast<std::size_t>(m) * ldc, 42.0f);
  GemmScratch s;
  s.reserve(m, n, k);
  gemm_nt(m, n, k, a.data(), lda, b.data(), ldb, c.data(), ldc, s, 0.5f);
  const auto ref = naive(m, n, k, a, lda, b, ldb, true);
  for (int i = 0; i < m; ++i)
    for (int j = 0; j < n; ++j) ASSERT_NEAR(c[i * ldc + j], 0.5f * ref[i * n + j], 1e-4 * std::sqrt(k)) << i << "," << j;
  EXPECT_EQ(c[n], 42.0f);  // the padding between rows is untouched
}

TEST_P(GemmShapes, NnMatchesNaiveAndAccumulates) {
  const auto [m, n, k] = GetParam();
  const int lda = k + 1, ldb = n + 2;
  const auto a = random_normal(static_cast<std::size_t>(m) * lda, 3), b = random_normal(static_cast<std::size_t>(k) * ldb, 4);
  std::vector<float> c(static_cast<std::size_t>(m) * n, 1.0f);
  GemmScratch s;
  s.reserve(m, n, k);
  gemm_nn(m, n, k, a.data(), lda, b.data(), ldb, c.data(), n, s, 1.0f, 1.0f);
  const auto ref = naive(m, n, k, a, lda, b, ldb, false);
  for (int i = 0; i < m * n; ++i) ASSERT_NEAR(c[i], 1.0f + ref[i], 1e-4 * std::sqrt(k)) << i;
}

INSTANTIATE_TEST_SUITE_P(Shapes, GemmShapes,
                         ::testing::Values(Shape{1, 1, 1}, Shape{5, 7, 3}, Shape{201, 201, 64}, Shape{201, 64, 201},
                                           Shape{37, 1152, 384}, Shape{100, 50, 1536}, Shape{300, 301, 302}));

TEST(Gemm, LinearAddsBiasAndSplitsAcrossThreads) {
  const int m = 203, n = 1152, k = 384;
  const auto x = random_normal(static_cast<std::size_t>(m) * k, 5), w = random_normal(static_cast<std::size_t>(n) * k, 6),
             bias = random_normal(n, 7);
  const auto ref = naive(m, n, k, x, k, w, k, true);
  for (int threads : {1, 2, 3}) {
    std::vector<GemmScratch> s(threads);
    linear_reserve(m, n, k, s);
    std::vector<float> y(static_cast<std::size_t>(m) * n, -1.0f);
    linear(m, n, k, x.data(), k, w.data(), bias.data(), y.data(), n, s);
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < n; ++j) ASSERT_NEAR(y[i * n + j], ref[i * n + j] + bias[j], 2e-3) << threads << " threads";
  }
}

TEST(Gemm, UndersizedScratchStillComputesCorrectly) {
  // reserve() for a small product, then run a larger one: block sizes are clamped to the buffers.
  const int m = 150, n = 260, k = 700;
  const auto a = random_normal(static_cast<std::size_t>(m) * k, 8), b = random_normal(static_cast<std::size_t>(n) * k, 9);
  GemmScratch s;
  s.reserve(16, 16, k);
  std::vector<float> c(static_cast<std::size_t>(m) * n);
  gemm_nt(m, n, k, a.data(), k, b.data(), k, c.data(), n, s);
  const auto ref = naive(m, n, k, a, k, b, k, true);
  EXPECT_LT(test::max_abs_diff(c, ref), 2e-3);
}

class PackedLinearShapes : public ::testing::TestWithParam<Shape> {};

TEST_P(PackedLinearShapes, MatchesNaiveForEveryThreadCount) {
  const auto [m, n, k] = GetParam();
  const int ldx = k + 4, ldy = n + 3;
  const auto x = random_normal(static_cast<std::size_t>(m) * ldx, 10), w = random_normal(static_cast<std::size_t>(n) * k, 11),
             bias = random_normal(n, 12);
  const PackedLinear lin(w, bias, n, k);
  EXPECT_EQ(lin.unpack(), w);
  const auto ref = naive(m, n, k, x, ldx, w, k, true);
  for (int threads : {1, 2, 3}) {
    std::vector<GemmScratch> s(threads);
    PackedLinear::reserve(m, n, k, s);
    std::vector<float> y(static_cast<std::size_t>(m) * ldy, 7.0f);
    lin.forward(m, x.data(), ldx, y.data(), ldy, s);
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < n; ++j)
        ASSERT_NEAR(y[i * ldy + j], ref[i * n + j] + bias[j], 1e-4 * std::sqrt(k)) << i << "," << j << ", " << threads;
      for (int j = n; j < ldy; ++j) ASSERT_EQ(y[i * ldy + j], 7.0f);  // the padding between rows is untouched
    }
    // accumulate: the residual epilogue, y += x·wᵀ + bias (the layers with a folded LayerScale)
    lin.forward(m, x.data(), ldx, y.data(), ldy, s, /*accumulate=*/true);
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < n; ++j)
        ASSERT_NEAR(y[i * ldy + j], 2 * (ref[i * n + j] + bias[j]), 2e-4 * std::sqrt(k)) << i << "," << j << ", " << threads;
      for (int j = n; j < ldy; ++j) ASSERT_EQ(y[i * ldy + j], 7.0f);
    }
  }
}

// ragged tokens (not a multiple of the 6/8/12-row tile), ragged features (not a multiple of the
// 12/16/32-wide panel), k across several 256-blocks, and more rows than one 192-row chunk
INSTANTIATE_TEST_SUITE_P(Shapes, PackedLinearShapes,
                         ::testing::Values(Shape{1, 1, 1}, Shape{5, 7, 3}, Shape{201, 1152, 384}, Shape{13, 40, 600},
                                           Shape{400, 33, 257}, Shape{1608, 64, 1536}));

// A reduced-precision product against the exact one on the same ragged shapes: every element
// within `relative` of the absolute products' sum Σ|x||w| (+ `slack`), the RMS relative error below
// `typical`, and accumulate (y += x·wᵀ + bias) within twice that.
void expect_within_rounding(Shape shape, Precision precision, double relative, double slack, double typical,
                            std::uint64_t seed) {
  if (!PackedLinear::supported(precision)) {
    EXPECT_THROW(PackedLinear(std::vector<float>(4, 1.0f), {}, 2, 2, precision), Error);
    GTEST_SKIP() << PackedLinear::unsupported_reason(precision);
  }
  const auto [m, n, k] = shape;
  const int ldx = k + 4, ldy = n + 3;
  const auto x = random_normal(static_cast<std::size_t>(m) * ldx, seed),
             w = random_normal(static_cast<std::size_t>(n) * k, seed + 1), bias = random_normal(n, seed + 2);
  const PackedLinear lin(w, bias, n, k, precision);
  EXPECT_EQ(lin.precision(), precision);
  std::vector<float> ax(x.size()), aw(w.size());
  for (std::size_t i = 0; i < x.size(); ++i) ax[i] = std::abs(x[i]);
  for (std::size_t i = 0; i < w.size(); ++i) aw[i] = std::abs(w[i]);
  const auto ref = naive(m, n, k, x, ldx, w, k, true), bound = naive(m, n, k, ax, ldx, aw, k, true);
  for (int threads : {1, 2}) {
    std::vector<GemmScratch> s(threads);
    PackedLinear::reserve(m, n, k, s);
    std::vector<float> y(static_cast<std::size_t>(m) * ldy, 7.0f);
    lin.forward(m, x.data(), ldx, y.data(), ldy, s);
    double err2 = 0, ref2 = 0;
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < n; ++j) {
        const double e = y[i * ldy + j] - (ref[i * n + j] + bias[j]);
        ASSERT_LE(std::abs(e), relative * bound[i * n + j] + slack) << i << "," << j << ", " << threads;
        err2 += e * e, ref2 += static_cast<double>(ref[i * n + j]) * ref[i * n + j];
      }
      for (int j = n; j < ldy; ++j) ASSERT_EQ(y[i * ldy + j], 7.0f);  // the padding between rows is untouched
    }
    EXPECT_LT(std::sqrt(err2 / std::max(ref2, 1e-30)), typical) << "typical relative error";
    lin.forward(m, x.data(), ldx, y.data(), ldy, s, /*accumulate=*/true);
    for (int j = 0; j < n; ++j) ASSERT_NEAR(y[j], 2 * (ref[j] + bias[j]), 2 * (relative * bound[j] + slack)) << j;
  }
}

// bf16 inputs and weights, fp32 accumulation: within the rounding of two bf16 factors (2^-8
// relative each) of the exact product.
TEST_P(PackedLinearShapes, Bf16IsWithinBf16Rounding) {
  expect_within_rounding(GetParam(), Precision::bf16, 2.0 * 0x1p-8, 1e-5, 1e-2, 10);
}

// fp16 inputs and weights, half-precision FMLA over blocks of 32 k, fp32 across blocks: within
// the rounding of two halves (2^-11 relative each) plus a block's half sums (at most 32 roundings
// of 2^-11 of the block's absolute products) of the exact product; and, typically, far tighter.
TEST_P(PackedLinearShapes, Fp16IsWithinFp16Rounding) {
  const int k = GetParam().k;
  expect_within_rounding(GetParam(), Precision::fp16, (2.0 + std::min(k, 32)) * 0x1p-11, 1e-4, 2e-3, 20);
}

// The kernel the shapes above exercised is the one this architecture should have (a build that
// silently fell back to Eigen would pass them too).
TEST(PackedLinear, RunsTheMicroKernelOfTheTarget) {
  const std::string k = PackedLinear::kernel();
#if defined(__aarch64__)
  EXPECT_EQ(k, "neon");
#elif defined(__AVX512F__)
  EXPECT_EQ(k, "avx512");
#elif defined(__AVX2__) && defined(__FMA__)
  EXPECT_EQ(k, "avx2");
#else
  EXPECT_EQ(k, "eigen");
#endif
}

TEST(PackedLinear, NoBiasMeansZero) {
  const auto x = random_normal(3 * 5, 13), w = random_normal(4 * 5, 14);
  const PackedLinear lin(w, {}, 4, 5);
  std::vector<GemmScratch> s(1);
  PackedLinear::reserve(3, 4, 5, s);
  std::vector<float> y(12, 99.0f);
  lin.forward(3, x.data(), 5, y.data(), 4, s);
  EXPECT_LT(test::max_abs_diff(y, naive(3, 4, 5, x, 5, w, 5, true)), 1e-5);
}

}  // namespace
}  // namespace relnwm::engine
