#include "robot/waypoint_follower.hpp"

#include "engine/core/error.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace relnwm::robot {
namespace {

// Integrates a robot-frame velocity for dt (exactly enough for these small steps).
engine::Pose2 drive(const engine::Pose2& p, const Velocity& v, double dt) {
  return engine::compose(p, {v.vx * dt, v.vy * dt, v.omega * dt});
}

TEST(ClampVelocity, KeepsTheDirectionWithinEveryLimit) {
  const VelocityLimits l;  // 0.8 forward, 0.3 backward, 0.3 lateral, 1.0 rad/s
  const Velocity v = clamp_velocity({2.0, 0.6, 3.0}, l);
  EXPECT_NEAR(v.vx, 0.8, 1e-12);  // scale min(0.8/2, 0.3/0.6) = 0.4 on the planar part
  EXPECT_NEAR(v.vy, 0.24, 1e-12);
  EXPECT_NEAR(v.omega, 1.0, 1e-12);
  const Velocity b = clamp_velocity({-1.0, 0.0, -5.0}, l);
  EXPECT_NEAR(b.vx, -0.3, 1e-12);
  EXPECT_NEAR(b.omega, -1.0, 1e-12);
  const Velocity n = clamp_velocity({std::numeric_limits<double>::quiet_NaN(), 0.1, 0.1}, l);
  EXPECT_EQ(n.vx, 0.0);
  EXPECT_EQ(n.vy, 0.0);
  EXPECT_EQ(n.omega, 0.0);
  const Velocity i = clamp_velocity({0.1, 0.1, std::numeric_limits<double>::infinity()}, l);
  EXPECT_EQ(i.omega, 0.0);
  const Velocity ok = clamp_velocity({0.5, -0.2, 0.3}, l);
  EXPECT_EQ(ok.vx, 0.5);
  EXPECT_EQ(ok.vy, -0.2);
  EXPECT_EQ(ok.omega, 0.3);
}

TEST(WaypointFollower, FollowsACurveAtThePlannedPaceWithinTheLimits) {
  FollowerConfig c;
  WaypointFollower f(c);
  // A quarter turn to the left over 4 s: 8 waypoints at 0.5 s, 0.4 m/s forward, 0.39 rad/s.
  std::vector<Waypoint> w;
  engine::Pose2 p{};
  for (int k = 1; k <= 8; ++k) {
    p = engine::compose(p, {0.2, 0.0, M_PI / 16});
    w.push_back({0.5 * k, p});
  }
  f.set_path(w);
  engine::Pose2 robot{};
  Velocity prev{};
  const double dt = 0.05;
  for (double t = 0; t < 5.0; t += dt) {
    const Velocity v = f.step(robot, t, dt);
    EXPECT_LE(v.vx, c.limits.max_forward_mps + 1e-9);
    EXPECT_LE(std::abs(v.vy), c.limits.max_lateral_mps + 1e-9);
    EXPECT_LE(std::abs(v.omega), c.limits.max_yaw_rate_rps + 1e-9);
    EXPECT_LE(std::hypot(v.vx - prev.vx, v.vy - prev.vy), c.limits.max_linear_accel * dt + 1e-9);
    EXPECT_LE(std::abs(v.omega - prev.omega), c.limits.max_yaw_accel * dt + 1e-9);
    prev = v;
    robot = drive(robot, v, dt);
    if (std::abs(t - 2.0) < dt / 2) {  // half way in time: near the half-way waypoint
      EXPECT_LT(std::hypot(robot.x - w[3].pose.x, robot.y - w[3].pose.y), 0.25);
    }
  }
  EXPECT_LT(std::hypot(robot.x - w.back().pose.x, robot.y - w.back().pose.y), 0.1);
  EXPECT_LT(std::abs(engine::wrap_angle(robot.theta - w.back().pose.theta)), 0.1);
  EXPECT_LT(std::abs(prev.vx) + std::abs(prev.vy) + std::abs(prev.omega), 0.05);  // stands at the end
}

TEST(WaypointFollower, MovesSidewaysForALateralWaypoint) {
  WaypointFollower f({});
  f.set_path({{1.0, {0.0, 0.3, 0.0}}});
  Velocity v;
  for (int i = 0; i < 10; ++i) v = f.step({}, 0.05 * i, 0.05);
  EXPECT_NEAR(v.vx, 0.0, 1e-9);
  EXPECT_GT(v.vy, 0.2);
}

TEST(WaypointFollower, RampsDownAtTheAccelerationLimitWithoutAPath) {
  FollowerConfig c;
  WaypointFollower f(c);
  f.set_path({{10.0, {8.0, 0.0, 0.0}}});
  Velocity v;
  for (int i = 0; i < 40; ++i) v = f.step({}, 0.05 * i, 0.05);
  EXPECT_NEAR(v.vx, 0.8, 1e-9);  // capped by the speed limit
  f.clear();
  v = f.step({}, 2.0, 0.05);
  EXPECT_NEAR(v.vx, 0.8 - c.limits.max_linear_accel * 0.05, 1e-9);  // no jump to zero
  for (int i = 0; i < 40; ++i) v = f.step({}, 2.0 + 0.05 * i, 0.05);
  EXPECT_EQ(v.vx, 0.0);
  EXPECT_FALSE(f.has_path());
}

// Driving by hand: the commanded velocity within the limits, reached at the acceleration limit,
// held while renewed, a stop at once when the renewal stops coming (the dead-man) or on a zero
// command; a path ends it and it ends a path.
TEST(WaypointFollower, DrivesByHandUntilTheDeadManLapses) {
  FollowerConfig c;
  WaypointFollower f(c);
  f.set_path({{10.0, {8.0, 0.0, 0.0}}});
  f.set_velocity({2.0, 0.0, -3.0}, 0.3);  // beyond the limits
  EXPECT_FALSE(f.has_path());
  EXPECT_TRUE(f.driving());
  Velocity v = f.step({}, 0.0, 0.05);
  EXPECT_NEAR(v.vx, c.limits.max_linear_accel * 0.05, 1e-9);  // the acceleration limit holds
  EXPECT_NEAR(v.omega, -c.limits.max_yaw_accel * 0.05, 1e-9);
  double t = 0.0;
  for (int i = 0; i < 40; ++i) {
    t += 0.05;
    f.set_velocity({2.0, 0.0, -3.0}, t + 0.3);  // renewed at 20 Hz
    v = f.step({}, t, 0.05);
  }
  EXPECT_NEAR(v.vx, c.limits.max_forward_mps, 1e-9);
  EXPECT_NEAR(v.omega, -c.limits.max_yaw_rate_rps, 1e-9);
  // no renewal: the command holds until its deadline, then stops at once
  v = f.step({}, t + 0.25, 0.05);
  EXPECT_NEAR(v.vx, c.limits.max_forward_mps, 1e-9);
  v = f.step({}, t + 0.3, 0.05);
  EXPECT_EQ(v.vx, 0.0);
  EXPECT_EQ(v.omega, 0.0);
  EXPECT_FALSE(f.active());
  // a zero command stops at once too
  f.set_velocity({0.3, 0.1, 0.0}, t + 10);
  for (int i = 0; i < 10; ++i) v = f.step({}, t + 0.05 * i, 0.05);
  EXPECT_GT(v.vx, 0.2);
  f.set_velocity({}, t + 10);
  EXPECT_FALSE(f.driving());
  EXPECT_EQ(f.step({}, t + 0.6, 0.05).vx, 0.0);
  // a path ends driving, from the velocity driven (no jump)
  f.set_velocity({0.3, 0.0, 0.0}, t + 10);
  for (int i = 0; i < 10; ++i) v = f.step({}, t + 0.05 * i, 0.05);
  f.set_path({{t + 20, {8.0, 0.0, 0.0}}});
  EXPECT_FALSE(f.driving());
  EXPECT_NEAR(f.step({}, t + 0.55, 0.05).vx, 0.3 + c.limits.max_linear_accel * 0.05, 1e-9);
}

TEST(WaypointFollower, ConfigIsChecked) {
  FollowerConfig c;
  c.lookahead_m = 0;
  EXPECT_THROW(WaypointFollower{c}, Error);
  c = {};
  c.limits.max_forward_mps = -1;
  EXPECT_THROW(WaypointFollower{c}, Error);
}

}  // namespace
}  // namespace relnwm::robot
