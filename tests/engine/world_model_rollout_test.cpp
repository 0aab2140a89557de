// Tests for engine/world_model_rollout.cpp: batched, cached rollouts equal the naive ones.
#include "engine/world_model_rollout.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <utility>

#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

WorldModelConfig small_config(ActionFusion fusion, HistoryBlock block) {
  WorldModelConfig c;
  c.history = 3;
  c.grid = 6;
  c.state_pool = 2;  // M = 9
  c.state_dim = 24;
  c.dim = 32;
  c.tokens = 4;
  c.depth = 2;
  c.heads = 4;
  c.mlp_ratio = 2;
  c.frequencies = 6;
  c.action_dim = 24;
  c.tl_hidden = 16;
  c.action_fusion = fusion;
  c.history_block = block;
  return c;
}

double relative_error(std::span<const float> got, std::span<const float> ref) {
  double worst = 0, scale = 0;
  for (std::size_t i = 0; i < ref.size(); ++i) {
    worst = std::max(worst, static_cast<double>(std::abs(got[i] - ref[i])));
    scale = std::max(scale, static_cast<double>(std::abs(ref[i])));
  }
  return worst / scale;
}

double energy(std::span<const float> s, std::span<const float> g, int m, int ds) {
  double sum = 0;
  for (int i = 0; i < m; ++i) {
    double dot = 0, a = 0, b = 0;
    for (int j = 0; j < ds; ++j) {
      dot += s[i * ds + j] * g[i * ds + j];
      a += s[i * ds + j] * s[i * ds + j];
      b += g[i * ds + j] * g[i * ds + j];
    }
    sum += dot / std::sqrt(a * b);
  }
  return 1.0 - sum / m;
}

struct Variant {
  ActionFusion fusion;
  HistoryBlock block;
};

class RolloutVariants : public ::testing::TestWithParam<Variant> {};

TEST_P(RolloutVariants, CachedEqualsNaive) {
  const auto c = small_config(GetParam().fusion, GetParam().block);
  const WorldModel model(c, init_world_model_weights(c, 3, /*zero_init_as_spec=*/false));
  const int m = c.state_tokens(), ds = c.state_dim, b_count = 5;
  const auto history = test::random_normal(static_cast<std::size_t>(c.history) * m * ds, 4);
  const auto goal = test::random_normal(static_cast<std::size_t>(m) * ds, 5);
  // chunks of at most 2 candidates, one chunk per thread at a time: the last chunk is ragged
  WorldModelRollout r(model, {.max_candidates = b_count, .horizon = 8, .chunk = 2, .threads = 2});
  r.observe(history);
  // 8 > T: the ring of predicted frames wraps; without every_step the states in between are never
  // formed and only the last step's energy is written
  for (const auto& [horizon, every_step] : {std::pair{1, true}, {3, true}, {8, true}, {1, false}, {8, false}}) {
    SCOPED_TRACE(testing::Message() << "horizon " << horizon << ", every_step " << every_step);
    auto actions = test::random_normal(static_cast<std::size_t>(b_count) * horizon * 3, 6 + horizon, 0.6f);
    std::vector<float> energies(static_cast<std::size_t>(b_count) * horizon, -1.0f);
    r.rollout(actions, b_count, horizon, goal, energies, every_step);
    for (int b = 0; b < b_count; ++b) {
      const auto naive = model.rollout_naive(
          history, std::span<const float>(actions).subspan(static_cast<std::size_t>(b) * horizon * 3, horizon * 3));
      const std::span<const float> last(naive.data() + static_cast<std::size_t>(horizon - 1) * m * ds,
                                        static_cast<std::size_t>(m) * ds);
      EXPECT_LT(relative_error(r.final_state(b), last), 1e-5) << "candidate " << b << ", horizon " << horizon;
      for (int k = 0; k < horizon; ++k) {
        const std::span<const float> sk(naive.data() + static_cast<std::size_t>(k) * m * ds, static_cast<std::size_t>(m) * ds);
        const float got = energies[static_cast<std::size_t>(b) * horizon + k];
        if (every_step || k + 1 == horizon)
          EXPECT_NEAR(got, energy(sk, goal, m, ds), 1e-5) << "candidate " << b << ", step " << k;
        else
          EXPECT_EQ(got, -1.0f) << "candidate " << b << ", step " << k;
      }
    }
  }
}

