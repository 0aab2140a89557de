#include "engine/cem_planner.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <vector>

#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

// Spacing 0.25 m (RECON): per-step bounds x ∈ [0, 0.8], y ∈ [−0.3, 0.3], θ ∈ [−0.25, 0.25].
PlannerConfig test_config(Parameterization p = Parameterization::per_step) {
  PlannerConfig c;
  c.parameterization = p;
  c.metric_waypoint_spacing = 0.25;
  return c;
}

// A config that converges tightly on smooth analytic energies.
PlannerConfig converging_config(Parameterization p) {
  PlannerConfig c = test_config(p);
  c.samples = 500;
  c.elites = 50;
  c.iterations = 30;
  c.min_std = 1e-4;
  return c;
}

// energies[s, h] = Σ_{j ≤ h} ‖a[s, j] − target[j]‖²: the error so far, so the last step holds all of it.
EnergyFn quadratic_bowl(std::vector<float> target /*[H, 3]*/) {
  return [target](std::span<const float> a, int samples, std::span<float> e) {
    const int H = static_cast<int>(target.size() / 3);
    for (int s = 0; s < samples; ++s) {
      double sum = 0;
      for (int h = 0; h < H; ++h) {
        for (int d = 0; d < 3; ++d) {
          const double diff = a[(s * H + h) * 3 + d] - target[h * 3 + d];
          sum += diff * diff;
        }
        e[s * H + h] = static_cast<float>(sum);
      }
    }
  };
}

// Records every call's actions and last-step energies (the `last` mode's candidate energies).
struct Recorder {
  std::vector<std::vector<float>> actions, energies;
  EnergyFn wrap(EnergyFn inner) {
    return [this, inner](std::span<const float> a, int samples, std::span<float> e) {
      inner(a, samples, e);
      actions.emplace_back(a.begin(), a.end());
      const int H = static_cast<int>(e.size()) / samples;
      std::vector<float> last(samples);
      for (int s = 0; s < samples; ++s) last[s] = e[s * H + H - 1];
      energies.push_back(std::move(last));
    };
  }
};

std::vector<float> per_step_target(int H) {
  std::vector<float> t(H * 3);
  for (int h = 0; h < H; ++h) {
    t[h * 3 + 0] = 0.4f + 0.03f * h;
    t[h * 3 + 1] = 0.1f - 0.025f * h;
    t[h * 3 + 2] = 0.15f * std::sin(static_cast<float>(h));
  }
  return t;
}

TEST(PlannerConfig, LoadsValidatesAndRoundTrips) {
  const auto c = config::from_json<PlannerConfig>(
      config::parse(R"({"samples": 64, "parameterization": "constant", "energy": "all", "seed": 7})", "t"), "planner");
  EXPECT_EQ(c.samples, 64);
  EXPECT_EQ(c.parameterization, Parameterization::constant);
  EXPECT_EQ(c.energy, EnergyMode::all);
  EXPECT_EQ(c.seed, 7u);
  const auto back = config::from_json<PlannerConfig>(config::to_json(c), "planner");
  EXPECT_EQ(config::to_json(back), config::to_json(c));
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<PlannerConfig>(config::parse(R"({"sample": 1})", "t"), "planner"),
                              Error, "planner.sample: unknown key");
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<PlannerConfig>(config::parse(R"({"elites": 500})", "t"), "planner"),
                              Error, "planner: elites");
  RELNWM_EXPECT_THROW_MESSAGE(
      config::from_json<PlannerConfig>(config::parse(R"({"init_std": [0.1, 0.1]})", "t"), "planner"), Error,
      "init_std");
  RELNWM_EXPECT_THROW_MESSAGE(
      config::from_json<PlannerConfig>(config::parse(R"({"metric_waypoint_spacing": 0})", "t"), "planner"), Error,
      "metric_waypoint_spacing");
  RELNWM_EXPECT_THROW_MESSAGE(
      config::from_json<PlannerConfig>(config::parse(R"({"max_yaw_rate_rps": 20})", "t"), "planner"), Error,
      "max_yaw_rate_rps");
  RELNWM_EXPECT_THROW_MESSAGE(
      config::from_json<PlannerConfig>(config::parse(R"({"energy": "first"})", "t"), "planner"), Error,
      "unknown value 'first'");
}

