// The loss plots of the trainers (relnwm train, relnwm encoder train): curves against the step,
// losses on a log axis on the left, rates in [0, 1] (cosines, AUC, precision) on the right. Drawn
// with OpenCV here, not in engine/, which knows no OpenCV.
#pragma once

#include <array>
#include <string>
#include <utility>
#include <vector>

namespace relnwm::cli {

struct PlotSeries {
  std::string label;
  std::array<int, 3> bgr;   // line colour
  bool right_axis = false;  // false: log axis (positive values); true: [0, 1]
  std::vector<std::pair<double, double>> points;  // (step, value); non-finite values are skipped
};

/// Writes the plot as a PNG; throws relnwm::Error on failure.
void plot_series(const std::vector<PlotSeries>& series, const std::string& path);

/// "<dir>/<stem>.history.png" for "<dir>/<stem>.safetensors".
std::string history_png_path_for(const std::string& out);

}  // namespace relnwm::cli
