#include "robot/sim/map_image.hpp"

#include <algorithm>
#include <cmath>

namespace relnwm::robot::sim {

MapImage::MapImage(const OccupancyGrid& grid, int scale)
    : grid_(grid), width_(grid.width() * scale), height_(grid.height() * scale), ppm_(scale / grid.resolution()) {
  rgb_.resize(static_cast<std::size_t>(width_) * height_ * 3);
  const Rgb shades[3] = {{250, 250, 250}, {40, 40, 40}, {170, 170, 170}};
  for (int y = 0; y < height_; ++y)
    for (int x = 0; x < width_; ++x) put(x, y, shades[static_cast<int>(grid.at(x / scale, grid.height() - 1 - y / scale))]);
}

void MapImage::put(int x, int y, const Rgb& c) {
  if (x < 0 || y < 0 || x >= width_ || y >= height_) return;
  std::uint8_t* p = &rgb_[(static_cast<std::size_t>(y) * width_ + x) * 3];
  p[0] = c[0], p[1] = c[1], p[2] = c[2];
}

double MapImage::px(double x) const { return (x - grid_.x0()) * ppm_; }
double MapImage::py(double y) const { return height_ - (y - grid_.y0()) * ppm_; }  // image y grows southwards

void MapImage::line(double x0, double y0, double x1, double y1, const Rgb& c, int thickness) {
  const double len = std::hypot(x1 - x0, y1 - y0);
  const int n = std::max(1, static_cast<int>(std::ceil(2 * len)));
  const int lo = -(thickness - 1) / 2, hi = thickness / 2;
  for (int i = 0; i <= n; ++i) {
    const double t = static_cast<double>(i) / n;
    const int x = static_cast<int>(std::lround(x0 + t * (x1 - x0))), y = static_cast<int>(std::lround(y0 + t * (y1 - y0)));
    for (int dy = lo; dy <= hi; ++dy)
      for (int dx = lo; dx <= hi; ++dx) put(x + dx, y + dy, c);
  }
}

void MapImage::pose(const Pose2& p, double radius, const Rgb& c) {
  const double cx = px(p.x), cy = py(p.y), r = radius * ppm_;
  for (int dy = -static_cast<int>(r); dy <= r; ++dy)
    for (int dx = -static_cast<int>(r); dx <= r; ++dx)
      if (dx * dx + dy * dy <= r * r) put(static_cast<int>(cx) + dx, static_cast<int>(cy) + dy, c);
  line(cx, cy, cx + 3 * r * std::cos(p.yaw), cy - 3 * r * std::sin(p.yaw), c, 3);
}

void MapImage::path(std::span<const Pose2> points, const Rgb& c, int thickness) {
  for (std::size_t i = 1; i < points.size(); ++i)
    line(px(points[i - 1].x), py(points[i - 1].y), px(points[i].x), py(points[i].y), c, thickness);
}

}  // namespace relnwm::robot::sim