TEST(CemPlanner, BoundsComeFromTheRobotLimitsInNormalisedUnits) {
  PlannerConfig c;
  c.metric_waypoint_spacing = 0.5;
  c.max_backward_mps = 0.2;
  const CemPlanner planner(c);
  // 0.25 s per step; x, y divided by 0.5 m per unit; θ in rad.
  EXPECT_FLOAT_EQ(planner.upper_bound()[0], 0.8f * 0.25f / 0.5f);
  EXPECT_FLOAT_EQ(planner.lower_bound()[0], -0.2f * 0.25f / 0.5f);
  EXPECT_FLOAT_EQ(planner.upper_bound()[1], 0.3f * 0.25f / 0.5f);
  EXPECT_FLOAT_EQ(planner.lower_bound()[1], -0.3f * 0.25f / 0.5f);
  EXPECT_FLOAT_EQ(planner.upper_bound()[2], 0.25f);
  EXPECT_FLOAT_EQ(planner.lower_bound()[2], -0.25f);
  // The initial mean is the box's centre.
  ASSERT_EQ(planner.mean().size(), 24u);
  EXPECT_FLOAT_EQ(planner.mean()[0], 0.5f * (0.4f - 0.1f));
  EXPECT_FLOAT_EQ(planner.mean()[1], 0.0f);
  EXPECT_FLOAT_EQ(planner.mean()[2], 0.0f);
}

TEST(CemPlanner, FindsTheOptimumInsideTheBoundsPerStep) {
  CemPlanner planner(converging_config(Parameterization::per_step));
  const auto target = per_step_target(8);
  const Plan p = planner.plan(quadratic_bowl(target));
  ASSERT_EQ(p.best_actions.size(), target.size());
  for (std::size_t i = 0; i < target.size(); ++i) EXPECT_NEAR(p.best_actions[i], target[i], 0.01) << "i=" << i;
  EXPECT_LT(p.best_energy, 1e-3f);
}

TEST(CemPlanner, FindsTheOptimumInsideTheBoundsConstant) {
  CemPlanner planner(converging_config(Parameterization::constant));
  ASSERT_EQ(planner.mean().size(), 3u);
  const std::vector<float> one = {0.55f, -0.12f, 0.08f};
  std::vector<float> target;
  for (int h = 0; h < 8; ++h) target.insert(target.end(), one.begin(), one.end());
  const Plan p = planner.plan(quadratic_bowl(target));
  for (int h = 0; h < 8; ++h)
    for (int d = 0; d < 3; ++d) EXPECT_NEAR(p.best_actions[h * 3 + d], one[d], 0.005) << "h=" << h << " d=" << d;
  // Every candidate repeats one action over the horizon.
  for (int s = 0; s < p.samples; ++s)
    for (int h = 1; h < 8; ++h)
      for (int d = 0; d < 3; ++d)
        EXPECT_EQ(p.candidate_actions[(s * 8 + h) * 3 + d], p.candidate_actions[(s * 8) * 3 + d]);
}

TEST(CemPlanner, AnOptimumOutsideTheBoundsGivesAPlanOnTheBound) {
  for (auto param : {Parameterization::per_step, Parameterization::constant}) {
    // CEM moves its mean by about a std per iteration while the std shrinks, so a far optimum
    // needs a wide start to be reached.
    PlannerConfig c = converging_config(param);
    c.init_std = {0.5, 0.5, 0.2};
    CemPlanner planner(c);
    std::vector<float> target;
    for (int h = 0; h < 8; ++h) target.insert(target.end(), {2.0f, -1.0f, 0.1f});
    const Plan p = planner.plan(quadratic_bowl(target));
    for (int h = 0; h < 8; ++h) {
      EXPECT_NEAR(p.best_actions[h * 3 + 0], planner.upper_bound()[0], 1e-3);
      EXPECT_LE(p.best_actions[h * 3 + 0], planner.upper_bound()[0]);
      EXPECT_NEAR(p.best_actions[h * 3 + 1], planner.lower_bound()[1], 1e-3);
      EXPECT_GE(p.best_actions[h * 3 + 1], planner.lower_bound()[1]);
      EXPECT_NEAR(p.best_actions[h * 3 + 2], 0.1f, 0.02);  // 0.013 at worst over seeds 0..49
    }
  }
}