// bf16 / fp16 products: the same rollouts within their rounding (checked, not equal), energies close.
void expect_reduced_close_to_naive(const Variant& v, Precision precision) {
  if (!PackedLinear::supported(precision)) GTEST_SKIP() << PackedLinear::unsupported_reason(precision);
  const auto c = small_config(v.fusion, v.block);
  const WorldModel model(c, init_world_model_weights(c, 3, /*zero_init_as_spec=*/false));
  const int m = c.state_tokens(), ds = c.state_dim, b_count = 3, horizon = 8;
  const auto history = test::random_normal(static_cast<std::size_t>(c.history) * m * ds, 4);
  const auto goal = test::random_normal(static_cast<std::size_t>(m) * ds, 5);
  WorldModelRollout r(model, {.max_candidates = b_count, .horizon = horizon, .chunk = 2, .threads = 2, .precision = precision});
  r.observe(history);
  const auto actions = test::random_normal(static_cast<std::size_t>(b_count) * horizon * 3, 14, 0.6f);
  std::vector<float> energies(static_cast<std::size_t>(b_count) * horizon);
  r.rollout(actions, b_count, horizon, goal, energies);
  for (int b = 0; b < b_count; ++b) {
    const auto naive = model.rollout_naive(
        history, std::span<const float>(actions).subspan(static_cast<std::size_t>(b) * horizon * 3, horizon * 3));
    const std::span<const float> last(naive.data() + static_cast<std::size_t>(horizon - 1) * m * ds,
                                      static_cast<std::size_t>(m) * ds);
    const double err = relative_error(r.final_state(b), last);
    EXPECT_LT(err, 3e-2) << "candidate " << b;
    EXPECT_GT(err, 0.0) << "candidate " << b;  // really reduced
    EXPECT_NEAR(energies[static_cast<std::size_t>(b) * horizon + horizon - 1], energy(last, goal, m, ds), 1e-2);
  }
}

TEST_P(RolloutVariants, Bf16StaysCloseToNaive) { expect_reduced_close_to_naive(GetParam(), Precision::bf16); }
TEST_P(RolloutVariants, Fp16StaysCloseToNaive) { expect_reduced_close_to_naive(GetParam(), Precision::fp16); }

INSTANTIATE_TEST_SUITE_P(Switches, RolloutVariants,
                         ::testing::Values(Variant{ActionFusion::film, HistoryBlock::cross_attention},
                                           Variant{ActionFusion::concat, HistoryBlock::cross_attention},
                                           Variant{ActionFusion::film, HistoryBlock::cnn},
                                           Variant{ActionFusion::concat, HistoryBlock::cnn}));

TEST(WorldModelRollout, CandidatesAreIndependentAndObserveResets) {
  const auto c = small_config(ActionFusion::film, HistoryBlock::cross_attention);
  const WorldModel model(c, init_world_model_weights(c, 7, false));
  const int n = c.state_tokens() * c.state_dim;
  const auto h1 = test::random_normal(static_cast<std::size_t>(c.history) * n, 8);
  const auto h2 = test::random_normal(static_cast<std::size_t>(c.history) * n, 9);
  WorldModelRollout r(model, {.max_candidates = 3, .horizon = 4});
  r.observe(h1);
  const auto actions = test::random_normal(3 * 4 * 3, 10);
  r.rollout(actions, 3, 4, {}, {});
  const std::vector<float> first(r.final_state(1).begin(), r.final_state(1).end());
  EXPECT_GT(test::max_abs_diff(r.final_state(0), r.final_state(1)), 1e-3);  // different actions, different futures
  r.observe(h2);
  r.rollout(actions, 3, 4, {}, {});
  EXPECT_GT(test::max_abs_diff(r.final_state(1), first), 1e-3);
  r.observe(h1);
  r.rollout(actions, 3, 4, {}, {});
  EXPECT_EQ(test::max_abs_diff(r.final_state(1), first), 0.0f);
}

