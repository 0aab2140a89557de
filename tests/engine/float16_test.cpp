// Tests for engine/float16.cpp (and the inline BF16 conversions in engine/float16.hpp)
#include "engine/float16.hpp"

#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>

namespace relnwm::engine {
namespace {

// The F16 value of `h` from the IEEE 754 definition, in double (exact).
double reference_f16_value(std::uint16_t h) {
  const int exponent = (h >> 10) & 0x1f;
  const int mantissa = h & 0x3ff;
  const double sign = (h & 0x8000) ? -1.0 : 1.0;
  if (exponent == 0x1f) return mantissa ? std::numeric_limits<double>::quiet_NaN() : sign * INFINITY;
  if (exponent == 0) return sign * std::ldexp(mantissa, -24);
  return sign * std::ldexp(1024 + mantissa, exponent - 25);
}

// float -> F16 bits by scaling to an integer significand and rounding with nearbyint (the
// default rounding mode is to nearest, ties to even).
std::uint16_t reference_f32_to_f16(float f) {
  const std::uint16_t sign = std::signbit(f) ? 0x8000 : 0;
  const double a = std::fabs(static_cast<double>(f));
  if (a < std::ldexp(1.0, -14)) return static_cast<std::uint16_t>(sign | static_cast<int>(std::nearbyint(std::ldexp(a, 24))));
  int ex = 0;
  std::frexp(a, &ex);  // a = fr * 2^ex, fr in [0.5, 1)
  const int e = ex - 1;
  if (e > 15) return sign | 0x7c00;
  const double q = std::nearbyint(std::ldexp(a, 10 - e));  // in [1024, 2048]
  const int bits = ((e + 15) << 10) + static_cast<int>(q) - 1024;  // q == 2048 carries into the exponent
  return static_cast<std::uint16_t>(sign | std::min(bits, 0x7c00));
}

bool is_f16_nan(std::uint16_t h) { return (h & 0x7c00) == 0x7c00 && (h & 0x3ff) != 0; }
bool is_bf16_nan(std::uint16_t h) { return (h & 0x7f80) == 0x7f80 && (h & 0x7f) != 0; }

TEST(Float16, ToF32IsExactForAllInputs) {
  for (std::uint32_t i = 0; i < 0x10000; ++i) {
    const auto h = static_cast<std::uint16_t>(i);
    const float f = f16_to_f32(h);
    const double want = reference_f16_value(h);
    if (std::isnan(want)) {
      EXPECT_TRUE(std::isnan(f)) << std::hex << i;
    } else {
      EXPECT_EQ(static_cast<double>(f), want) << std::hex << i;
      EXPECT_EQ(std::signbit(f), (i & 0x8000) != 0) << std::hex << i;  // -0 included
    }
  }
}

TEST(Float16, RoundTripsEveryNonNanValue) {
  for (std::uint32_t i = 0; i < 0x10000; ++i) {
    const auto h = static_cast<std::uint16_t>(i);
    if (is_f16_nan(h)) {
      EXPECT_TRUE(is_f16_nan(f32_to_f16(f16_to_f32(h)))) << std::hex << i;
    } else {
      EXPECT_EQ(f32_to_f16(f16_to_f32(h)), h) << std::hex << i;
    }
  }
}

// Every tie between neighbouring F16 values rounds to the even one, and the floats just beside
// the tie round to the nearer neighbour. Covers subnormals, the normal boundary and overflow.
TEST(Float16, RoundsToNearestEvenAtEveryMidpoint) {
  for (std::uint16_t h = 0; h < 0x7c00; ++h) {
    const double lo = reference_f16_value(h);
    const double hi = h + 1 == 0x7c00 ? 65536.0 : reference_f16_value(static_cast<std::uint16_t>(h + 1));
    const auto mid = static_cast<float>((lo + hi) / 2);  // one more bit than F16: exact in float
    ASSERT_EQ(static_cast<double>(mid), (lo + hi) / 2);
    const auto even = static_cast<std::uint16_t>((h & 1) ? h + 1 : h);
    EXPECT_EQ(f32_to_f16(mid), even) << std::hex << h;
    EXPECT_EQ(f32_to_f16(-mid), even | 0x8000) << std::hex << h;
    EXPECT_EQ(f32_to_f16(std::nextafter(mid, 0.0f)), h) << std::hex << h;
    EXPECT_EQ(f32_to_f16(std::nextafter(mid, INFINITY)), h + 1) << std::hex << h;
  }
}

TEST(Float16, MatchesReferenceOnAStrideOfAllFloats) {
  for (std::uint64_t u = 0; u < 0x100000000ull; u += 251) {
    const auto f = std::bit_cast<float>(static_cast<std::uint32_t>(u));
    if (std::isnan(f)) continue;
    ASSERT_EQ(f32_to_f16(f), reference_f32_to_f16(f)) << std::hex << u;
  }
}

TEST(Float16, HandPickedValues) {
  EXPECT_EQ(f32_to_f16(0.0f), 0x0000);
  EXPECT_EQ(f32_to_f16(-0.0f), 0x8000);
  EXPECT_EQ(f32_to_f16(1.0f), 0x3c00);
  EXPECT_EQ(f32_to_f16(-2.0f), 0xc000);
  EXPECT_EQ(f32_to_f16(0.1f), 0x2e66);  // 0.0999755859375
  EXPECT_EQ(f32_to_f16(65504.0f), 0x7bff);
  EXPECT_EQ(f32_to_f16(65519.99f), 0x7bff);
  EXPECT_EQ(f32_to_f16(65520.0f), 0x7c00);  // tie with the odd 65504 rounds up to infinity
  EXPECT_EQ(f32_to_f16(1e10f), 0x7c00);
  EXPECT_EQ(f32_to_f16(-1e10f), 0xfc00);
  EXPECT_EQ(f32_to_f16(INFINITY), 0x7c00);
  EXPECT_EQ(f32_to_f16(-INFINITY), 0xfc00);
  EXPECT_EQ(f32_to_f16(std::ldexp(1.0f, -24)), 0x0001);   // smallest subnormal
  EXPECT_EQ(f32_to_f16(std::ldexp(1.0f, -25)), 0x0000);   // tie with 0 rounds to even 0
  EXPECT_EQ(f32_to_f16(std::ldexp(1.5f, -25)), 0x0001);
  EXPECT_EQ(f32_to_f16(std::ldexp(1.0f, -14)), 0x0400);   // smallest normal
  EXPECT_EQ(f32_to_f16(std::ldexp(1023.5f, -24)), 0x0400);  // rounds up out of the subnormals
  EXPECT_EQ(f32_to_f16(std::numeric_limits<float>::denorm_min()), 0x0000);
  EXPECT_EQ(f32_to_f16(1.0f + std::ldexp(1.0f, -11)), 0x3c00);  // tie, 1.0 is even
  EXPECT_EQ(f32_to_f16(1.0f + 3 * std::ldexp(1.0f, -11)), 0x3c02);  // tie, rounds up to even
  EXPECT_EQ(f16_to_f32(0x7bff), 65504.0f);
  EXPECT_EQ(f16_to_f32(0x0001), std::ldexp(1.0f, -24));
  EXPECT_EQ(f16_to_f32(0x03ff), std::ldexp(1023.0f, -24));
  EXPECT_EQ(f16_to_f32(0xfc00), -INFINITY);
}

TEST(Float16, NanStaysNan) {
  EXPECT_TRUE(is_f16_nan(f32_to_f16(std::numeric_limits<float>::quiet_NaN())));
  EXPECT_TRUE(is_f16_nan(f32_to_f16(-std::numeric_limits<float>::quiet_NaN())));
  // Payload bits only below those F16 keeps: truncating would give infinity.
  EXPECT_TRUE(is_f16_nan(f32_to_f16(std::bit_cast<float>(0x7f800001u))));
  EXPECT_TRUE(is_f16_nan(f32_to_f16(std::bit_cast<float>(0xff800fffu))));
  EXPECT_TRUE(std::isnan(f16_to_f32(0x7e00)));
  EXPECT_TRUE(std::isnan(f16_to_f32(0x7c01)));
}

TEST(BFloat16, ToF32IsExactForAllInputs) {
  for (std::uint32_t i = 0; i < 0x10000; ++i) {
    const auto h = static_cast<std::uint16_t>(i);
    const int exponent = (i >> 7) & 0xff;
    const int mantissa = i & 0x7f;
    const double sign = (i & 0x8000) ? -1.0 : 1.0;
    const float f = bf16_to_f32(h);
    if (exponent == 0xff) {
      EXPECT_EQ(std::isnan(f), mantissa != 0) << std::hex << i;
      if (mantissa == 0) {
        EXPECT_EQ(static_cast<double>(f), sign * INFINITY);
      }
    } else if (exponent == 0) {
      EXPECT_EQ(static_cast<double>(f), sign * std::ldexp(mantissa, -133)) << std::hex << i;
    } else {
      EXPECT_EQ(static_cast<double>(f), sign * std::ldexp(128 + mantissa, exponent - 134)) << std::hex << i;
    }
  }
}

TEST(BFloat16, RoundTripsAndRoundsToNearestEven) {
  for (std::uint32_t i = 0; i < 0x10000; ++i) {
    const auto h = static_cast<std::uint16_t>(i);
    if (is_bf16_nan(h)) {
      EXPECT_TRUE(is_bf16_nan(f32_to_bf16(bf16_to_f32(h)))) << std::hex << i;
      continue;
    }
    EXPECT_EQ(f32_to_bf16(bf16_to_f32(h)), h) << std::hex << i;
    if ((h & 0x7fff) >= 0x7f80) continue;  // no neighbour above infinity
    // The float halfway to the next BF16 up (away from zero) has low half 0x8000.
    const std::uint32_t mid = (static_cast<std::uint32_t>(h) << 16) | 0x8000u;
    const auto even = static_cast<std::uint16_t>((h & 1) ? h + 1 : h);
    EXPECT_EQ(f32_to_bf16(std::bit_cast<float>(mid)), even) << std::hex << i;
    EXPECT_EQ(f32_to_bf16(std::bit_cast<float>(mid - 1)), h) << std::hex << i;
    EXPECT_EQ(f32_to_bf16(std::bit_cast<float>(mid + 1)), h + 1) << std::hex << i;
  }
}

TEST(BFloat16, HandPickedValues) {
  EXPECT_EQ(f32_to_bf16(1.0f), 0x3f80);
  EXPECT_EQ(f32_to_bf16(-0.0f), 0x8000);
  EXPECT_EQ(f32_to_bf16(std::numeric_limits<float>::max()), 0x7f80);  // above the last tie
  EXPECT_EQ(f32_to_bf16(INFINITY), 0x7f80);
  EXPECT_TRUE(is_bf16_nan(f32_to_bf16(std::numeric_limits<float>::quiet_NaN())));
  EXPECT_TRUE(is_bf16_nan(f32_to_bf16(std::bit_cast<float>(0x7f800001u))));
  EXPECT_EQ(round_to_bf16(1.0f + std::ldexp(1.0f, -8)), 1.0f);                // tie to even
  EXPECT_EQ(round_to_bf16(1.0f + 3 * std::ldexp(1.0f, -8)), 1.0f + std::ldexp(1.0f, -6));
  EXPECT_EQ(round_to_bf16(3.14159265f), 3.140625f);
}

}  // namespace
}  // namespace relnwm::engine
