#include "engine/se2.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

constexpr double kPi = std::numbers::pi;

void expect_pose_near(const Pose2& a, const Pose2& b, double tol = 1e-12) {
  EXPECT_NEAR(a.x, b.x, tol);
  EXPECT_NEAR(a.y, b.y, tol);
  EXPECT_NEAR(wrap_angle(a.theta - b.theta), 0.0, tol);
}

std::vector<Pose2> some_poses() {
  return {{0, 0, 0}, {1.5, -2.0, 0.3}, {-0.7, 0.2, 3.0}, {4.0, 1.0, -2.5}, {0.1, 0.1, -kPi}};
}

TEST(Se2, WrapAngleIsHalfOpenAtPi) {
  EXPECT_DOUBLE_EQ(wrap_angle(0.0), 0.0);
  EXPECT_DOUBLE_EQ(wrap_angle(kPi), -kPi);
  EXPECT_DOUBLE_EQ(wrap_angle(-kPi), -kPi);
  EXPECT_NEAR(wrap_angle(kPi - 1e-9), kPi - 1e-9, 1e-15);
  EXPECT_NEAR(wrap_angle(-kPi + 1e-9), -kPi + 1e-9, 1e-15);
  EXPECT_NEAR(wrap_angle(3 * kPi / 2), -kPi / 2, 1e-15);
  EXPECT_NEAR(wrap_angle(-3 * kPi / 2), kPi / 2, 1e-15);
  EXPECT_NEAR(wrap_angle(10 * kPi + 0.25), 0.25, 1e-12);
  for (double a = -20.0; a < 20.0; a += 0.0137) {
    const double w = wrap_angle(a);
    EXPECT_GE(w, -kPi);
    EXPECT_LT(w, kPi);
    EXPECT_NEAR(std::remainder(a - w, 2 * kPi), 0.0, 1e-12);
  }
}

TEST(Se2, ComposeWithInverseIsIdentity) {
  for (const auto& T : some_poses()) {
    expect_pose_near(compose(T, inverse(T)), {});
    expect_pose_near(compose(inverse(T), T), {});
    expect_pose_near(inverse(inverse(T)), T);
  }
}

TEST(Se2, ComposeIsAssociativeAndHasIdentity) {
  const auto poses = some_poses();
  for (const auto& a : poses)
    for (const auto& b : poses) {
      expect_pose_near(compose(a, Pose2{}), a);
      expect_pose_near(compose(Pose2{}, a), a);
      for (const auto& c : poses) expect_pose_near(compose(compose(a, b), c), compose(a, compose(b, c)), 1e-12);
    }
}

TEST(Se2, ComposeMovesInTheParentsRotatedFrame) {
  // A robot at (1, 2) facing +y (90°) that moves 1 forward ends up at (1, 3) still facing +y.
  expect_pose_near(compose({1, 2, kPi / 2}, {1, 0, 0}), {1, 3, kPi / 2});
  // ... and 1 left of it is at (0, 2).
  expect_pose_near(compose({1, 2, kPi / 2}, {0, 1, 0}), {0, 2, kPi / 2});
  // Headings add and wrap.
  EXPECT_NEAR(compose({0, 0, 3.0}, {0, 0, 1.0}).theta, 4.0 - 2 * kPi, 1e-12);
}

TEST(Se2, BetweenUndoesCompose) {
  const auto poses = some_poses();
  for (const auto& T_w_a : poses)
    for (const auto& T_a_b : poses) {
      const Pose2 T_w_b = compose(T_w_a, T_a_b);
      expect_pose_near(between(T_w_a, T_w_b), T_a_b, 1e-12);
      expect_pose_near(compose(T_w_a, between(T_w_a, T_w_b)), T_w_b, 1e-12);
    }
  // The displacement of b in a's frame: b 1 m ahead of a robot facing -x is at x = +1.
  expect_pose_near(between({0, 0, -kPi}, {-1, 0, -kPi}), {1, 0, 0});
}

TEST(Se2, IntegrateConstantForwardWithYawRateIsAnArc) {
  // Speed v, yaw rate w, step dt: each exact step of the arc is the chord (R sin φ, R (1 − cos φ), φ),
  // φ = w·dt, R = v / w; after k steps the robot is on the circle centred (0, R) at angle k·φ.
  const double v = 0.8, w = 0.5, dt = 0.25, R = v / w, phi = w * dt;
  const Pose2 step{R * std::sin(phi), R * (1 - std::cos(phi)), phi};
  const std::vector<Pose2> deltas(20, step);
  const auto traj = integrate({}, deltas);
  ASSERT_EQ(traj.size(), deltas.size());
  for (std::size_t k = 0; k < traj.size(); ++k) {
    const double a = phi * static_cast<double>(k + 1);
    expect_pose_near(traj[k], {R * std::sin(a), R * (1 - std::cos(a)), a}, 1e-12);
  }
  // From another start: the same arc, carried by the start pose.
  const Pose2 start{2.0, -1.0, 1.0};
  const auto moved = integrate(start, deltas);
  for (std::size_t k = 0; k < traj.size(); ++k) expect_pose_near(moved[k], compose(start, traj[k]), 1e-12);
  EXPECT_TRUE(integrate(start, std::vector<Pose2>{}).empty());
}

TEST(Se2, AteAndRpeMatchHandComputedValues) {
  const std::vector<Pose2> ref = {{1, 0, 0}, {2, 0, 0}, {3, 0, 0}};
  EXPECT_DOUBLE_EQ(ate_rmse(ref, ref), 0.0);
  EXPECT_DOUBLE_EQ(rpe_rmse(ref, ref), 0.0);
  // A constant offset: every position is 0.5 off, every consecutive displacement is exact.
  const std::vector<Pose2> shifted = {{1, 0.5, 1}, {2, 0.5, 2}, {3, 0.5, 3}};
  EXPECT_DOUBLE_EQ(ate_rmse(shifted, ref), 0.5);
  EXPECT_DOUBLE_EQ(rpe_rmse(shifted, ref), 0.0);
  // Errors (0,0), (3,4) ... positions off by 0, 5, 5: ATE = sqrt(50/3); displacements off by 5, 0.
  const std::vector<Pose2> est = {{1, 0, 0}, {5, 4, 0}, {6, 4, 0}};
  EXPECT_DOUBLE_EQ(ate_rmse(est, ref), std::sqrt(50.0 / 3.0));
  EXPECT_DOUBLE_EQ(rpe_rmse(est, ref), std::sqrt(25.0 / 2.0));
}

TEST(Se2, MetricsRejectMismatchedLengths) {
  const std::vector<Pose2> a(3), b(2), one(1);
  RELNWM_EXPECT_THROW_MESSAGE(ate_rmse(a, b), Error, "ATE");
  RELNWM_EXPECT_THROW_MESSAGE(ate_rmse(std::vector<Pose2>{}, std::vector<Pose2>{}), Error, "ATE");
  RELNWM_EXPECT_THROW_MESSAGE(rpe_rmse(a, b), Error, "RPE");
  RELNWM_EXPECT_THROW_MESSAGE(rpe_rmse(one, one), Error, "RPE");
}

}  // namespace
}  // namespace relnwm::engine