TEST(CemPlanner, EveryCandidateOfEveryIterationIsWithinTheBounds) {
  for (auto param : {Parameterization::per_step, Parameterization::constant}) {
    PlannerConfig c = test_config(param);
    c.iterations = 5;
    c.init_std = {2.0, 2.0, 2.0};  // most raw samples fall outside the box
    CemPlanner planner(c);
    // Rewards large magnitudes, so the elites pile up on the box's faces and corners.
    auto outward = [](std::span<const float> a, int samples, std::span<float> e) {
      const int H = static_cast<int>(e.size()) / samples;
      for (int s = 0; s < samples; ++s)
        for (int h = 0; h < H; ++h) {
          double sum = 0;
          for (int d = 0; d < 3; ++d) sum -= std::abs(a[(s * H + h) * 3 + d]);
          e[s * H + h] = static_cast<float>(sum);
        }
    };
    Recorder rec;
    for (int round = 0; round < 3; ++round) {
      const Plan p = planner.plan(rec.wrap(outward));
      planner.executed(2);
      for (int h = 0; h < 8; ++h)
        for (int d = 0; d < 3; ++d) {
          EXPECT_GE(p.best_actions[h * 3 + d], planner.lower_bound()[d]);
          EXPECT_LE(p.best_actions[h * 3 + d], planner.upper_bound()[d]);
        }
    }
    ASSERT_EQ(rec.actions.size(), 15u);
    for (const auto& actions : rec.actions)
      for (std::size_t i = 0; i < actions.size(); ++i) {
        ASSERT_GE(actions[i], planner.lower_bound()[i % 3]) << "i=" << i;
        ASSERT_LE(actions[i], planner.upper_bound()[i % 3]) << "i=" << i;
      }
  }
}

TEST(CemPlanner, FixedFirstStepsAreEveryCandidatesAndTheRestIsOptimised) {
  for (auto param : {Parameterization::per_step, Parameterization::constant}) {
    PlannerConfig c = converging_config(param);
    c.iterations = 10;
    CemPlanner planner(c);
    // the committed steps: the second one beyond the forward bound (clipped, as every action)
    const std::vector<float> fixed = {0.2f, 0.05f, -0.1f, 5.0f, 0.0f, 0.2f};
    const std::vector<float> want_fixed = {0.2f, 0.05f, -0.1f, planner.upper_bound()[0], 0.0f, 0.2f};
    std::vector<float> target;
    for (int h = 0; h < 8; ++h) target.insert(target.end(), {0.55f, -0.12f, 0.08f});
    Recorder rec;
    const Plan p = planner.plan(rec.wrap(quadratic_bowl(target)), fixed);
    ASSERT_EQ(rec.actions.size(), 10u);
    for (const auto& a : rec.actions)
      for (int s = 0; s < c.samples; ++s)
        for (int i = 0; i < 6; ++i) ASSERT_EQ(a[s * 24 + i], want_fixed[i]) << "s=" << s << " i=" << i;
    for (int i = 0; i < 6; ++i) EXPECT_EQ(p.best_actions[i], want_fixed[i]);
    // the free steps still find the optimum (the bowl's fixed part is a constant offset)
    for (int h = 2; h < 8; ++h)
      for (int d = 0; d < 3; ++d) EXPECT_NEAR(p.best_actions[h * 3 + d], target[h * 3 + d], 0.01) << "h=" << h;
    EXPECT_NEAR(p.best_trajectory[0].x, want_fixed[0] * c.metric_waypoint_spacing, 1e-6);
  }
}

TEST(CemPlanner, RefusesAFixedPartThatLeavesNothingToPlan) {
  CemPlanner planner(test_config());
  const std::vector<float> fixed(8 * 3, 0.1f), ragged(4, 0.1f);
  RELNWM_EXPECT_THROW_MESSAGE(planner.plan(quadratic_bowl(per_step_target(8)), fixed), Error, "fixed actions");
  RELNWM_EXPECT_THROW_MESSAGE(planner.plan(quadratic_bowl(per_step_target(8)), ragged), Error, "fixed actions");
}

