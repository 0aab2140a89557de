// Top-down pictures of a world for people: the occupancy grid north up (free white, occupied dark,
// outside grey), robot poses as discs with a heading line, and paths as polylines. Pixels only;
// robot/image_io.hpp writes the PNG.
//
//   MapImage img(world.grid, 2);                 // 2 pixels per grid cell
//   img.path(executed, {40, 80, 230});
//   img.pose(start, 0.25, {30, 160, 40});
//   write_png("map.png", img.width(), img.height(), img.rgb());
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "robot/sim/occupancy.hpp"

namespace relnwm::robot::sim {

using Rgb = std::array<std::uint8_t, 3>;

class MapImage {
 public:
  MapImage(const OccupancyGrid& grid, int scale);
  /// A disc of `radius` metres at the pose with a heading line three radii long.
  void pose(const Pose2& p, double radius, const Rgb& colour);
  /// A polyline through the points, `thickness` pixels wide.
  void path(std::span<const Pose2> points, const Rgb& colour, int thickness = 2);
  int width() const { return width_; }
  int height() const { return height_; }
  const std::vector<std::uint8_t>& rgb() const { return rgb_; }

 private:
  void put(int px, int py, const Rgb& c);
  void line(double x0, double y0, double x1, double y1, const Rgb& c, int thickness);
  double px(double x) const;
  double py(double y) const;
  const OccupancyGrid& grid_;
  int width_ = 0, height_ = 0;
  double ppm_ = 0;  // pixels per metre
  std::vector<std::uint8_t> rgb_;
};

}  // namespace relnwm::robot::sim
