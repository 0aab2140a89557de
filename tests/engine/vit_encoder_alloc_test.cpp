// Tests that VitEncoder::forward allocates nothing (allocations counted by alloc_counter.cpp).
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <functional>

#include "engine/vit_encoder.hpp"
#include "tests/engine/alloc_counter.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::allocations_during;

TEST(VitEncoderAlloc, TheCounterSeesAllocations) {
  // guards against a counter that cannot fail
  static void* volatile sink;
  EXPECT_GE(allocations_during([] { sink = std::malloc(1000); }), 1);
  std::free(sink);
}

TEST(VitEncoderAlloc, ForwardAllocatesNothing) {
  VitConfig c;
  c.depth = 2;  // the full width, fewer blocks: the same code path, faster
  const VitEncoder enc(c, init_vit_weights(c, 1));
  for (int threads : {1, 2}) {
    VitWorkspace ws(enc, {.max_batch = 2, .max_height = 224, .max_width = 224, .threads = threads});
    const auto px = test::random_normal(2 * 3 * 224 * 224, 2);
    const std::span<const float> one(px.data(), 3 * 224 * 224);
    enc.forward(px, 2, 224, 224, ws);  // warm-up: OpenMP creates its thread team once
    enc.forward(one, 1, 224, 224, ws);
    EXPECT_EQ(allocations_during([&] { enc.forward(px, 2, 224, 224, ws); }), 0) << threads << " threads, batch 2";
    EXPECT_EQ(allocations_during([&] { enc.forward(one, 1, 224, 224, ws); }), 0) << threads << " threads, batch 1";
    // a smaller, non-square image on the same workspace
    const std::span<const float> wide(px.data(), 3 * 112 * 160);
    enc.forward(wide, 1, 112, 160, ws);
    EXPECT_EQ(allocations_during([&] { enc.forward(wide, 1, 112, 160, ws); }), 0) << threads << " threads, 112x160";
  }
}

}  // namespace
}  // namespace relnwm::engine