TEST(CemPlanner, IsDeterministicForASeed) {
  const auto target = per_step_target(8);
  for (auto param : {Parameterization::per_step, Parameterization::constant}) {
    CemPlanner a(test_config(param)), b(test_config(param));
    const Plan pa = a.plan(quadratic_bowl(target)), pb = b.plan(quadratic_bowl(target));
    EXPECT_EQ(pa.candidate_actions, pb.candidate_actions);
    EXPECT_EQ(pa.candidate_energies, pb.candidate_energies);
    EXPECT_EQ(pa.best_actions, pb.best_actions);
    EXPECT_EQ(pa.best_energy, pb.best_energy);
    // A second plan draws from a new stream; reset() goes back to the first.
    const Plan pa2 = a.plan(quadratic_bowl(target));
    EXPECT_NE(pa2.candidate_actions, pa.candidate_actions);
    a.reset();
    EXPECT_EQ(a.plan(quadratic_bowl(target)).candidate_actions, pa.candidate_actions);

    PlannerConfig other = test_config(param);
    other.seed = 1;
    CemPlanner c(other);
    EXPECT_NE(c.plan(quadratic_bowl(target)).candidate_actions, pa.candidate_actions);
  }
}

TEST(CemPlanner, SampleZeroIsTheCurrentMean) {
  for (auto param : {Parameterization::per_step, Parameterization::constant}) {
    PlannerConfig c = test_config(param);
    c.iterations = 4;
    CemPlanner planner(c);
    const int S = c.samples, H = c.horizon, K = c.elites, P = static_cast<int>(planner.mean().size());
    const std::vector<float> start(planner.mean().begin(), planner.mean().end());
    Recorder rec;
    planner.plan(rec.wrap(quadratic_bowl(per_step_target(H))));
    ASSERT_EQ(rec.actions.size(), 4u);
    // The parameter vector of sample s of a recorded iteration ([H, 3] or its first step).
    auto params = [&](const std::vector<float>& actions, int s) {
      return std::vector<float>(actions.begin() + s * H * 3, actions.begin() + s * H * 3 + P);
    };
    EXPECT_EQ(params(rec.actions[0], 0), start);
    for (int it = 1; it < 4; ++it) {
      // The previous iteration's elites' mean.
      std::vector<int> order(S);
      std::iota(order.begin(), order.end(), 0);
      const auto& e = rec.energies[it - 1];
      std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return e[a] < e[b]; });
      std::vector<double> mean(P, 0.0);
      for (int k = 0; k < K; ++k) {
        const auto x = params(rec.actions[it - 1], order[k]);
        for (int p = 0; p < P; ++p) mean[p] += x[p] / K;
      }
      const auto zero = params(rec.actions[it], 0);
      for (int p = 0; p < P; ++p) EXPECT_NEAR(zero[p], mean[p], 1e-6) << "iteration " << it << " p=" << p;
    }
    // And the committed mean after the plan is the last refit.
    EXPECT_EQ(planner.mean().size(), static_cast<std::size_t>(P));
  }
}

TEST(CemPlanner, WarmStartShiftsTheMeanByTheExecutedSteps) {
  CemPlanner planner(test_config());
  planner.plan(quadratic_bowl(per_step_target(8)));
  const std::vector<float> before(planner.mean().begin(), planner.mean().end());
  planner.executed(3);
  const std::vector<float> after(planner.mean().begin(), planner.mean().end());
  for (int h = 0; h < 8; ++h)
    for (int d = 0; d < 3; ++d) {
      const int from = std::min(h + 3, 7);  // the tail repeats the last step
      EXPECT_EQ(after[h * 3 + d], before[from * 3 + d]) << "h=" << h;
    }
  // The next plan's first sample 0 is that shifted mean.
  Recorder rec;
  planner.plan(rec.wrap(quadratic_bowl(per_step_target(8))));
  EXPECT_EQ(std::vector<float>(rec.actions[0].begin(), rec.actions[0].begin() + 24), after);
  // Executing more than the horizon leaves the last step everywhere.
  const std::vector<float> last(planner.mean().end() - 3, planner.mean().end());
  planner.executed(20);
  for (int h = 0; h < 8; ++h)
    for (int d = 0; d < 3; ++d) EXPECT_EQ(planner.mean()[h * 3 + d], last[d]);
  RELNWM_EXPECT_THROW_MESSAGE(planner.executed(-1), Error, "executed steps");
}