// The planner's `last` energy (every_step = false) sums the head's outputs over the steps; a
// horizon-1 rollout has no sum of its own and must not pick up the previous rollout's.
TEST(WorldModelRollout, LastOnlyHorizonOneIgnoresAnEarlierLongerRollout) {
  const auto c = small_config(ActionFusion::film, HistoryBlock::cross_attention);
  const WorldModel model(c, init_world_model_weights(c, 15, false));
  const int m = c.state_tokens(), ds = c.state_dim, b_count = 3;
  const auto history = test::random_normal(static_cast<std::size_t>(c.history) * m * ds, 16);
  const auto goal = test::random_normal(static_cast<std::size_t>(m) * ds, 17);
  const RolloutOptions options{.max_candidates = b_count, .horizon = 8, .chunk = 2};
  WorldModelRollout used(model, options), fresh(model, options);
  used.observe(history);
  fresh.observe(history);
  const auto long_actions = test::random_normal(static_cast<std::size_t>(b_count) * 8 * 3, 18, 0.6f);
  std::vector<float> long_energies(static_cast<std::size_t>(b_count) * 8);
  used.rollout(long_actions, b_count, 8, goal, long_energies, /*every_step=*/false);

  const auto actions = test::random_normal(static_cast<std::size_t>(b_count) * 3, 19, 0.6f);
  std::vector<float> got(b_count), want(b_count);
  used.rollout(actions, b_count, 1, goal, got, /*every_step=*/false);
  fresh.rollout(actions, b_count, 1, goal, want, /*every_step=*/false);
  for (int b = 0; b < b_count; ++b) {
    const auto naive = model.rollout_naive(history, std::span<const float>(actions).subspan(static_cast<std::size_t>(b) * 3, 3));
    EXPECT_LT(relative_error(used.final_state(b), naive), 1e-5) << "candidate " << b;
    EXPECT_EQ(test::max_abs_diff(used.final_state(b), fresh.final_state(b)), 0.0f) << "candidate " << b;
    EXPECT_NEAR(got[b], energy(naive, goal, m, ds), 1e-5) << "candidate " << b;
    EXPECT_EQ(got[b], want[b]) << "candidate " << b;
  }
}

TEST(WorldModelRollout, BadCallsAreClearErrors) {
  const auto c = small_config(ActionFusion::film, HistoryBlock::cross_attention);
  const WorldModel model(c, init_world_model_weights(c, 11));
  WorldModelRollout r(model, {.max_candidates = 2, .horizon = 3});
  const auto actions = test::random_normal(2 * 3 * 3, 12);
  RELNWM_EXPECT_THROW_MESSAGE(r.rollout(actions, 2, 3, {}, {}), Error, "observe() the history first");
  RELNWM_EXPECT_THROW_MESSAGE(r.observe(std::vector<float>(5)), Error, "history holds 5 values");
  r.observe(test::random_normal(static_cast<std::size_t>(c.history) * c.state_tokens() * c.state_dim, 13));
  RELNWM_EXPECT_THROW_MESSAGE(r.rollout(actions, 3, 3, {}, {}), Error, "exceed the workspace");
  RELNWM_EXPECT_THROW_MESSAGE(r.rollout(actions, 2, 2, {}, {}), Error, "actions must be [B, H, 3]");
}

}  // namespace
}  // namespace relnwm::engine
