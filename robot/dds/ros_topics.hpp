// Conversions between the robot link's planar poses and the DDS messages it reads and writes
// (dds-interop.md §2.4, §3.3), and the FALCO-style waypoint sequencer (§4). No threads here.
#pragma once

#include <string>
#include <vector>

#include "engine/se2.hpp"
#include "geometry_msgs.h"
#include "nav_msgs.h"
#include "robot/dds/dds_config.hpp"
#include "robot/frame.hpp"
#include "sensor_msgs.h"
#include "unitree_go.h"

namespace relnwm::robot::dds {

/// The base's planar pose from the G1's odometry: position[0..1] and the yaw of imu_state.rpy.
/// Throws relnwm::Error when a value is not finite.
engine::Pose2 pose_from_sport_state(const unitree_go_msg_dds__SportModeState_& s);
/// The planar pose of a nav_msgs/Odometry (yaw from the orientation quaternion). Throws when a
/// value is not finite or the quaternion is not unit length (±10 %).
engine::Pose2 pose_from_odometry(const nav_msgs_msg_dds__Odometry_& o);

/// A point cloud's obstacles as a range scan around the robot at `T_odom_robot` (used when the
/// cloud is registered in the odometry frame): the points with z in [z_min, z_max] within
/// range_max, the nearest per beam (angle_min −π, `beams` beams over 360°; no return: infinity).
/// x, y, z must be FLOAT32 or FLOAT64 fields, little-endian. Throws relnwm::Error saying what is
/// wrong with a malformed cloud (missing field, sizes that do not add up, non-finite pose).
Scan scan_from_cloud(const sensor_msgs_msg_dds__PointCloud2_& cloud, const engine::Pose2& T_odom_robot, const ScanConfig& config);

/// The cloud of a scan's returns (the simulator peer's /registered_scan): one point per finite
/// beam at each of `heights`, in the odometry frame of `T_odom_robot` (registered) or the robot's:
/// x, y, z per point (FLOAT32 fields at offsets 0, 4, 8 of a 12-byte point).
std::vector<float> cloud_points(const Scan& scan, const engine::Pose2& T_odom_robot, bool registered,
                                const std::vector<double>& heights);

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
