// Tests for robot/sim/occupancy.cpp
#include "robot/sim/occupancy.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "tests/test_util.hpp"

namespace relnwm::robot::sim {
namespace {

// A closed rectangular room [0, w] × [0, h] with 0.1 m walls inside its outline.
OccupancyGrid room(double w, double h, double res = 0.05) {
  OccupancyGrid g({-0.5, -0.5, w + 0.5, h + 0.5}, res);
  g.fill_rect({0, 0, w, 0.1});
  g.fill_rect({0, h - 0.1, w, h});
  g.fill_rect({0, 0, 0.1, h});
  g.fill_rect({w - 0.1, 0, w, h});
  return g;
}

TEST(Occupancy, OutsideTheOuterWallsIsNotFree) {
  auto g = room(4, 3);
  g.fill_rect({1.9, 1.4, 2.1, 1.6});
  g.finalize();
  EXPECT_EQ(g.at(0, 0), OccupancyGrid::outside);
  EXPECT_EQ(g.at(g.cell_x(0.05), g.cell_y(1.5)), OccupancyGrid::occupied);
  EXPECT_EQ(g.at(g.cell_x(1.0), g.cell_y(1.0)), OccupancyGrid::free);
  EXPECT_EQ(g.at(g.cell_x(2.0), g.cell_y(1.5)), OccupancyGrid::occupied);
  EXPECT_EQ(g.clearance(-0.3, 1.0), 0.0);
  EXPECT_EQ(g.clearance(2.0, 1.5), 0.0);
}

TEST(Occupancy, ClearanceIsTheExactDistanceToTheNearestBlockedCell) {
  auto g = room(6, 5);
  g.fill_disc(4.0, 2.0, 0.3);
  g.finalize();
  // brute force over all blocked cells, centre to centre, minus half a cell
  for (double x : {0.5, 1.3, 2.77, 3.2, 4.6, 5.5})
    for (double y : {0.4, 1.1, 2.0, 2.9, 4.5}) {
      const int ix = g.cell_x(x), iy = g.cell_y(y);
      if (g.at(ix, iy) != OccupancyGrid::free) continue;
      double best = std::numeric_limits<double>::infinity();
      for (int jy = 0; jy < g.height(); ++jy)
        for (int jx = 0; jx < g.width(); ++jx)
          if (g.at(jx, jy) != OccupancyGrid::free) best = std::min(best, std::hypot(jx - ix, jy - iy));
      EXPECT_NEAR(g.clearance(x, y), (best - 0.5) * g.resolution(), 1e-5) << x << ", " << y;
    }
  // a point 1 m from the west wall's inner face: the grid says so to within a cell
  EXPECT_NEAR(g.clearance(1.1, 2.5), 1.0, 0.06);
}

TEST(Occupancy, GeodesicEqualsEuclideanInTheOpen) {
  auto g = room(12, 8);
  g.finalize();
  // along an axis and along a diagonal: exact (to the cells the ends fall in)
  EXPECT_NEAR(g.geodesic_distance(1.025, 4.025, 11.025, 4.025, 0.25), 10.0, 1e-9);
  EXPECT_NEAR(g.geodesic_distance(1.025, 1.025, 6.025, 6.025, 0.25), 5 * std::sqrt(2.0), 1e-9);
  // any other direction: within the 16-connected grid's 2.7% and a cell at each end
  for (const auto& [bx, by] : {std::pair{9.0, 2.5}, {10.5, 6.8}, {4.0, 7.0}, {11.0, 1.3}}) {
    const double e = std::hypot(bx - 1.0, by - 1.0), d = g.geodesic_distance(1.0, 1.0, bx, by, 0.25);
    EXPECT_GE(d, e - 0.08) << bx << ", " << by;
    EXPECT_LE(d, e * 1.028 + 0.08) << bx << ", " << by;
  }
}

TEST(Occupancy, GeodesicGoesAroundWallsAndRespectsTheRadius) {
  auto g = room(10, 6);
  // a partition at x = 5 from the south wall up to y = 4.5: the way round is through the 1.5 m gap
  g.fill_rect({4.9, 0, 5.1, 4.5});
  g.finalize();
  const double d = g.geodesic_distance(3.0, 1.0, 7.0, 1.0, 0.25);
  // at least: up to the partition's end, across it, down again; at most a radius-wide detour more
  const double around = 2 * std::hypot(1.9, 3.5) + 0.2;
  EXPECT_GT(d, around);
  EXPECT_LT(d, around + 1.2);
  // a robot wider than the gap cannot pass
  EXPECT_TRUE(std::isinf(g.geodesic_distance(3.0, 1.0, 7.0, 1.0, 0.8)));
  // ends in walls or outside: unreachable
  EXPECT_TRUE(std::isinf(g.geodesic_distance(5.0, 1.0, 7.0, 1.0, 0.25)));
  EXPECT_TRUE(std::isinf(g.geodesic_distance(-0.3, 1.0, 7.0, 1.0, 0.25)));
  EXPECT_DOUBLE_EQ(g.geodesic_distance(3.0, 1.0, 3.0, 1.0, 0.25), 0.0);
}

TEST(Occupancy, GeodesicPathIsFreeConnectedAndAsLongAsTheDistance) {
  auto g = room(10, 6);
  g.fill_rect({4.9, 0, 5.1, 4.5});
  g.fill_disc(7.5, 3.0, 0.5);
  g.finalize();
  const double r = 0.3;
  const auto path = g.geodesic_path(3.0, 1.0, 8.5, 1.2, r);
  ASSERT_GE(path.size(), 2u);
  EXPECT_NEAR(path.front().x, g.centre_x(g.cell_x(3.0)), 1e-9);
  EXPECT_NEAR(path.front().y, g.centre_y(g.cell_y(1.0)), 1e-9);
  EXPECT_NEAR(path.back().x, g.centre_x(g.cell_x(8.5)), 1e-9);
  EXPECT_NEAR(path.back().y, g.centre_y(g.cell_y(1.2)), 1e-9);
  double length = 0, highest = 0;
  for (std::size_t i = 0; i < path.size(); ++i) {
    EXPECT_GE(g.clearance(path[i].x, path[i].y), r) << i;
    highest = std::max(highest, path[i].y);
    if (i == 0) continue;
    const double step = std::hypot(path[i].x - path[i - 1].x, path[i].y - path[i - 1].y);
    EXPECT_LE(step, std::sqrt(5.0) * g.resolution() + 1e-9) << i;  // one (1,0), (1,1) or (2,1) move
    EXPECT_GT(step, 0.0) << i;
    length += step;
  }
  EXPECT_NEAR(length, g.geodesic_distance(3.0, 1.0, 8.5, 1.2, r), 1e-9);
  EXPECT_GT(highest, 4.5 + r);  // round the partition's end
  // unreachable or blocked ends: empty; the same cell: one point
  EXPECT_TRUE(g.geodesic_path(3.0, 1.0, 7.0, 1.0, 0.8).empty());
  EXPECT_TRUE(g.geodesic_path(5.0, 1.0, 7.0, 1.0, 0.25).empty());
  EXPECT_EQ(g.geodesic_path(3.0, 1.0, 3.01, 1.01, 0.25).size(), 1u);
}

TEST(Occupancy, ClosedRoomsAreUnreachable) {
  auto g = room(10, 6);
  g.fill_rect({4.9, 0, 5.1, 6});
  g.finalize();
  EXPECT_TRUE(std::isinf(g.geodesic_distance(2.0, 3.0, 8.0, 3.0, 0.25)));
  EXPECT_TRUE(std::isfinite(g.geodesic_distance(2.0, 3.0, 4.0, 5.0, 0.25)));
}

TEST(Occupancy, SampledPosesHaveTheirClearanceAndRepeat) {
  auto g = room(8, 6);
  g.fill_disc(4, 3, 1.0);
  g.finalize();
  engine::Rng a(5), b(5);
  for (int i = 0; i < 200; ++i) {
    const Pose2 p = g.sample_free_pose(a, 0.5), q = g.sample_free_pose(b, 0.5);
    EXPECT_EQ(p.x, q.x);
    EXPECT_EQ(p.yaw, q.yaw);
    EXPECT_GE(g.clearance(p.x, p.y), 0.5);
    EXPECT_GT(std::hypot(p.x - 4, p.y - 3), 1.5 - 0.05);
    EXPECT_GE(p.yaw, -3.1415927);
    EXPECT_LT(p.yaw, 3.1415927);
  }
  RELNWM_EXPECT_THROW_MESSAGE(g.sample_free_pose(a, 5.0), Error, "no free cell with 5");
}

}  // namespace
}  // namespace relnwm::robot::sim
