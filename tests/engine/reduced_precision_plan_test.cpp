// A bf16 or fp16 plan is accepted by what the planner does with it (issue 17): on fixed inputs — the
// shipped demo model and the features of four frames of a test-world walk and of the view 8 steps
// (1.3 m) further on (tests/fixtures/plan) — the reduced-precision rollouts must rank a fixed candidate set
// like fp32 (elites overlapping >= 10 of 12) and the whole CEM plan must end where fp32's does
// (end point within 5 cm, heading within 0.02 rad) for 13 of 16 planner seeds.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numeric>

#include "engine/cem_planner.hpp"
#include "engine/safetensors.hpp"
#include "engine/world_model_rollout.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

struct Inputs {
  WorldModelConfig config;
  WorldModelWeights weights;
  std::vector<float> history, goal;
};

Inputs demo_inputs() {
  auto [c, w] = read_world_model(SafetensorsFile::open(RELNWM_SOURCE_DIR "/config/demo/model.safetensors"));
  const auto f = SafetensorsFile::open(RELNWM_TEST_DATA_DIR "/plan/features.safetensors").read_f32("patches");
  const std::size_t state = static_cast<std::size_t>(c.state_tokens()) * c.state_dim;
  EXPECT_EQ(f.size(), (c.history + 1) * state) << "fixture: T + 1 frames of [M, Ds] for the demo model";
  return {c, w, {f.begin(), f.begin() + c.history * state}, {f.begin() + c.history * state, f.end()}};
}

std::vector<int> lowest(std::span<const float> e, int n) {
  std::vector<int> idx(e.size());
  std::iota(idx.begin(), idx.end(), 0);
  std::partial_sort(idx.begin(), idx.begin() + n, idx.end(), [&](int a, int b) { return e[a] < e[b]; });
  idx.resize(n);
  std::sort(idx.begin(), idx.end());
  return idx;
}

class ReducedPrecisionPlan : public ::testing::TestWithParam<Precision> {
 protected:
  void SetUp() override {
    if (!PackedLinear::supported(GetParam())) GTEST_SKIP() << PackedLinear::unsupported_reason(GetParam());
  }
};

TEST_P(ReducedPrecisionPlan, RanksAFixedCandidateSetLikeFp32) {
  const Inputs in = demo_inputs();
  const WorldModel model(in.config, in.weights);
  const PlannerConfig pc = fit_to_model({}, in.config);
  // the candidates of an fp32 plan's final iteration: the region CEM actually ranks
  WorldModelRollout fp32(model, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = 2});
  WorldModelRollout reduced(model, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = 2, .precision = GetParam()});
  fp32.observe(in.history), reduced.observe(in.history);
  CemPlanner planner(pc);
  const Plan plan = planner.plan([&](std::span<const float> a, int s, std::span<float> e) {
    fp32.rollout(a, s, pc.horizon, in.goal, e, pc.energy == EnergyMode::all);
  });
  std::vector<float> e32(static_cast<std::size_t>(pc.samples) * pc.horizon), e16(e32.size());
  fp32.rollout(plan.candidate_actions, pc.samples, pc.horizon, in.goal, e32);
  reduced.rollout(plan.candidate_actions, pc.samples, pc.horizon, in.goal, e16);
  std::vector<float> last32(pc.samples), last16(pc.samples);
  double worst = 0;
  for (int s = 0; s < pc.samples; ++s) {
    last32[s] = e32[static_cast<std::size_t>(s) * pc.horizon + pc.horizon - 1];
    last16[s] = e16[static_cast<std::size_t>(s) * pc.horizon + pc.horizon - 1];
    worst = std::max(worst, static_cast<double>(std::abs(last32[s] - last16[s])));
  }
  EXPECT_GT(worst, 0.0) << "really reduced";
  const auto a = lowest(last32, pc.elites), b = lowest(last16, pc.elites);
  std::vector<int> both;
  std::set_intersection(a.begin(), a.end(), b.begin(), b.end(), std::back_inserter(both));
  EXPECT_GE(static_cast<int>(both.size()), 10) << "elites shared of " << pc.elites << "; worst energy change " << worst;
}

// CEM keeps the single best sample, so where two candidates' energies nearly tie a rounding change
// can swap them, and the iterations that follow amplify the swap: on these inputs fp32 plans of
// different seeds end 0.82-1.32 m ahead at best energies 0.094-0.099 (the planner's own spread).
// Over seeds 0-15 bf16 picks the very same plan as fp32 for 13, two more end within 3 cm and 0.02 rad,
// and seed 13 ends 31 cm away at an fp32 energy 0.002 above fp32's choice — still better than fp32's
// own plans of four other seeds. Which seeds flip moves with any change of rounding, fp32's included
// (reordering the softmax's normalisation flipped seed 13 and mended seeds 0 and 5). So: 13 of the
// 16 seeds within 5 cm and 0.02 rad; every reduced choice, scored in fp32, no worse than the worst
// of fp32's own plans; and on average within 5e-4 of fp32's choice.
TEST_P(ReducedPrecisionPlan, EndsWhereTheFp32PlanEnds) {
  const Inputs in = demo_inputs();
  const WorldModel model(in.config, in.weights);
  PlannerConfig pc = fit_to_model({}, in.config);
  WorldModelRollout r32(model, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = 2});
  WorldModelRollout r16(model, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = 2, .precision = GetParam()});
  r32.observe(in.history), r16.observe(in.history);
  constexpr int kSeeds = 16;
  int close = 0;
  double worst_fp32 = 0, worst_reduced = 0, excess = 0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    pc.seed = seed;
    Plan plan[2];
    for (int bf = 0; bf < 2; ++bf) {
      WorldModelRollout& r = bf ? r16 : r32;
      CemPlanner planner(pc);
      plan[bf] = planner.plan([&](std::span<const float> a, int s, std::span<float> e) {
        r.rollout(a, s, pc.horizon, in.goal, e, pc.energy == EnergyMode::all);
      });
    }
    const Pose2 a = plan[0].best_trajectory.back(), b = plan[1].best_trajectory.back();
    EXPECT_GT(a.x, 0.5) << "seed " << seed << ": the goal is 1.3 m ahead; a plan that goes nowhere would pass trivially";
    const double dist = std::hypot(b.x - a.x, b.y - a.y), turn = std::abs(wrap_angle(b.theta - a.theta));
    close += dist <= 0.05 && turn <= 0.02;
    std::vector<float> e(pc.horizon);
    r32.rollout(plan[1].best_actions, 1, pc.horizon, in.goal, e);  // the reduced choice, scored in fp32
    worst_fp32 = std::max(worst_fp32, static_cast<double>(plan[0].best_energy));
    worst_reduced = std::max(worst_reduced, static_cast<double>(e.back()));
    excess += (e.back() - plan[0].best_energy) / kSeeds;
  }
  EXPECT_GE(close, 13) << "of " << kSeeds << " seeds, reduced-precision plans ending within 5 cm and 0.02 rad of fp32's";
  EXPECT_LE(worst_reduced, worst_fp32 + 1e-5)  // a batch of one rounds a little differently from 120
      << "a reduced choice, scored in fp32, is worse than every fp32 plan";
  EXPECT_LE(excess, 5e-4) << "mean energy of the reduced choices above fp32's (scored in fp32)";
}

INSTANTIATE_TEST_SUITE_P(Precisions, ReducedPrecisionPlan, ::testing::Values(Precision::bf16, Precision::fp16),
                         [](const auto& info) { return std::string(info.param == Precision::bf16 ? "bf16" : "fp16"); });

}  // namespace
}  // namespace relnwm::engine
