// Tests for engine/kernels.cpp
#include "engine/kernels.hpp"

#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <numbers>

#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::random_normal;

TEST(Kernels, LayerNormMatchesNaive) {
  const int rows = 7, dim = 384, ld = 400;
  auto x = random_normal(static_cast<std::size_t>(rows) * ld, 1, 3.0f);
  for (int r = 0; r < rows; ++r)
    for (int i = 0; i < dim; ++i) x[r * ld + i] += 5.0f * r;  // offsets that a one-pass variance would suffer from
  const auto w = random_normal(dim, 2), b = random_normal(dim, 3);
  std::vector<float> y(static_cast<std::size_t>(rows) * dim);
  layer_norm(rows, dim, x.data(), ld, w.data(), b.data(), 1e-5f, y.data(), dim);
  for (int r = 0; r < rows; ++r) {
    double mean = 0, var = 0;
    for (int i = 0; i < dim; ++i) mean += x[r * ld + i];
    mean /= dim;
    for (int i = 0; i < dim; ++i) var += (x[r * ld + i] - mean) * (x[r * ld + i] - mean);
    var /= dim;
    for (int i = 0; i < dim; ++i) {
      const double ref = (x[r * ld + i] - mean) / std::sqrt(var + 1e-5) * w[i] + b[i];
      ASSERT_NEAR(y[r * dim + i], ref, 2e-5 * (1 + std::abs(ref)));
    }
  }
}

TEST(Kernels, GeluIsTheExactErfForm) {
  std::vector<float> x;
  for (float v = -10.0f; v <= 10.0f; v += 0.01f) x.push_back(v);
  const auto in = x;
  gelu_erf(x.data(), static_cast<int>(x.size()));
  double worst = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double z = in[i];
    const double ref = 0.5 * z * (1.0 + std::erf(z / std::numbers::sqrt2));
    worst = std::max(worst, std::abs(x[i] - ref));
  }
  EXPECT_LT(worst, 1e-6);
  // and it is not the tanh approximation, which is off by up to ~5e-4
  double tanh_gap = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double z = in[i];
    const double t = 0.5 * z * (1 + std::tanh(std::sqrt(2 / std::numbers::pi) * (z + 0.044715 * z * z * z)));
    tanh_gap = std::max(tanh_gap, std::abs(x[i] - t));
  }
  EXPECT_GT(tanh_gap, 2e-4);
}

TEST(Kernels, SoftmaxMatchesNaiveAndSurvivesLargeLogits) {
  const int rows = 5, cols = 201;
  auto x = random_normal(static_cast<std::size_t>(rows) * cols, 4, 10.0f);
  x[3] = 1000.0f;  // exp would overflow without the max subtraction
  const auto in = x;
  softmax_rows(rows, cols, x.data(), cols);
  for (int r = 0; r < rows; ++r) {
    double mx = -1e30, sum = 0;
    for (int i = 0; i < cols; ++i) mx = std::max<double>(mx, in[r * cols + i]);
    for (int i = 0; i < cols; ++i) sum += std::exp(in[r * cols + i] - mx);
    for (int i = 0; i < cols; ++i) ASSERT_NEAR(x[r * cols + i], std::exp(in[r * cols + i] - mx) / sum, 1e-6);
  }
  EXPECT_NEAR(x[3], 1.0f, 1e-6);
}

TEST(Kernels, RopePeriodsMatchTheSpecTable) {
  // dinov3-vits16.md §5: fp32 100^(k/16) and the bf16-rounded column
  const double exact[16] = {1.0,          1.3335214853, 1.7782794237, 2.3713736534, 3.1622776985, 4.2169651985,
                            5.6234130859, 7.4989418983, 10.0,         13.3352146149, 17.7827949524, 23.7137374878,
                            31.6227760315, 42.1696510315, 56.2341308594, 74.9894180298};
  const double bf16[16] = {1.0,  1.3359375, 1.78125, 2.375,  3.15625, 4.21875, 5.625,  7.5,
                           10.0, 13.3125,   17.75,   23.75, 31.625,  42.25,   56.25,  75.0};
  const auto p = rope_periods(64, 100.0f, false), q = rope_periods(64, 100.0f, true);
  ASSERT_EQ(p.size(), 16u);
  for (int k = 0; k < 16; ++k) {
    EXPECT_NEAR(p[k], exact[k], 1e-6 * exact[k]) << k;
    EXPECT_EQ(q[k], static_cast<float>(bf16[k])) << k;
  }
}

TEST(Kernels, RopeTablesUseCentredCoordinatesYThenX) {
  const int gh = 14, gw = 3, hd = 64;
  const auto periods = rope_periods(hd, 100.0f, false);
  std::vector<float> s(gh * gw * hd), c(gh * gw * hd);
  rope_tables(gh, gw, periods, hd, s.data(), c.data());
  // patch (i=13, j=0): cy = 2·(13.5/14) − 1 = 0.928571, cx = 2·(0.5/3) − 1 = −2/3
  const int p = 13 * gw + 0;
  const double cy = 0.9285714285714286, cx = -2.0 / 3.0;
  for (int k = 0; k < 16; ++k) {
    const double ay = 2 * std::numbers::pi * cy / periods[k], ax = 2 * std::numbers::pi * cx / periods[k];
    for (int rep = 0; rep < 2; ++rep) {
      EXPECT_NEAR(s[p * hd + rep * 32 + k], std::sin(ay), 2e-6);
      EXPECT_NEAR(c[p * hd + rep * 32 + k], std::cos(ay), 2e-6);
      EXPECT_NEAR(s[p * hd + rep * 32 + 16 + k], std::sin(ax), 2e-6);
      EXPECT_NEAR(c[p * hd + rep * 32 + 16 + k], std::cos(ax), 2e-6);
    }
  }
  // the coordinates of a 14-grid: ±0.928571 … ±0.071429 (spec §5)
  s.resize(14 * 14 * hd);
  c.resize(14 * 14 * hd);
  rope_tables(14, 14, periods, hd, s.data(), c.data());
  EXPECT_NEAR(std::asin(s[(6 * 14) * hd + 0]) / (2 * std::numbers::pi), -1.0 / 14, 1e-6);
}

