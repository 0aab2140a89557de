// The motion layer's waypoint follower for a holonomic base (the G1's loco API takes vx, vy, ω):
// pure pursuit of a look-ahead point on the planned waypoints at the planned pace, within speed and
// acceleration limits. Pure: the caller brings the odometry and the clock (robot/dds/dds_link runs
// it at 20 Hz into SetVelocity). Every velocity leaves through clamp_velocity, whatever came in.
//
//   WaypointFollower f(config);
//   f.set_path(waypoints);                       // odometry frame, link clock
//   Velocity v = f.step(pose, now, 0.05);        // robot frame: x forward, y left, ω counter-clockwise
//   f.set_velocity({0.3, 0, 0}, now + 0.3);     // or driven by hand, for at most 0.3 s
#pragma once

#include <vector>

#include "engine/se2.hpp"
#include "robot/frame.hpp"

namespace relnwm::robot {

struct VelocityLimits {
  double max_forward_mps = 0.8;
  double max_backward_mps = 0.3;
  double max_lateral_mps = 0.3;
  double max_yaw_rate_rps = 1.0;
  double max_linear_accel = 1.0;  // m/s², on the planar velocity
  double max_yaw_accel = 2.0;     // rad/s²
  template <class V>
  void visit(V& v) {
    v("max_forward_mps", max_forward_mps, "forward speed limit (m/s)");
    v("max_backward_mps", max_backward_mps, "backward speed limit (m/s)");
    v("max_lateral_mps", max_lateral_mps, "sideways speed limit either way (m/s)");
    v("max_yaw_rate_rps", max_yaw_rate_rps, "yaw rate limit either way (rad/s)");
    v("max_linear_accel", max_linear_accel, "limit on the change of the planar velocity (m/s^2)");
    v("max_yaw_accel", max_yaw_accel, "limit on the change of the yaw rate (rad/s^2)");
  }
  void validate() const;
};

struct Velocity {
  double vx = 0, vy = 0, omega = 0;
};

/// Within the limits: a non-finite command becomes zero; the planar velocity is scaled down as a
/// whole (its direction kept) until forward/backward and lateral fit; ω is clipped.
Velocity clamp_velocity(const Velocity& v, const VelocityLimits& limits);

struct FollowerConfig {
  VelocityLimits limits;
  double lookahead_m = 0.4;        // pursue the first waypoint at least this far away (or the last)
  double min_horizon_s = 0.25;     // never plan to reach the look-ahead point sooner than this
  double goal_tolerance_m = 0.05;  // at the last waypoint within this (and the heading below): stand
  double yaw_tolerance_rad = 0.05;
  template <class V>
  void visit(V& v) {
    v("limits", limits, "speed and acceleration limits, applied to every command");
    v("lookahead_m", lookahead_m, "pure pursuit look-ahead distance (m)");
    v("min_horizon_s", min_horizon_s, "shortest time in which the look-ahead point is to be reached (s)");
    v("goal_tolerance_m", goal_tolerance_m, "distance to the last waypoint at which the base stands (m)");
    v("yaw_tolerance_rad", yaw_tolerance_rad, "heading error to the last waypoint at which the base stands (rad)");
  }
  void validate() const;
};

class WaypointFollower {
 public:
  explicit WaypointFollower(FollowerConfig config);
  /// New waypoints (odometry frame, the link's clock); the commanded velocity carries over so the
  /// acceleration limit holds across plans.
  void set_path(std::vector<Waypoint> waypoints);
  /// No more waypoints: the next steps ramp down to standstill.
  void clear();
  bool has_path() const { return !waypoints_.empty(); }
  /// Driving by hand: command `v` (robot frame; clamped, and reached within the acceleration
  /// limits) until `until` on the link's clock, then stop at once (a stop command, as the G1's
  /// StopMove: its controller brakes); a newer call renews it. Replaces the path; set_path() and
  /// clear() end it. A zero `v` is a stop now.
  void set_velocity(const Velocity& v, double until);
  bool driving() const { return driving_; }
  /// Following waypoints or driving: step() has something to command.
  bool active() const { return has_path() || driving_; }
  /// The velocity to command now, `dt` after the previous step.
  Velocity step(const engine::Pose2& pose, double now, double dt);
  /// The last commanded velocity.
  const Velocity& last() const { return last_; }
  /// Forget the commanded velocity (the robot was stopped by other means).
  void reset_velocity() { last_ = {}; }
  const FollowerConfig& config() const { return config_; }

 private:
  FollowerConfig config_;
  std::vector<Waypoint> waypoints_;
  std::size_t index_ = 0;
  Velocity last_;
  bool driving_ = false;
  Velocity drive_;
  double drive_until_ = 0;
};

}  // namespace relnwm::robot
