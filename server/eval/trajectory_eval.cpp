#include "server/eval/trajectory_eval.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>

#include "engine/core/error.hpp"

namespace relnwm::eval {

std::vector<int> sample_times(int frames, const Protocol& protocol) {
  if (protocol.context < 1 || protocol.horizon < 1)
    throw Error("trajectory eval: context and horizon must be >= 1");
  std::vector<int> times;
  for (int curr = protocol.first(); curr + protocol.horizon <= frames - 1; curr += protocol.stride()) times.push_back(curr);
  return times;
}

std::vector<Sample> build_samples(std::span<const TrajectoryFrames> trajectories, const Protocol& protocol) {
  std::vector<Sample> out;
  for (std::size_t t = 0; t < trajectories.size(); ++t)
    for (int curr : sample_times(trajectories[t].frames, protocol)) out.push_back({out.size(), t, curr});
  return out;
}

std::vector<std::size_t> spread_subset(std::size_t n, std::size_t max) {
  std::vector<std::size_t> out;
  if (max == 0 || max >= n) {
    for (std::size_t i = 0; i < n; ++i) out.push_back(i);
    return out;
  }
  for (std::size_t i = 0; i < max; ++i) out.push_back(i * n / max);  // strictly ascending since max < n
  return out;
}

std::vector<engine::Pose2> ground_truth(std::span<const engine::Pose2> poses, int curr, int horizon) {
  if (curr < 0 || horizon < 1 || static_cast<std::size_t>(curr) + horizon >= poses.size())
    throw Error("trajectory eval: ground truth of frames " + std::to_string(curr) + ".." + std::to_string(curr + horizon) +
                " of a trajectory of " + std::to_string(poses.size()) + " poses");
  std::vector<engine::Pose2> out;
  for (int k = 1; k <= horizon; ++k) out.push_back(engine::between(poses[curr], poses[curr + k]));
  return out;
}

std::vector<float> true_actions(std::span<const engine::Pose2> poses, int curr, int horizon, double spacing) {
  ground_truth(poses, curr, horizon);  // the same bounds check
  std::vector<float> out;
  for (int k = 0; k < horizon; ++k) {
    const engine::Pose2 d = engine::between(poses[curr + k], poses[curr + k + 1]);
    out.push_back(static_cast<float>(d.x / spacing));
    out.push_back(static_cast<float>(d.y / spacing));
    out.push_back(static_cast<float>(std::remainder(d.theta, 2 * std::numbers::pi)));
  }
  return out;
}

std::vector<engine::Pose2> zero_motion(int horizon) { return std::vector<engine::Pose2>(horizon); }

std::vector<engine::Pose2> straight_ahead(int horizon, double step) {
  std::vector<engine::Pose2> out;
  for (int k = 1; k <= horizon; ++k) out.push_back({k * step, 0.0, 0.0});
  return out;
}

double mean_step_length(std::span<const std::vector<engine::Pose2>> trajectories) {
  double sum = 0;
  std::size_t n = 0;
  for (const auto& t : trajectories)
    for (std::size_t i = 0; i + 1 < t.size(); ++i, ++n) sum += std::hypot(t[i + 1].x - t[i].x, t[i + 1].y - t[i].y);
  return n ? sum / static_cast<double>(n) : 0.0;
}

SampleErrors sample_errors(std::span<const engine::Pose2> estimate, std::span<const engine::Pose2> truth) {
  return {engine::ate_rmse(estimate, truth), engine::rpe_rmse(estimate, truth)};
}

Stats stats(std::vector<double> v) {
  if (v.empty()) return {};
  double sum = 0;
  for (double x : v) sum += x;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return {sum / static_cast<double>(n), n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2])};
}

MethodSummary summarize(std::string name, std::string description, std::span<const SampleErrors> errors_m,
                        double spacing) {
  if (!(spacing > 0)) throw Error("trajectory eval: metric_waypoint_spacing must be > 0");
  std::vector<double> ate, rpe, ate_u, rpe_u;
  for (const auto& e : errors_m) {
    ate.push_back(e.ate), rpe.push_back(e.rpe), ate_u.push_back(e.ate / spacing), rpe_u.push_back(e.rpe / spacing);
  }
  return {std::move(name), std::move(description), errors_m.size(), stats(ate), stats(rpe), stats(ate_u), stats(rpe_u)};
}

std::string markdown_table(std::span<const MethodSummary> methods) {
  std::string s =
      "| method | samples | ATE [units] | RPE [units] | ATE [m] | RPE [m] |\n"
      "|---|---|---|---|---|---|\n";
  char buf[512];
  for (const auto& m : methods) {
    std::snprintf(buf, sizeof buf, "| %s | %zu | %.3f (%.3f) | %.3f (%.3f) | %.3f (%.3f) | %.3f (%.3f) |\n",
                  m.name.c_str(), m.samples, m.ate_units.mean, m.ate_units.median, m.rpe_units.mean, m.rpe_units.median,
                  m.ate_m.mean, m.ate_m.median, m.rpe_m.mean, m.rpe_m.median);
    s += buf;
  }
  return s;
}

}  // namespace relnwm::eval
