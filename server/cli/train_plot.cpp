#include "server/cli/train_plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "engine/core/error.hpp"

namespace relnwm::cli {

std::string history_png_path_for(const std::string& out) {
  std::filesystem::path p(out);
  if (p.extension() == ".safetensors") p.replace_extension();
  return p.string() + ".history.png";
}

void plot_series(const std::vector<PlotSeries>& series, const std::string& path) {
  constexpr int W = 900, H = 520, left = 80, right = 70, top = 40, bottom = 60;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Scalar axis(60, 60, 60), grid(225, 225, 225);
  double max_step = 1, lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (const auto& s : series)
    for (const auto& [step, v] : s.points) {
      max_step = std::max(max_step, step);
      if (!s.right_axis && std::isfinite(v) && v > 0) {
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
    }
  if (!std::isfinite(lo)) lo = 1e-3, hi = 1;
  double llo = std::floor(std::log10(lo)), lhi = std::ceil(std::log10(hi));
  if (lhi <= llo) lhi = llo + 1;
  const int pw = W - left - right, ph = H - top - bottom;
  auto px = [&](double step) { return left + static_cast<int>(std::lround(pw * step / max_step)); };
  auto py_loss = [&](double v) { return top + static_cast<int>(std::lround(ph * (lhi - std::log10(v)) / (lhi - llo))); };
  auto py_cos = [&](double c) { return top + static_cast<int>(std::lround(ph * (1.0 - std::clamp(c, 0.0, 1.0)))); };
  const auto font = cv::FONT_HERSHEY_SIMPLEX;
  for (double e = llo; e <= lhi + 1e-9; e += 1) {
    const int y = py_loss(std::pow(10.0, e));
    cv::line(img, {left, y}, {W - right, y}, grid, 1);
    char buf[32];
    std::snprintf(buf, sizeof buf, "1e%+d", static_cast<int>(e));
    cv::putText(img, buf, {8, y + 5}, font, 0.45, axis, 1, cv::LINE_AA);
  }
  for (int i = 0; i <= 4; ++i) {
    const double c = i / 4.0;
    char buf[16];
    std::snprintf(buf, sizeof buf, "%.2f", c);
    cv::putText(img, buf, {W - right + 8, py_cos(c) + 5}, font, 0.45, axis, 1, cv::LINE_AA);
  }
  for (int i = 0; i <= 5; ++i) {
    const double s = max_step * i / 5.0;
    const int x = px(s);
    cv::line(img, {x, top}, {x, H - bottom}, grid, 1);
    cv::putText(img, std::to_string(static_cast<long>(std::lround(s))), {x - 15, H - bottom + 20}, font, 0.45, axis, 1,
                cv::LINE_AA);
  }
  cv::rectangle(img, {left, top}, {W - right, H - bottom}, axis, 1);
  int label_x = left + 10;
  for (const auto& s : series) {
    const cv::Scalar color(s.bgr[0], s.bgr[1], s.bgr[2]);
    bool have = false;
    cv::Point prev;
    for (const auto& [step, v] : s.points) {
      if (!std::isfinite(v) || (!s.right_axis && v <= 0)) continue;
      const cv::Point p(px(step), s.right_axis ? py_cos(v) : py_loss(v));
      if (have) cv::line(img, prev, p, color, 2, cv::LINE_AA);
      cv::circle(img, p, 2, color, -1, cv::LINE_AA);
      prev = p;
      have = true;
    }
    cv::putText(img, s.label, {label_x, top - 14}, font, 0.5, color, 1, cv::LINE_AA);
    int baseline = 0;
    label_x += cv::getTextSize(s.label, font, 0.5, 1, &baseline).width + 20;
  }
  cv::putText(img, "step", {left + pw / 2 - 15, H - 18}, font, 0.5, axis, 1, cv::LINE_AA);
  bool ok = false;
  try {
    ok = cv::imwrite(path, img);
  } catch (const cv::Exception& e) {
    throw Error(path + ": cannot write the plot: " + e.what());
  }
  if (!ok) throw Error(path + ": cannot write the plot");
}

}  // namespace relnwm::cli