TEST(CemPlanner, WithoutWarmStartEveryPlanStartsFromTheCentre) {
  PlannerConfig c = test_config();
  c.warm_start = false;
  CemPlanner planner(c);
  const std::vector<float> centre(planner.mean().begin(), planner.mean().end());
  planner.plan(quadratic_bowl(per_step_target(8)));
  planner.executed(2);
  Recorder rec;
  planner.plan(rec.wrap(quadratic_bowl(per_step_target(8))));
  EXPECT_EQ(std::vector<float>(rec.actions[0].begin(), rec.actions[0].begin() + 24), centre);
}

TEST(CemPlanner, ConstantWarmStartKeepsItsMean) {
  CemPlanner planner(test_config(Parameterization::constant));
  planner.plan(quadratic_bowl(per_step_target(8)));
  const std::vector<float> before(planner.mean().begin(), planner.mean().end());
  planner.executed(2);
  EXPECT_EQ(std::vector<float>(planner.mean().begin(), planner.mean().end()), before);
}

TEST(CemPlanner, NonFiniteEnergiesThrowAndLeaveTheStateUnchanged) {
  const auto target = per_step_target(8);
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                    -std::numeric_limits<float>::infinity()}) {
    CemPlanner planner(test_config());
    planner.plan(quadratic_bowl(target));
    const std::vector<float> mean(planner.mean().begin(), planner.mean().end());
    int call = 0;
    auto poisoned = [&, inner = quadratic_bowl(target)](std::span<const float> a, int samples, std::span<float> e) {
      inner(a, samples, e);
      if (call++ == 1) e[5 * 8 + 7] = bad;
    };
    RELNWM_EXPECT_THROW_MESSAGE(planner.plan(poisoned), Error, "sample 5 step 7 at iteration 1");
    EXPECT_EQ(std::vector<float>(planner.mean().begin(), planner.mean().end()), mean);
    // The failed plan consumed nothing: the next plan is the one a twin planner makes second.
    CemPlanner twin(test_config());
    twin.plan(quadratic_bowl(target));
    EXPECT_EQ(planner.plan(quadratic_bowl(target)).candidate_actions, twin.plan(quadratic_bowl(target)).candidate_actions);
  }
  // In `all` mode every step is read, the first one too.
  PlannerConfig c = test_config();
  c.energy = EnergyMode::all;
  CemPlanner planner(c);
  auto first_step_nan = [inner = quadratic_bowl(target)](std::span<const float> a, int samples, std::span<float> e) {
    inner(a, samples, e);
    e[0] = std::numeric_limits<float>::quiet_NaN();
  };
  RELNWM_EXPECT_THROW_MESSAGE(planner.plan(first_step_nan), Error, "sample 0 step 0 at iteration 0");
}

TEST(CemPlanner, EnergyLastAndAllPickDifferentPlans) {
  // Steps 1..H−1 want x = 0.2, the last step wants x = 0.6. `last` sees only the latter; `all`
  // (uniform mean) balances them at x = ((H − 1)·0.2 + 0.6) / H = 0.25 for H = 8.
  auto split = [](std::span<const float> a, int samples, std::span<float> e) {
    const int H = static_cast<int>(e.size()) / samples;
    for (int s = 0; s < samples; ++s)
      for (int h = 0; h < H; ++h) {
        const float x = a[(s * H) * 3], y = a[(s * H) * 3 + 1], th = a[(s * H) * 3 + 2];
        const float want = h == H - 1 ? 0.6f : 0.2f;
        e[s * H + h] = (x - want) * (x - want) + y * y + th * th;
      }
  };
  PlannerConfig c = converging_config(Parameterization::constant);
  CemPlanner last(c);
  c.energy = EnergyMode::all;
  CemPlanner all(c);
  const Plan pl = last.plan(split), pa = all.plan(split);
  EXPECT_NEAR(pl.best_actions[0], 0.6f, 0.005);
  EXPECT_NEAR(pa.best_actions[0], 0.25f, 0.005);
  // The reported candidate energies are the uniform mean of the per-step energies.
  std::vector<float> steps(static_cast<std::size_t>(pa.samples) * 8);
  split(pa.candidate_actions, pa.samples, steps);
  for (int s = 0; s < pa.samples; ++s) {
    double mean = 0;
    for (int h = 0; h < 8; ++h) mean += steps[s * 8 + h] / 8.0;
    EXPECT_NEAR(pa.candidate_energies[s], mean, 1e-6);
  }
}

