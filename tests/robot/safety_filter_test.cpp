// Tests for robot/safety_filter.cpp: synthetic scans of a wall, a post, a corridor.
#include "robot/safety_filter.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>

#include "engine/core/error.hpp"

namespace relnwm::robot {
namespace {

// A 360-beam scan (1° apart) of whatever `range(angle)` returns; stamped at t = 10.
Scan scan_of(const std::function<double(double)>& range, double range_max = 8) {
  Scan s;
  s.stamp = 10;
  s.angle_min = -M_PI;
  s.angle_step = 2 * M_PI / 360;
  s.range_max = range_max;
  for (int i = 0; i < 360; ++i) s.ranges.push_back(static_cast<float>(range(s.angle_min + i * s.angle_step)));
  return s;
}
// A wall across the way at x = d (the robot at the origin facing +x).
Scan wall_ahead(double d) {
  return scan_of([d](double a) { return std::cos(a) > 1e-6 ? d / std::cos(a) : INFINITY; });
}
// Walls on both sides at y = ±w.
Scan corridor(double w) {
  return scan_of([w](double a) { return std::abs(std::sin(a)) > 1e-6 ? w / std::abs(std::sin(a)) : INFINITY; });
}

SafetyConfig cfg() {
  SafetyConfig c;
  c.radius_m = 0.3;
  c.margin_m = 0.1;
  c.decel_mps2 = 1.0;
  return c;
}

TEST(SafetyFilter, BrakesSoThatItStopsBeforeAWall) {
  const SafetyFilter f(cfg());
  const Velocity fwd{0.8, 0, 0.2};
  const Scan at2 = wall_ahead(2.0), at06 = wall_ahead(0.6), at035 = wall_ahead(0.35);
  const auto far = f.filter(fwd, &at2, 10.0);
  EXPECT_FALSE(far.limited);
  EXPECT_NEAR(far.clearance_m, 1.7, 1e-6);
  const auto near = f.filter(fwd, &at06, 10.0);
  EXPECT_TRUE(near.limited);
  EXPECT_NEAR(near.velocity.vx, std::sqrt(2 * 1.0 * (0.3 - 0.1)), 1e-6);  // free 0.3, margin 0.1
  EXPECT_DOUBLE_EQ(near.velocity.omega, 0.2) << "turning is never limited";
  const auto touching = f.filter(fwd, &at035, 10.0);
  EXPECT_DOUBLE_EQ(touching.velocity.vx, 0);
  EXPECT_NE(touching.why.find("ahead"), std::string::npos);
  // backing away from it is free
  const auto back = f.filter({-0.3, 0, 0}, &at035, 10.0);
  EXPECT_DOUBLE_EQ(back.velocity.vx, -0.3);
  // a reaction time (the command's latency and the scan's age) is walked at speed before braking:
  // v L + v^2 / 2a <= free - margin
  auto c = cfg();
  c.latency_s = 0.2;
  const SafetyFilter late(c);
  const double L = 0.2 + 0.05, v = -L + std::sqrt(L * L + 2 * (0.3 - 0.1));
  const auto slow = late.filter(fwd, &at06, 10.05);
  EXPECT_NEAR(slow.velocity.vx, v, 1e-6);
  EXPECT_NEAR(slow.velocity.vx * L + slow.velocity.vx * slow.velocity.vx / 2, 0.2, 1e-6) << "it stops at the margin";
}

TEST(SafetyFilter, APostBesideThePathDoesNotStopItButPushesItAway) {
  const SafetyFilter f(cfg());
  // a post 1 m ahead, 0.45 m to the left: outside the 0.3 m corridor
  Scan s = scan_of([](double) { return INFINITY; });
  const double a = std::atan2(0.45, 1.0);
  s.ranges[static_cast<std::size_t>(std::lround((a - s.angle_min) / s.angle_step))] = static_cast<float>(std::hypot(1.0, 0.45));
  const auto r = f.filter({0.5, 0, 0}, &s, 10.0);
  EXPECT_NEAR(r.velocity.vx, 0.5, 1e-9);
  EXPECT_DOUBLE_EQ(r.velocity.vy, 0) << "1.1 m away: beyond the steering range";
  // the same post 0.45 m to the left, 0.2 m ahead: within the steering range, pushed right
  s = scan_of([](double) { return INFINITY; });
  const double b = std::atan2(0.45, 0.2);
  s.ranges[static_cast<std::size_t>(std::lround((b - s.angle_min) / s.angle_step))] = static_cast<float>(std::hypot(0.2, 0.45));
  const auto p = f.filter({0.5, 0, 0}, &s, 10.0);
  EXPECT_LT(p.velocity.vy, 0);
  EXPECT_TRUE(p.limited);
}

TEST(SafetyFilter, ACorridorWiderThanTheRobotIsDrivenThroughCentred) {
  const SafetyFilter f(cfg());
  const Scan s = corridor(0.5);
  const auto r = f.filter({0.6, 0, 0}, &s, 10.0);
  EXPECT_NEAR(r.velocity.vx, 0.6, 1e-9) << "walls parallel to the motion are outside its corridor";
  EXPECT_NEAR(r.velocity.vy, 0, 1e-9) << "equal on both sides: no push";
  // sideways toward a wall 0.2 m from the footprint: what stops within 0.1 m is let through
  EXPECT_NEAR(f.filter({0, 0.3, 0}, &s, 10.0).velocity.vy, 0.3, 1e-9);
  const auto side = f.filter({0, 0.6, 0}, &s, 10.0);
  EXPECT_NEAR(side.velocity.vy, std::sqrt(2 * 1.0 * (0.2 - 0.1)), 0.01);
  EXPECT_NEAR(side.clearance_m, 0.2, 0.01);
}

TEST(SafetyFilter, NoScanOrAStaleOneStopsTheTranslationNotTheTurn) {
  const SafetyFilter f(cfg());
  const auto none = f.filter({0.5, 0.1, 0.4}, nullptr, 10);
  EXPECT_EQ(none.velocity.vx, 0);
  EXPECT_EQ(none.velocity.vy, 0);
  EXPECT_EQ(none.velocity.omega, 0.4);
  EXPECT_EQ(none.why, "no scan");
  const Scan s = wall_ahead(5);
  const auto stale = f.filter({0.5, 0, 0}, &s, 10.5);
  EXPECT_EQ(stale.velocity.vx, 0);
  EXPECT_NE(stale.why.find("no scan for 0.50 s"), std::string::npos) << stale.why;
  EXPECT_FALSE(f.filter({0, 0, 0.4}, nullptr, 10).limited) << "standing still needs no scan";
}

TEST(SafetyFilter, ScansOnlyWhenTheRobotTranslates) {
  SafetyConfig c = cfg();
  int scans = 0;
  auto take = [&] {
    ++scans;
    return wall_ahead(0.35);
  };
  const SafetyFilter f(c);
  EXPECT_EQ(f.filter_now({0, 0, 0.5}, take).omega, 0.5);
  EXPECT_EQ(scans, 0) << "turning in place needs no scan";
  EXPECT_EQ(f.filter_now({0.5, 0, 0}, take).vx, 0) << "the fresh scan of a wall at 0.35 m stops it";
  EXPECT_EQ(scans, 1);
  c.enabled = false;
  EXPECT_EQ(SafetyFilter(c).filter_now({0.5, 0, 0}, take).vx, 0.5);
  EXPECT_EQ(scans, 1) << "off: no scan, nothing changed";
}

TEST(SafetyFilter, RefusesAMeaninglessConfig) {
  SafetyConfig c = cfg();
  c.radius_m = 0;
  EXPECT_THROW(SafetyFilter{c}, Error);
}

}  // namespace
}  // namespace relnwm::robot
