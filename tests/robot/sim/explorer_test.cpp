// Tests for robot/sim/explorer.cpp (the exploration policy that records the simulator's datasets).
#include "robot/sim/explorer.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "robot/sim/simulator.hpp"
#include "robot/sim/world.hpp"
#include "tests/test_util.hpp"

namespace relnwm::robot::sim {
namespace {

// Drives the explorer on a perfect kinematic base (no physics) for `steps` steps of 0.25 s.
std::vector<Command> drive(const World& w, std::uint64_t seed, int steps, const ExplorerConfig& cfg = {}) {
  RobotConfig robot;
  Explorer ex(cfg, robot, w.grid, seed);
  engine::Rng rng(seed, 1);
  Pose2 p = w.grid.sample_free_pose(rng, 0.4);
  ex.start(p);
  Command current;
  std::vector<Command> out;
  for (int i = 0; i < steps; ++i) {
    const Command c = ex.next(p, current, 0.25);
    out.push_back(c);
    const double cs = std::cos(p.yaw), sn = std::sin(p.yaw);
    p.x += (cs * c.vx - sn * c.vy) * 0.25;
    p.y += (sn * c.vx + cs * c.vy) * 0.25;
    p.yaw += c.wz * 0.25;
    current = c;
  }
  return out;
}

TEST(Explorer, CommandsAreDeterministicForASeedAndWithinTheLimits) {
  WorldConfig wc;
  wc.family = Family::rooms;
  const World w = generate_world(wc, 3);
  const auto a = drive(w, 11, 400), b = drive(w, 11, 400), c = drive(w, 12, 400);
  ASSERT_EQ(a.size(), b.size());
  int differ = 0;
  const RobotConfig r;
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].vx, b[i].vx) << i;
    EXPECT_EQ(a[i].vy, b[i].vy) << i;
    EXPECT_EQ(a[i].wz, b[i].wz) << i;
    differ += a[i].vx != c[i].vx || a[i].wz != c[i].wz;
    EXPECT_LE(a[i].vx, r.max_forward_mps);
    EXPECT_GE(a[i].vx, -r.max_backward_mps);
    EXPECT_LE(std::abs(a[i].vy), r.max_lateral_mps);
    EXPECT_LE(std::abs(a[i].wz), r.max_yaw_rate_rps);
  }
  EXPECT_GT(differ, 300);
  // the commands cover the action space: forward, backward, lateral, turning in place
  int forward = 0, backward = 0, lateral = 0, in_place = 0;
  for (const auto& k : a) {
    forward += k.vx > 0.3;
    backward += k.vx < -0.05;
    lateral += std::abs(k.vy) > 0.08;
    in_place += std::abs(k.vx) < 0.05 && std::abs(k.vy) < 0.05 && std::abs(k.wz) > 0.3;
  }
  EXPECT_GT(forward, 100);
  EXPECT_GT(backward, 0);
  EXPECT_GT(lateral, 0);
  EXPECT_GT(in_place, 0);
}

TEST(Explorer, ExploresGeneratedWorldsWithFewCollisions) {
  for (const auto family : {Family::rooms, Family::corridor, Family::open}) {
    SimConfig cfg;
    cfg.world.family = family;
    Simulator s(cfg, 5);
    Explorer ex({}, cfg.robot, s.world().grid, 9);
    ex.start(s.pose());
    const Pose2 start = s.pose();
    double farthest = 0, path = 0;
    Pose2 last = start;
    for (int i = 0; i < 300; ++i) {
      s.step(0.25, ex.next(s.pose(), s.commanded(), 0.25));
      const Pose2 p = s.pose();
      farthest = std::max(farthest, std::hypot(p.x - start.x, p.y - start.y));
      path += std::hypot(p.x - last.x, p.y - last.y);
      last = p;
    }
    SCOPED_TRACE(std::string(config::enum_name(family)));
    EXPECT_LE(s.collisions(), 1);
    EXPECT_GT(ex.stats().goals_reached, 0);
    EXPECT_GT(farthest, 2.0);
    EXPECT_GT(path / 75.0, 0.2);  // m/s over the 75 s
  }
}

TEST(Explorer, GeneratedWorldSeedsAreDistinct) {
  std::set<std::uint64_t> seen;
  for (std::uint64_t s : {0ull, 1ull, 2ull})
    for (std::uint64_t w = 0; w < 100; ++w) seen.insert(dataset_world_seed(s, w));
  EXPECT_EQ(seen.size(), 300u);
  EXPECT_EQ(dataset_world_seed(7, 3), dataset_world_seed(7, 3));
}

TEST(Explorer, ConfigRejectsUnknownKeysAndBadValues) {
  const auto c = config::from_json<ExplorerConfig>(config::Json{{"lookahead", 1.0}}, "explorer");
  EXPECT_EQ(c.lookahead, 1.0);
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<ExplorerConfig>(config::Json{{"speed", 1.0}}, "explorer"), Error,
                              "explorer.speed: unknown key");
  RELNWM_EXPECT_THROW_MESSAGE(
      config::from_json<ExplorerConfig>(config::Json{{"min_cruise_mps", 0.5}, {"max_cruise_mps", 0.2}}, "explorer"),
      Error, "min_cruise_mps");
}

}  // namespace
}  // namespace relnwm::robot::sim
