#include "robot/waypoint_follower.hpp"

#include <algorithm>
#include <cmath>

#include "engine/core/error.hpp"

namespace relnwm::robot {

void VelocityLimits::validate() const {
  for (double v : {max_forward_mps, max_backward_mps, max_lateral_mps, max_yaw_rate_rps, max_linear_accel, max_yaw_accel})
    if (!(v >= 0 && std::isfinite(v))) throw Error("limits: every limit must be finite and >= 0");
}

void FollowerConfig::validate() const {
  limits.validate();
  if (!(lookahead_m > 0)) throw Error("follower.lookahead_m: must be > 0");
  if (!(min_horizon_s > 0)) throw Error("follower.min_horizon_s: must be > 0");
  if (!(goal_tolerance_m > 0) || !(yaw_tolerance_rad > 0)) throw Error("follower: tolerances must be > 0");
}

Velocity clamp_velocity(const Velocity& v, const VelocityLimits& l) {
  if (!std::isfinite(v.vx) || !std::isfinite(v.vy) || !std::isfinite(v.omega)) return {};
  double scale = 1.0;
  const double fwd = v.vx >= 0 ? l.max_forward_mps : l.max_backward_mps;
  if (std::abs(v.vx) > fwd) scale = std::min(scale, fwd / std::abs(v.vx));
  if (std::abs(v.vy) > l.max_lateral_mps) scale = std::min(scale, l.max_lateral_mps / std::abs(v.vy));
  return {v.vx * scale, v.vy * scale, std::clamp(v.omega, -l.max_yaw_rate_rps, l.max_yaw_rate_rps)};
}

WaypointFollower::WaypointFollower(FollowerConfig config) : config_(std::move(config)) { config_.validate(); }

void WaypointFollower::set_path(std::vector<Waypoint> waypoints) {
  waypoints_ = std::move(waypoints);
  index_ = 0;
  driving_ = false;
}

void WaypointFollower::clear() {
  waypoints_.clear();
  index_ = 0;
  driving_ = false;
}

void WaypointFollower::set_velocity(const Velocity& v, double until) {
  waypoints_.clear();
  index_ = 0;
  drive_ = clamp_velocity(v, config_.limits);
  driving_ = drive_.vx != 0 || drive_.vy != 0 || drive_.omega != 0;
  drive_until_ = until;
  if (!driving_) last_ = {};
}

Velocity WaypointFollower::step(const engine::Pose2& pose, double now, double dt) {
  Velocity want;
  if (driving_) {
    if (!(now < drive_until_)) {  // the dead-man: no renewal in time, stop now
      driving_ = false;
      last_ = {};
      return last_;
    }
    want = drive_;
  } else if (!waypoints_.empty()) {
    auto dist = [&](const Waypoint& w) { return std::hypot(w.pose.x - pose.x, w.pose.y - pose.y); };
    while (index_ + 1 < waypoints_.size() && dist(waypoints_[index_]) < config_.lookahead_m) ++index_;
    const Waypoint& target = waypoints_[index_];
    const engine::Pose2 d = engine::between(pose, target.pose);
    const bool last = index_ + 1 == waypoints_.size();
    if (!(last && std::hypot(d.x, d.y) < config_.goal_tolerance_m && std::abs(d.theta) < config_.yaw_tolerance_rad)) {
      const double horizon = std::max(target.t - now, config_.min_horizon_s);
      want = clamp_velocity({d.x / horizon, d.y / horizon, d.theta / horizon}, config_.limits);
    }
  }
  // Acceleration limits: the planar change as a vector, the yaw rate on its own.
  const double ax = want.vx - last_.vx, ay = want.vy - last_.vy, n = std::hypot(ax, ay);
  const double max_dv = config_.limits.max_linear_accel * std::max(dt, 0.0);
  const double k = n > max_dv ? max_dv / n : 1.0;
  const double max_dw = config_.limits.max_yaw_accel * std::max(dt, 0.0);
  Velocity next{last_.vx + ax * k, last_.vy + ay * k,
                last_.omega + std::clamp(want.omega - last_.omega, -max_dw, max_dw)};
  last_ = clamp_velocity(next, config_.limits);
  return last_;
}

}  // namespace relnwm::robot
