// Tests for engine/rng.hpp
#include "engine/rng.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "engine/vit_encoder.hpp"

namespace relnwm::engine {
namespace {

// The golden values below come from an independent Python implementation of the same generator
// (xoshiro256** seeded by SplitMix64, floats through numpy.float32): equal bits on every platform.
TEST(Rng, MatchesTheIndependentImplementation) {
  Rng r(0);
  EXPECT_EQ(r.next_u64(), 0x99ec5f36cb75f2b4ull);
  EXPECT_EQ(r.next_u64(), 0xbf6e1f784956452aull);
  EXPECT_EQ(r.next_u64(), 0x1a5f849d4933e6e0ull);
  Rng u(12345, 7);
  EXPECT_EQ(u.uniform(), 0.09614664316177368f);
  EXPECT_EQ(u.uniform(), 0.2516145706176758f);
  Rng n(12345, 7);
  EXPECT_EQ(n.normal(), -1.1600937843322754f);
  EXPECT_EQ(n.normal(), 0.0638313964009285f);
  EXPECT_EQ(n.normal(), 0.14926756918430328f);
  EXPECT_EQ(Rng::stream_of("patch_w"), 0x510e62a6259bd8cfull);
}

TEST(Rng, NormalHasUnitMomentsAndBoundedTails) {
  Rng r(3);
  double sum = 0, sq = 0, mx = 0;
  const int n = 200000;
  for (int i = 0; i < n; ++i) {
    const double x = r.normal();
    sum += x;
    sq += x * x;
    mx = std::max(mx, std::abs(x));
  }
  EXPECT_NEAR(sum / n, 0.0, 0.01);
  EXPECT_NEAR(sq / n, 1.0, 0.01);
  EXPECT_LE(mx, 2 * std::sqrt(3.0));
}

TEST(Rng, StreamsAreIndependent) {
  Rng a(1, 1), b(1, 2);
  EXPECT_NE(a.next_u64(), b.next_u64());
}

TEST(Rng, EncoderInitIsReproducibleBitForBit) {
  // the first values of two tensors of `relnwm encoder init --seed 0`, from the Python implementation
  const auto w = init_vit_weights(VitConfig{}, 0);
  EXPECT_EQ(w.patch_w[0], -0.018766000866889954f);
  EXPECT_EQ(w.patch_w[1], 0.038249462842941284f);
  EXPECT_EQ(w.patch_w[2], 0.015812192112207413f);
  EXPECT_EQ(w.blocks[0].norm1_w[0], 1.007630467414856f);
  EXPECT_EQ(w.blocks[0].norm1_w[2], 1.128902792930603f);
  EXPECT_NE(init_vit_weights(VitConfig{}, 1).patch_w[0], w.patch_w[0]);
}

}  // namespace
}  // namespace relnwm::engine