TEST(CemPlanner, PlanHoldsEverythingTheUiNeedsWithTimings) {
  const PlannerConfig c = test_config();
  CemPlanner planner(c);
  const Plan p = planner.plan(quadratic_bowl(per_step_target(8)));
  EXPECT_EQ(p.horizon, 8);
  EXPECT_EQ(p.samples, 120);
  EXPECT_EQ(p.iterations, 3);
  EXPECT_EQ(p.best_actions.size(), 24u);
  EXPECT_EQ(p.best_actions_metric.size(), 8u);
  EXPECT_EQ(p.best_trajectory.size(), 8u);
  EXPECT_EQ(p.candidate_actions.size(), 120u * 24u);
  EXPECT_EQ(p.candidate_trajectories.size(), 120u * 8u);
  EXPECT_EQ(p.candidate_energies.size(), 120u);
  // The best energy is the lowest over all iterations, so at most the final iteration's lowest.
  EXPECT_LE(p.best_energy, *std::min_element(p.candidate_energies.begin(), p.candidate_energies.end()));
  EXPECT_GE(p.timings.sampling_ms, 0.0);
  EXPECT_GE(p.timings.energy_ms, 0.0);
  EXPECT_GE(p.timings.refit_ms, 0.0);
  EXPECT_GE(p.timings.total_ms, p.timings.sampling_ms + p.timings.energy_ms + p.timings.refit_ms);
  EXPECT_GT(p.timings.total_ms, 0.0);
}

TEST(CemPlanner, ConvertsToMetresWithTheWaypointSpacing) {
  PlannerConfig c = test_config();  // 0.25 m per unit
  CemPlanner planner(c);
  const Plan p = planner.plan(quadratic_bowl(per_step_target(8)));
  for (int h = 0; h < 8; ++h) {
    EXPECT_DOUBLE_EQ(p.best_actions_metric[h].x, p.best_actions[h * 3 + 0] * 0.25);
    EXPECT_DOUBLE_EQ(p.best_actions_metric[h].y, p.best_actions[h * 3 + 1] * 0.25);
    EXPECT_DOUBLE_EQ(p.best_actions_metric[h].theta, p.best_actions[h * 3 + 2]);
    // 0.8 m/s for 0.25 s.
    EXPECT_LE(p.best_actions_metric[h].x, 0.2 + 1e-7);
  }
  const auto expected = integrate({}, p.best_actions_metric);
  for (int h = 0; h < 8; ++h) {
    EXPECT_DOUBLE_EQ(p.best_trajectory[h].x, expected[h].x);
    EXPECT_DOUBLE_EQ(p.best_trajectory[h].y, expected[h].y);
    EXPECT_DOUBLE_EQ(p.best_trajectory[h].theta, expected[h].theta);
  }
  // Candidate trajectories: the same conversion, row by row.
  for (int s : {0, 17, 119}) {
    std::vector<Pose2> deltas(8);
    for (int h = 0; h < 8; ++h) {
      const float* a = &p.candidate_actions[(s * 8 + h) * 3];
      deltas[h] = {a[0] * 0.25, a[1] * 0.25, a[2]};
    }
    const auto traj = integrate({}, deltas);
    for (int h = 0; h < 8; ++h) {
      EXPECT_NEAR(p.candidate_trajectories[s * 8 + h].x, traj[h].x, 1e-12);
      EXPECT_NEAR(p.candidate_trajectories[s * 8 + h].y, traj[h].y, 1e-12);
      EXPECT_NEAR(p.candidate_trajectories[s * 8 + h].theta, traj[h].theta, 1e-12);
    }
  }
  // A straight constant plan travels x · spacing · H metres.
  PlannerConfig straight = converging_config(Parameterization::constant);
  std::vector<float> target;
  for (int h = 0; h < 8; ++h) target.insert(target.end(), {0.5f, 0.0f, 0.0f});
  const Plan ps = CemPlanner(straight).plan(quadratic_bowl(target));
  EXPECT_NEAR(ps.best_trajectory.back().x, 0.5 * 0.25 * 8, 0.01);
  EXPECT_NEAR(ps.best_trajectory.back().y, 0.0, 0.01);
}

}  // namespace
}  // namespace relnwm::engine
