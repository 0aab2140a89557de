// The NWM trajectory-evaluation protocol's pieces: sample indexing, ground truth, baselines, aggregation.
#include "server/eval/trajectory_eval.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "tests/test_util.hpp"

namespace relnwm::eval {
namespace {

TEST(TrajectoryEval, SampleTimesAreThreePlusEightKWhileTheGoalFrameExists) {
  const Protocol nwm;  // context 4, horizon 8
  EXPECT_EQ(nwm.first(), 3);
  EXPECT_EQ(nwm.stride(), 8);
  EXPECT_EQ(sample_times(20, nwm), (std::vector<int>{3, 11}));  // goals 11, 19 (the last frame)
  EXPECT_EQ(sample_times(19, nwm), (std::vector<int>{3}));      // 11 + 8 = 19 is past frame 18
  EXPECT_EQ(sample_times(12, nwm), (std::vector<int>{3}));      // goal 11 = the last frame
  EXPECT_TRUE(sample_times(11, nwm).empty());
  EXPECT_TRUE(sample_times(0, nwm).empty());
  EXPECT_EQ(sample_times(100, nwm).back(), 91);  // 3 + 8·11; 99 + 8 > 99
  EXPECT_EQ(sample_times(10, {.context = 2, .horizon = 3}), (std::vector<int>{1, 4}));  // goals 4, 7; 7+3 > 9
  RELNWM_EXPECT_THROW_MESSAGE(sample_times(10, {.context = 0, .horizon = 8}), Error, "context");
}

TEST(TrajectoryEval, BuildSamplesNumbersThemInTrajectoryOrder) {
  const std::vector<TrajectoryFrames> t = {{"a", 20}, {"b", 5}, {"c", 28}};
  const auto s = build_samples(t, {});
  ASSERT_EQ(s.size(), 5u);  // a: 3, 11; b: none; c: 3, 11, 19
  const int curr[] = {3, 11, 3, 11, 19};
  const std::size_t traj[] = {0, 0, 2, 2, 2};
  for (std::size_t i = 0; i < s.size(); ++i) {
    EXPECT_EQ(s[i].index, i);
    EXPECT_EQ(s[i].curr_time, curr[i]);
    EXPECT_EQ(s[i].trajectory, traj[i]);
  }
}

TEST(TrajectoryEval, SpreadSubsetIsEvenAndDeterministic) {
  EXPECT_EQ(spread_subset(10, 3), (std::vector<std::size_t>{0, 3, 6}));
  EXPECT_EQ(spread_subset(10, 5), (std::vector<std::size_t>{0, 2, 4, 6, 8}));
  EXPECT_EQ(spread_subset(4, 0), (std::vector<std::size_t>{0, 1, 2, 3}));
  EXPECT_EQ(spread_subset(3, 7), (std::vector<std::size_t>{0, 1, 2}));
  EXPECT_EQ(spread_subset(7, 1), (std::vector<std::size_t>{0}));
  EXPECT_TRUE(spread_subset(0, 3).empty());
}

TEST(TrajectoryEval, GroundTruthIsInTheFrameOfTheCurrentPose) {
  // Driving along world +y (heading π/2) at 0.1 m per frame: in the robot frame, straight ahead.
  std::vector<engine::Pose2> poses;
  for (int i = 0; i < 12; ++i) poses.push_back({1.0, 2.0 + 0.1 * i, std::numbers::pi / 2});
  const auto gt = ground_truth(poses, 3, 8);
  ASSERT_EQ(gt.size(), 8u);
  for (int k = 1; k <= 8; ++k) {
    EXPECT_NEAR(gt[k - 1].x, 0.1 * k, 1e-12);
    EXPECT_NEAR(gt[k - 1].y, 0.0, 1e-12);
    EXPECT_NEAR(gt[k - 1].theta, 0.0, 1e-12);
  }
  // a pose to the robot's right (world +x while facing +y) has y < 0
  poses[5] = {1.5, 2.2, std::numbers::pi / 2};
  EXPECT_NEAR(ground_truth(poses, 3, 8)[1].y, -0.5, 1e-12);
  RELNWM_EXPECT_THROW_MESSAGE(ground_truth(poses, 4, 8), Error, "12 poses");
}

// The recorded motion as the model's actions: per step, in the frame of the step's start, x and y
// in units of the spacing; composing them gives the ground truth back.
TEST(TrajectoryEval, TrueActionsDriveTheRecordedMotion) {
  std::vector<engine::Pose2> poses;
  for (int i = 0; i < 12; ++i) poses.push_back({1.0 + 0.02 * i * i, 2.0 + 0.1 * i, 1.5 + 0.3 * i});
  const auto a = true_actions(poses, 2, 8, 0.2);
  ASSERT_EQ(a.size(), 24u);
  const auto gt = ground_truth(poses, 2, 8);
  engine::Pose2 p{};
  for (int k = 0; k < 8; ++k) {
    p = engine::compose(p, {0.2 * a[3 * k], 0.2 * a[3 * k + 1], a[3 * k + 2]});
    EXPECT_NEAR(p.x, gt[k].x, 1e-5);
    EXPECT_NEAR(p.y, gt[k].y, 1e-5);
    EXPECT_NEAR(std::remainder(p.theta - gt[k].theta, 2 * std::numbers::pi), 0.0, 1e-5);
    EXPECT_NEAR(a[3 * k + 2], 0.3, 1e-6);
  }
  RELNWM_EXPECT_THROW_MESSAGE(true_actions(poses, 4, 8, 0.2), Error, "12 poses");
}

TEST(TrajectoryEval, BaselinesAndTheirErrorsMatchHandComputedValues) {
  const auto zero = zero_motion(8), straight = straight_ahead(8, 0.05);
  ASSERT_EQ(zero.size(), 8u);
  EXPECT_DOUBLE_EQ(straight[7].x, 0.4);
  std::vector<engine::Pose2> truth;
  for (int k = 1; k <= 8; ++k) truth.push_back({0.1 * k, 0, 0});
  // zero motion: ATE = 0.1·sqrt(Σk²/8) = 0.1·sqrt(25.5); RPE = 0.1 (every step missed by 0.1)
  const auto ez = sample_errors(zero, truth);
  EXPECT_NEAR(ez.ate, 0.1 * std::sqrt(25.5), 1e-12);
  EXPECT_NEAR(ez.rpe, 0.1, 1e-12);
  // half the speed: every error halves
  const auto es = sample_errors(straight, truth);
  EXPECT_NEAR(es.ate, 0.05 * std::sqrt(25.5), 1e-12);
  EXPECT_NEAR(es.rpe, 0.05, 1e-12);
  // mean step: 3 steps of 0.5 and 1 step of 1.0 (a 3-4-5 displacement scaled by 0.2)
  const std::vector<std::vector<engine::Pose2>> t = {{{0, 0, 0}, {0.5, 0, 0}, {0.5, 0.5, 0}}, {{1, 1, 0}, {1, 0.5, 1}, {1.6, 1.3, 0}}};
  EXPECT_NEAR(mean_step_length(t), (0.5 + 0.5 + 0.5 + 1.0) / 4, 1e-12);
  EXPECT_EQ(mean_step_length(std::vector<std::vector<engine::Pose2>>{{{0, 0, 0}}}), 0.0);
}

TEST(TrajectoryEval, SummariesAreMeansAndMediansInMetresAndUnits) {
  const Stats odd = stats({3, 1, 2}), even = stats({4, 1, 2, 10}), none = stats({});
  EXPECT_DOUBLE_EQ(odd.mean, 2);
  EXPECT_DOUBLE_EQ(odd.median, 2);
  EXPECT_DOUBLE_EQ(even.mean, 4.25);
  EXPECT_DOUBLE_EQ(even.median, 3);
  EXPECT_DOUBLE_EQ(none.mean, 0);
  const std::vector<SampleErrors> e = {{0.5, 0.1}, {1.5, 0.3}};
  const auto m = summarize("planner", "test", e, 0.25);
  EXPECT_EQ(m.samples, 2u);
  EXPECT_DOUBLE_EQ(m.ate_m.mean, 1.0);
  EXPECT_DOUBLE_EQ(m.rpe_m.mean, 0.2);
  EXPECT_DOUBLE_EQ(m.ate_units.mean, 4.0);
  EXPECT_NEAR(m.rpe_units.median, 0.8, 1e-12);
  const auto md = markdown_table(std::vector<MethodSummary>{m});
  EXPECT_NE(md.find("| method | samples | ATE [units] | RPE [units] | ATE [m] | RPE [m] |"), std::string::npos) << md;
  EXPECT_NE(md.find("| planner | 2 | 4.000 (4.000) | 0.800 (0.800) | 1.000 (1.000) | 0.200 (0.200) |"),
            std::string::npos)
      << md;
  RELNWM_EXPECT_THROW_MESSAGE(summarize("x", "", e, 0.0), Error, "spacing");
}

}  // namespace
}  // namespace relnwm::eval
