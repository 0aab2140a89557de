// Tests that WorldModelRollout::observe and ::rollout allocate nothing (alloc_counter.cpp counts).
#include <gtest/gtest.h>

#include "engine/world_model_rollout.hpp"
#include "tests/engine/alloc_counter.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

TEST(WorldModelRolloutAlloc, ObserveAndRolloutAllocateNothing) {
  for (auto block : {HistoryBlock::cross_attention, HistoryBlock::cnn}) {
    WorldModelConfig c;  // the default sizes (M = 49), fewer blocks for speed
    c.depth = 1;
    c.history_block = block;
    const WorldModel model(c, init_world_model_weights(c, 1, false));
    const std::size_t n = static_cast<std::size_t>(c.state_tokens()) * c.state_dim;
    const auto history = test::random_normal(c.history * n, 2), goal = test::random_normal(n, 3);
    const auto actions = test::random_normal(10 * 8 * 3, 4, 0.5f);
    std::vector<float> energies(10 * 8);
    WorldModelRollout r(model, {.max_candidates = 10, .horizon = 8, .chunk = 4, .threads = 2});
    r.observe(history);
    r.rollout(actions, 10, 8, goal, energies);  // warm-up: OpenMP creates its thread team once
    EXPECT_EQ(test::allocations_during([&] { r.observe(history); }), 0);
    EXPECT_EQ(test::allocations_during([&] { r.rollout(actions, 10, 8, goal, energies); }), 0);
    EXPECT_EQ(test::allocations_during([&] { r.rollout(actions, 10, 8, goal, energies, false); }), 0);
    EXPECT_EQ(test::allocations_during([&] { r.rollout(std::span(actions).first(3 * 5 * 3), 3, 5, {}, {}); }), 0);
  }
}

}  // namespace
}  // namespace relnwm::engine
