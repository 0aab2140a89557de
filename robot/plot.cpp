#include "robot/plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include <opencv2/imgproc.hpp>

#include "engine/core/error.hpp"
#include "robot/image_io.hpp"

namespace relnwm::robot {

namespace {

// The mat holds RGB (write_png converts), so colours go in as they are.
cv::Scalar colour(const Rgb8& c) { return {static_cast<double>(c[0]), static_cast<double>(c[1]), static_cast<double>(c[2])}; }

// A "nice" grid step (1, 2 or 5 times a power of ten): about 2 lines over `extent`.
double grid_step(double extent) {
  const double raw = extent / 2.0, p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0})
    if (m * p >= raw) return m * p;
  return 10.0 * p;
}

constexpr int kLegendHeight = 28;
constexpr int kTitleHeight = 18;

void draw_panel(cv::Mat& img, const TrajectoryPanel& panel, const TrajectoryGridOptions& o, int x0, int y0) {
  const int s = o.panel_size, side = s - kTitleHeight;
  cv::rectangle(img, cv::Rect(x0, y0, s, s), {255, 255, 255}, cv::FILLED);
  cv::putText(img, panel.title, {x0 + 4, y0 + 13}, cv::FONT_HERSHEY_SIMPLEX, 0.4, {20, 20, 20}, 1, cv::LINE_AA);
  // Drawing into the plot area's view clips every line to it.
  cv::Mat area = img(cv::Rect(x0, y0 + kTitleHeight, s, side));
  area.setTo(cv::Scalar(250, 250, 250));
  // Fit: the forward/backward range [lo, hi] vertically, the lateral range symmetric about the robot.
  double lo = -0.25 * o.min_extent, hi = o.min_extent, lat = 0.5 * o.min_extent;
  for (const auto& series : panel.series)
    for (const auto& [x, y] : series.points)
      if (std::isfinite(x) && std::isfinite(y)) lo = std::min(lo, x), hi = std::max(hi, x), lat = std::max(lat, std::abs(y));
  const double span = 1.16 * std::max(hi - lo, 2 * lat);  // 8% margin each side
  const double scale = std::min(s, side) / span;
  const double cx = s / 2.0, cy = side / 2.0 + (hi + lo) / 2.0 * scale;
  auto to_px = [&](double x, double y) {
    return cv::Point(static_cast<int>(std::lround(cx - y * scale)), static_cast<int>(std::lround(cy - x * scale)));
  };
  const double step = grid_step(span / 2.0), reach = span * 1.5;
  const int lines = static_cast<int>(std::ceil(reach / step));
  for (int k = -lines; k <= lines; ++k) {
    const double v = k * step;
    const cv::Scalar c = k == 0 ? cv::Scalar(170, 170, 170) : cv::Scalar(225, 225, 225);
    cv::line(area, to_px(v, -reach), to_px(v, reach), c, 1);
    cv::line(area, to_px(-reach, v), to_px(reach, v), c, 1);
  }
  for (const auto& series : panel.series) {
    std::vector<cv::Point> pts{to_px(0, 0)};
    for (const auto& [x, y] : series.points)
      if (std::isfinite(x) && std::isfinite(y)) pts.push_back(to_px(x, y));
    cv::polylines(area, pts, false, colour(series.colour), 2, cv::LINE_AA);
    for (std::size_t i = 1; i < pts.size(); ++i) cv::circle(area, pts[i], 3, colour(series.colour), cv::FILLED, cv::LINE_AA);
  }
  // the robot: a triangle at the origin pointing forward (up)
  const cv::Point c = to_px(0, 0);
  const std::vector<cv::Point> robot = {{c.x, c.y - 8}, {c.x - 5, c.y + 5}, {c.x + 5, c.y + 5}};
  cv::fillConvexPoly(area, robot, {30, 30, 30}, cv::LINE_AA);
  char note[64];
  std::snprintf(note, sizeof note, "grid %g %s", step, o.unit.c_str());
  cv::putText(area, note, {4, side - 6}, cv::FONT_HERSHEY_SIMPLEX, 0.35, {90, 90, 90}, 1, cv::LINE_AA);
  cv::rectangle(img, cv::Rect(x0, y0, s, s), {120, 120, 120}, 1);
}

}  // namespace

std::vector<std::uint8_t> draw_trajectory_grid(std::span<const TrajectoryPanel> panels,
                                               const TrajectoryGridOptions& o, int& width, int& height) {
  if (panels.empty()) throw Error("trajectory grid: no panels to draw");
  if (o.columns < 1 || o.panel_size < 64 || !(o.min_extent > 0))
    throw Error("trajectory grid: columns >= 1, panel_size >= 64 and min_extent > 0 are required");
  const int n = static_cast<int>(panels.size()), cols = std::min(o.columns, n), rows = (n + cols - 1) / cols;
  const int pad = 6, legend = o.legend.empty() ? 0 : kLegendHeight;
  width = pad + cols * (o.panel_size + pad);
  height = legend + pad + rows * (o.panel_size + pad);
  cv::Mat img(height, width, CV_8UC3, cv::Scalar(235, 235, 235));
  int lx = pad + 4;
  for (const auto& [label, c] : o.legend) {
    cv::line(img, {lx, legend / 2 + 2}, {lx + 24, legend / 2 + 2}, colour(c), 3, cv::LINE_AA);
    cv::putText(img, label, {lx + 30, legend / 2 + 7}, cv::FONT_HERSHEY_SIMPLEX, 0.45, {20, 20, 20}, 1, cv::LINE_AA);
    int baseline = 0;
    lx += 30 + cv::getTextSize(label, cv::FONT_HERSHEY_SIMPLEX, 0.45, 1, &baseline).width + 24;
  }
  for (int i = 0; i < n; ++i)
    draw_panel(img, panels[i], o, pad + (i % cols) * (o.panel_size + pad), legend + pad + (i / cols) * (o.panel_size + pad));
  return {img.data, img.data + img.total() * 3};
}

void write_trajectory_grid(const std::string& path, std::span<const TrajectoryPanel> panels,
                           const TrajectoryGridOptions& options) {
  int w = 0, h = 0;
  const auto rgb = draw_trajectory_grid(panels, options, w, h);
  write_png(path, w, h, rgb);
}

}  // namespace relnwm::robot
