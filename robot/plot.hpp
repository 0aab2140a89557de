// Small top-down plots of planar trajectories, written as PNG (OpenCV stays inside plot.cpp). Used by
// `relnwm eval trajectory` to show planned against true paths.
//
//   TrajectoryPanel p{.title = "traj_a t=3"};
//   p.series.push_back({truth_xy, {40, 160, 40}});     // (x forward, y left) points, RGB colour
//   p.series.push_back({planned_xy, {220, 60, 40}});
//   write_trajectory_grid("grid.png", {p}, {.columns = 4, .legend = {{"true", {40, 160, 40}}}});
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <string>
#include <utility>
#include <vector>

namespace relnwm::robot {

using Rgb8 = std::array<std::uint8_t, 3>;

/// One polyline in a robot frame: points (x forward, y left), any unit, drawn from the origin.
struct PlotSeries {
  std::vector<std::pair<double, double>> points;
  Rgb8 colour{0, 0, 0};
};

/// One panel: the robot at the origin facing up (x forward = up, y left = left), one scale for
/// both axes, fitted to every series (and at least `min_extent` either way).
struct TrajectoryPanel {
  std::string title;
  std::vector<PlotSeries> series;
};

struct TrajectoryGridOptions {
  int columns = 4;
  int panel_size = 256;     // pixels per square panel
  double min_extent = 1.0;  // smallest half-width shown, in the points' unit
  std::string unit = "m";   // named in each panel's scale note
  std::vector<std::pair<std::string, Rgb8>> legend;  // drawn above the panels
};

/// The grid as 8-bit RGB, row-major [height, width, 3]; `width`, `height` receive its size.
std::vector<std::uint8_t> draw_trajectory_grid(std::span<const TrajectoryPanel> panels,
                                               const TrajectoryGridOptions& options, int& width, int& height);

/// Draws the panels in a grid (row by row) and writes a PNG. Throws relnwm::Error naming the file,
/// or when there are no panels.
void write_trajectory_grid(const std::string& path, std::span<const TrajectoryPanel> panels,
                           const TrajectoryGridOptions& options = {});

}  // namespace relnwm::robot
