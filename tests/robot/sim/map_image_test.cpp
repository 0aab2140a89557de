// Top-down map pictures (robot/sim/map_image.cpp): the grid's shades, north up, poses and paths.
#include "robot/sim/map_image.hpp"

#include <gtest/gtest.h>

#include <vector>

namespace relnwm::robot::sim {
namespace {

Rgb at(const MapImage& m, int x, int y) {
  const auto* p = &m.rgb()[(static_cast<std::size_t>(y) * m.width() + x) * 3];
  return {p[0], p[1], p[2]};
}

TEST(MapImage, DrawsTheGridNorthUpWithPosesAndPaths) {
  OccupancyGrid g({0, 0, 4, 2}, 0.1);  // 40 x 20 cells, walled all round, the north wall thick
  g.fill_rect({0, 1.8, 4, 2});
  g.fill_rect({0, 0, 4, 0.1});
  g.fill_rect({0, 0, 0.1, 2});
  g.fill_rect({3.9, 0, 4, 2});
  g.finalize();
  MapImage m(g, 2);
  ASSERT_EQ(m.width(), 80);
  ASSERT_EQ(m.height(), 40);
  EXPECT_EQ(at(m, 40, 1), (Rgb{40, 40, 40}));     // north (y = 2 m) is the top row: the wall
  EXPECT_EQ(at(m, 40, 30), (Rgb{250, 250, 250}));  // free floor
  const Rgb red{220, 40, 40}, blue{40, 80, 230};
  m.pose({1.0, 0.5, 0.0}, 0.2, red);  // pixel (20, 30)
  EXPECT_EQ(at(m, 20, 30), red);
  EXPECT_EQ(at(m, 30, 30), red);  // the heading line points east
  const std::vector<Pose2> path = {{2.5, 0.5, 0}, {2.5, 1.5, 0}};
  m.path(path, blue);
  EXPECT_EQ(at(m, 50, 20), blue);  // halfway up the path
  EXPECT_EQ(at(m, 60, 20), (Rgb{250, 250, 250}));
}

}  // namespace
}  // namespace relnwm::robot::sim
