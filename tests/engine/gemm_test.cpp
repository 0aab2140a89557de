// Tests for engine/gemm.cpp
#include "engine/gemm.hpp"

#include <gtest/gtest.h>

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

}  // namespace
}  // namespace relnwm::engine
