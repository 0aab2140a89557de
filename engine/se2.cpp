#include "engine/se2.hpp"

#include <cmath>
#include <numbers>

#include "engine/core/error.hpp"

namespace relnwm::engine {

double wrap_angle(double radians) {
  constexpr double pi = std::numbers::pi;
  double r = radians - 2.0 * pi * std::floor((radians + pi) / (2.0 * pi));
  // Rounding can land a hair outside the interval, or exactly on its open end.
  if (r < -pi) r += 2.0 * pi;
  if (r >= pi) r -= 2.0 * pi;
  return r;
}

Pose2 compose(const Pose2& T_a_b, const Pose2& T_b_c) {
  const double c = std::cos(T_a_b.theta), s = std::sin(T_a_b.theta);
  return {T_a_b.x + c * T_b_c.x - s * T_b_c.y, T_a_b.y + s * T_b_c.x + c * T_b_c.y,
          wrap_angle(T_a_b.theta + T_b_c.theta)};
}

Pose2 inverse(const Pose2& T_a_b) {
  const double c = std::cos(T_a_b.theta), s = std::sin(T_a_b.theta);
  return {-c * T_a_b.x - s * T_a_b.y, s * T_a_b.x - c * T_a_b.y, wrap_angle(-T_a_b.theta)};
}

Pose2 between(const Pose2& T_w_a, const Pose2& T_w_b) { return compose(inverse(T_w_a), T_w_b); }

void integrate(const Pose2& T_w_start, std::span<const Pose2> deltas, std::span<Pose2> out) {
  RELNWM_DEMAND(out.size() == deltas.size());
  Pose2 T_w_k = T_w_start;
  for (std::size_t k = 0; k < deltas.size(); ++k) out[k] = T_w_k = compose(T_w_k, deltas[k]);
}

std::vector<Pose2> integrate(const Pose2& T_w_start, std::span<const Pose2> deltas) {
  std::vector<Pose2> out(deltas.size());
  integrate(T_w_start, deltas, out);
  return out;
}

double ate_rmse(std::span<const Pose2> estimate, std::span<const Pose2> reference) {
  if (estimate.size() != reference.size() || estimate.empty())
    throw Error("ATE: trajectories of " + std::to_string(estimate.size()) + " and " +
                std::to_string(reference.size()) + " poses (need equal, non-zero lengths)");
  double sum = 0.0;
  for (std::size_t i = 0; i < estimate.size(); ++i) {
    const double dx = estimate[i].x - reference[i].x, dy = estimate[i].y - reference[i].y;
    sum += dx * dx + dy * dy;
  }
  return std::sqrt(sum / static_cast<double>(estimate.size()));
}

double rpe_rmse(std::span<const Pose2> estimate, std::span<const Pose2> reference) {
  if (estimate.size() != reference.size() || estimate.size() < 2)
    throw Error("RPE: trajectories of " + std::to_string(estimate.size()) + " and " +
                std::to_string(reference.size()) + " poses (need equal lengths of at least 2)");
  double sum = 0.0;
  for (std::size_t i = 0; i + 1 < estimate.size(); ++i) {
    const double dx = (estimate[i + 1].x - estimate[i].x) - (reference[i + 1].x - reference[i].x);
    const double dy = (estimate[i + 1].y - estimate[i].y) - (reference[i + 1].y - reference[i].y);
    sum += dx * dx + dy * dy;
  }
  return std::sqrt(sum / static_cast<double>(estimate.size() - 1));
}

}  // namespace relnwm::engine