TEST(Kernels, RopeApplyRotatesHalves) {
  const int hd = 8, rows = 3, ld = 10;
  auto v = random_normal(rows * ld, 5);
  const auto in = v;
  auto s = random_normal(rows * hd, 6), c = random_normal(rows * hd, 7);
  rope_apply(rows, hd, v.data(), ld, s.data(), c.data());
  for (int r = 0; r < rows; ++r)
    for (int d = 0; d < hd; ++d) {
      // v·cos + rotate_half(v)·sin, rotate_half(v) = (−v[h:], v[:h])
      const float rot = d < hd / 2 ? -in[r * ld + d + hd / 2] : in[r * ld + d - hd / 2];
      EXPECT_NEAR(v[r * ld + d], in[r * ld + d] * c[r * hd + d] + rot * s[r * hd + d], 1e-6);
    }
  EXPECT_EQ(v[hd], in[hd]);  // beyond the head: untouched
}

TEST(Kernels, AttentionHeadMatchesNaive) {
  const int n = 37, hd = 16, ld = 3 * 48;
  const auto qkv = random_normal(static_cast<std::size_t>(n) * ld, 8);
  const float* q = qkv.data();
  const float* k = qkv.data() + 48;
  const float* v = qkv.data() + 96;
  std::vector<float> out(n * hd), scores(n * n);
  GemmScratch g;
  g.reserve(n, n, hd);
  g.reserve(n, hd, n);
  attention_head(n, hd, q, k, v, ld, 0.25f, out.data(), hd, scores.data(), g);
  for (int i = 0; i < n; ++i) {
    std::vector<double> w(n);
    double mx = -1e30, sum = 0;
    for (int j = 0; j < n; ++j) {
      double d = 0;
      for (int t = 0; t < hd; ++t) d += q[i * ld + t] * k[j * ld + t];
      w[j] = d * 0.25;
      mx = std::max(mx, w[j]);
    }
    for (auto& x : w) sum += x = std::exp(x - mx);
    for (int t = 0; t < hd; ++t) {
      double o = 0;
      for (int j = 0; j < n; ++j) o += w[j] / sum * v[j * ld + t];
      ASSERT_NEAR(out[i * hd + t], o, 1e-5);
    }
  }
}

// The world model's heads: query tiles with remainders, ragged key tiles, vector and scalar head
// widths, both layouts (few keys per query: keys transposed; many: queries transposed, column
// softmax), and scores so peaked (scale ×40) that the exp underflows for most keys; compared with a
// double-precision loop.
TEST(Kernels, AttentionFusedMatchesNaive) {
  for (const auto& [nq, nk, hd, peaked] :
       {std::array{49, 196, 16, 0}, std::array{8, 8, 32, 0}, std::array{5, 37, 64, 0}, std::array{3, 1, 16, 0},
        std::array{7, 50, 12, 0}, std::array{49, 196, 128, 0}, std::array{49, 196, 32, 1}, std::array{17, 20, 32, 1},
        std::array{1, 3, 32, 0}}) {
    SCOPED_TRACE(testing::Message() << "nq " << nq << " nk " << nk << " hd " << hd << " peaked " << peaked);
    const int ldq = hd + 3, ldk = 2 * hd, ldv = hd + 1, ldo = hd + 5;
    const auto q = random_normal(static_cast<std::size_t>(nq) * ldq, 21);
    const auto k = random_normal(static_cast<std::size_t>(nk) * ldk, 22);
    const auto v = random_normal(static_cast<std::size_t>(nk) * ldv, 23);
    std::vector<float> out(static_cast<std::size_t>(nq) * ldo, -7.0f), scratch(attention_fused_scratch(nq, nk, hd));
    const float scale = (peaked ? 40.0f : 1.0f) / std::sqrt(static_cast<float>(hd));
    attention_fused(nq, nk, hd, q.data(), ldq, k.data(), ldk, v.data(), ldv, scale, out.data(), ldo, scratch.data());
    for (int i = 0; i < nq; ++i) {
      std::vector<double> w(nk);
      double mx = -1e30, sum = 0;
      for (int j = 0; j < nk; ++j) {
        double d = 0;
        for (int t = 0; t < hd; ++t) d += static_cast<double>(q[i * ldq + t]) * k[j * ldk + t];
        w[j] = d * scale;
        mx = std::max(mx, w[j]);
      }
      for (auto& x : w) sum += x = std::exp(x - mx);
      for (int t = 0; t < hd; ++t) {
        double o = 0;
        for (int j = 0; j < nk; ++j) o += w[j] / sum * v[j * ldv + t];
        EXPECT_NEAR(out[i * ldo + t], o, 2e-5) << i << "," << t;
      }
      for (int t = hd; t < ldo; ++t) EXPECT_EQ(out[i * ldo + t], -7.0f);  // beyond the head: untouched
    }
  }
}

}  // namespace
}  // namespace relnwm::engine
