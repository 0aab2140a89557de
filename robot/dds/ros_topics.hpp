// Conversions between the robot link's planar poses and the DDS messages it reads and writes
// (dds-interop.md §2.4, §3.3), and the FALCO-style waypoint sequencer (§4). No threads here.
#pragma once

#include <string>
#include <vector>

#include "engine/se2.hpp"
#include "geometry_msgs.h"
#include "nav_msgs.h"
#include "robot/frame.hpp"
#include "unitree_go.h"

namespace relnwm::robot::dds {

/// The base's planar pose from the G1's odometry: position[0..1] and the yaw of imu_state.rpy.
/// Throws relnwm::Error when a value is not finite.
engine::Pose2 pose_from_sport_state(const unitree_go_msg_dds__SportModeState_& s);
/// The planar pose of a nav_msgs/Odometry (yaw from the orientation quaternion). Throws when a
/// value is not finite or the quaternion is not unit length (±10 %).
engine::Pose2 pose_from_odometry(const nav_msgs_msg_dds__Odometry_& o);

/// builtin_interfaces/Time of the wall clock now (ROS stamps are system time).
builtin_interfaces_msg_dds__Time_ ros_time_now();

/// A yaw as a quaternion about z (x, y, z, w).
geometry_msgs_msg_dds__Quaternion_ yaw_quaternion(double yaw);

/// Which of the planned waypoints a local planner should head for: the one after the farthest-along
/// waypoint within `advance_radius_m` of the robot, never going back (the CMU waypoint example's
/// rule: the next waypoint once within 0.5 m). The last one is kept once reached.
class WaypointSequencer {
 public:
  explicit WaypointSequencer(double advance_radius_m = 0.5) : radius_(advance_radius_m) {}
  void set(std::vector<Waypoint> waypoints);
  void clear() { waypoints_.clear(); index_ = 0; }
  /// Advances past reached waypoints; null when there are none.
  const Waypoint* current(const engine::Pose2& robot);
  const std::vector<Waypoint>& waypoints() const { return waypoints_; }

 private:
  double radius_;
  std::vector<Waypoint> waypoints_;
  std::size_t index_ = 0;
};

}  // namespace relnwm::robot::dds
