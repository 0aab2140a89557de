#include "server/topo_memory.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "engine/core/error.hpp"

namespace relnwm::server {
namespace {

constexpr double kPi = 3.14159265358979323846;

MemoryConfig config() {
  MemoryConfig c;
  c.node_spacing_m = 1.0;
  c.headings = 4;
  c.frontier_clear_m = 1.0;
  return c;
}

// A scan from the middle of an axis-aligned box room, the robot at `pose` (beams every 2 degrees).
robot::Scan box_scan(const engine::Pose2& pose, double x0, double x1, double y0, double y1) {
  robot::Scan s;
  s.angle_min = -kPi;
  s.angle_step = 2 * kPi / 180;
  s.range_max = 8;
  for (int i = 0; i < 180; ++i) {
    const double a = pose.theta + s.angle_min + i * s.angle_step, c = std::cos(a), d = std::sin(a);
    double r = std::numeric_limits<double>::infinity();
    if (c > 1e-9) r = std::min(r, (x1 - pose.x) / c);
    if (c < -1e-9) r = std::min(r, (x0 - pose.x) / c);
    if (d > 1e-9) r = std::min(r, (y1 - pose.y) / d);
    if (d < -1e-9) r = std::min(r, (y0 - pose.y) / d);
    s.ranges.push_back(r <= s.range_max ? static_cast<float>(r) : std::numeric_limits<float>::infinity());
  }
  return s;
}

TEST(TopoMemory, PlacesAreASpacingApartAndLinkedAlongTheWalk) {
  TopoMemory m(config());
  EXPECT_EQ(m.visit({0, 0, 0}), 0);
  EXPECT_EQ(m.visit({0.5, 0, 0}), 0) << "within the spacing: the same place";
  EXPECT_EQ(m.visit({0.9, 0, 0}), 0) << "between places: still the last one";
  EXPECT_EQ(m.visit({1.05, 0, 0}), 1);
  EXPECT_EQ(m.visit({2.1, 0, 0}), 2);
  EXPECT_EQ(m.visit({1.1, 0.1, 0}), 1) << "back at a place: no new one";
  ASSERT_EQ(m.nodes().size(), 3u);
  ASSERT_EQ(m.edges().size(), 2u) << "0-1, 1-2; going back adds no edge";
  EXPECT_NEAR(m.edges()[0].length_m, 1.05, 1e-9);
  EXPECT_EQ(m.current(), 1);
}

TEST(TopoMemory, HeadingBinsAreAlignedWithTheOdometryFrame) {
  TopoMemory m(config());
  EXPECT_EQ(m.bin_of(0.1), 0);
  EXPECT_EQ(m.bin_of(kPi / 2 + 0.3), 1);
  EXPECT_EQ(m.bin_of(kPi), 2);
  EXPECT_EQ(m.bin_of(-kPi / 2), 3);
  EXPECT_EQ(m.bin_of(-0.7), 0) << "-40 degrees is nearer 0 than -90";
  EXPECT_EQ(m.bin_of(-0.8), 3);
  EXPECT_NEAR(m.bin_yaw(1), kPi / 2, 1e-12);
  EXPECT_NEAR(m.off_bin(kPi / 2 + 0.3), 0.3, 1e-12);
}

TEST(TopoMemory, AViewKeepsTheLowestEnergyOfFramesNearItsHeading) {
  TopoMemory m(config());
  const int here = m.visit({0, 0, 0});
  const std::vector<float> a{1, 0}, b{0, 1};
  m.view(here, 0.05, 0.6f, a);
  m.view(here, -0.1, 0.4f, b);
  m.view(here, 0.7, 0.1f, a);  // 40 degrees off: between two bins, kept by neither
  EXPECT_FLOAT_EQ(m.nodes()[0].energy[0], 0.4f);
  EXPECT_EQ(m.nodes()[0].state[0], b);
  m.view(here, 0.0, 0.5f, a);  // higher: not kept
  EXPECT_EQ(m.nodes()[0].state[0], b);
  EXPECT_FLOAT_EQ(m.nodes()[0].energy[1], 2.0f) << "not seen";
  EXPECT_FALSE(m.looked_around(here));
  for (int k = 1; k < 4; ++k) m.view(here, k * kPi / 2, 0.9f, a);
  EXPECT_TRUE(m.looked_around(here));
  // a new goal: every view's energy again from its state
  m.rescore([](std::span<const float> s) { return s[0] > 0.5f ? 0.1f : 0.7f; });
  EXPECT_FLOAT_EQ(m.nodes()[0].energy[0], 0.7f);
  EXPECT_FLOAT_EQ(m.nodes()[0].energy[1], 0.1f);
}

TEST(TopoMemory, TheScanGivesEachHeadingItsFreeCorridor) {
  TopoMemory m(config());
  const engine::Pose2 pose{1.0, 0.5, 0.3};  // in a room x in [0, 4], y in [-1, 3], turned a little
  const int here = m.visit(pose);
  m.scan(here, pose, box_scan(pose, 0, 4, -1, 3));
  const auto& f = m.nodes()[0].free_m;
  // how far the centre of a robot-wide disc (0.3 m radius) moves until its edge meets the wall ahead
  EXPECT_NEAR(f[0], 2.7, 0.05) << "east: the wall at x = 4";
  EXPECT_NEAR(f[1], 2.2, 0.05) << "north: y = 3";
  EXPECT_NEAR(f[2], 0.7, 0.05) << "west: x = 0";
  EXPECT_NEAR(f[3], 1.2, 0.05) << "south: y = -1";
}

TEST(TopoMemory, FrontiersAreOpenUntriedAndUnvisitedDirections) {
  auto c = config();
  c.frontier_clear_m = 1.0;
  c.distance_weight = 0.05;
  TopoMemory m(c);
  const engine::Pose2 p0{1.0, 0.5, 0};
  const int a = m.visit(p0);
  m.scan(a, p0, box_scan(p0, 0, 4, -1, 3));  // free: east 2.7, north 2.2, west 0.7, south 1.2
  EXPECT_TRUE(m.is_frontier(a, 0));
  EXPECT_TRUE(m.is_frontier(a, 1));
  EXPECT_FALSE(m.is_frontier(a, 2)) << "the west wall leaves 0.7 m: closed";
  EXPECT_TRUE(m.is_frontier(a, 3));
  const int b = m.visit({2.05, 0.5, 0});
  EXPECT_FALSE(m.is_frontier(a, 0)) << "a place lies east: visited";
  EXPECT_TRUE(m.is_frontier(b, 0)) << "no scan at b: unknown counts as open";
  // ranked by the view's energy plus distance_weight x the route from here (at b)
  const std::vector<float> s{1};
  m.view(a, kPi / 2, 0.30f, s);   // north of a: goal-like, 1.05 m back
  m.view(b, 0.0, 0.40f, s);       // east of b: less so, here
  m.view(a, -kPi / 2, 0.90f, s);  // south of a
  auto f = m.best_frontier(b);
  ASSERT_TRUE(f);
  EXPECT_EQ(f->node, a);
  EXPECT_EQ(f->bin, 1) << "0.30 + 0.05 x 1.05 < 0.40";
  EXPECT_NEAR(f->route_m, 1.05, 1e-9);
  m.mark_tried(a, 1);
  f = m.best_frontier(b);
  ASSERT_TRUE(f);
  EXPECT_EQ(f->node, b);
  EXPECT_EQ(f->bin, 0);
}

TEST(TopoMemory, TheBestViewSkipsSpentOnesUntilAClearlyBetterFrame) {
  TopoMemory m(config());
  const std::vector<float> s{1};
  const int a = m.visit({0, 0, 0});
  m.view(a, 0, 0.2f, s);
  m.visit({1.2, 0, 0});
  m.view(1, kPi, 0.3f, s);
  auto v = m.best_view(1);
  ASSERT_TRUE(v);
  EXPECT_EQ(v->node, 0);
  EXPECT_NEAR(v->route_m, 1.2, 1e-9);
  m.mark_spent(0, 0);
  v = m.best_view(1);
  ASSERT_TRUE(v);
  EXPECT_EQ(v->node, 1) << "planning from a's view led nowhere";
  m.view(a, 0, 0.19f, s);
  EXPECT_EQ(m.best_view(1)->node, 1) << "0.01 lower is not worth another plan";
  m.view(a, 0, 0.1f, s);
  EXPECT_EQ(m.best_view(1)->node, 0) << "clearly better: a again";
}

TEST(TopoMemory, RoutesFollowTheEdgesTheRobotWalked) {
  TopoMemory m(config());
  // an L: 0 (0,0) - 1 (1.1,0) - 2 (2.2,0) - 3 (2.2,1.1)
  m.visit({0, 0, 0});
  m.visit({1.1, 0, 0});
  m.visit({2.2, 0, 0});
  m.visit({2.2, 1.1, 0});
  EXPECT_EQ(m.route(3, 0), (std::vector<int>{3, 2, 1, 0}));
  EXPECT_EQ(m.route(1, 1), (std::vector<int>{1}));
  EXPECT_TRUE(m.route(0, 7).empty());
  m.clear();
  EXPECT_TRUE(m.nodes().empty());
  EXPECT_EQ(m.current(), -1);
}

TEST(TopoMemory, RefusesABadConfig) {
  auto c = config();
  c.headings = 1;
  EXPECT_THROW(TopoMemory{c}, Error);
  c = config();
  c.node_spacing_m = 0;
  EXPECT_THROW(TopoMemory{c}, Error);
}

}  // namespace
}  // namespace relnwm::server
