#include "robot/dds/ros_topics.hpp"

#include <dds/dds.h>

#include <cmath>

#include "engine/core/error.hpp"

namespace relnwm::robot::dds {

namespace {
bool finite(double v) { return std::isfinite(v); }
}  // namespace

engine::Pose2 pose_from_sport_state(const unitree_go_msg_dds__SportModeState_& s) {
  const double x = s.position[0], y = s.position[1], yaw = s.imu_state.rpy[2];
  if (!finite(x) || !finite(y) || !finite(yaw)) throw Error("SportModeState_: position or yaw is not finite");
  return {x, y, engine::wrap_angle(yaw)};
}

engine::Pose2 pose_from_odometry(const nav_msgs_msg_dds__Odometry_& o) {
  const auto& p = o.pose.pose.position;
  const auto& q = o.pose.pose.orientation;
  if (!finite(p.x) || !finite(p.y) || !finite(q.x) || !finite(q.y) || !finite(q.z) || !finite(q.w))
    throw Error("Odometry_: position or orientation is not finite");
  const double n = std::sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
  if (std::abs(n - 1.0) > 0.1) throw Error("Odometry_: orientation is not a unit quaternion (norm " + std::to_string(n) + ")");
  const double yaw = std::atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z));
  return {p.x, p.y, engine::wrap_angle(yaw)};
}

builtin_interfaces_msg_dds__Time_ ros_time_now() {
  const dds_time_t t = dds_time();
  return {static_cast<std::int32_t>(t / DDS_NSECS_IN_SEC), static_cast<std::uint32_t>(t % DDS_NSECS_IN_SEC)};
}

geometry_msgs_msg_dds__Quaternion_ yaw_quaternion(double yaw) {
  return {0.0, 0.0, std::sin(yaw / 2), std::cos(yaw / 2)};
}

void WaypointSequencer::set(std::vector<Waypoint> waypoints) {
  waypoints_ = std::move(waypoints);
  index_ = 0;
}

const Waypoint* WaypointSequencer::current(const engine::Pose2& robot) {
  if (waypoints_.empty()) return nullptr;
  // past the farthest-along waypoint within the radius (the robot may cut a corner)
  for (std::size_t i = index_; i + 1 < waypoints_.size(); ++i)
    if (std::hypot(waypoints_[i].pose.x - robot.x, waypoints_[i].pose.y - robot.y) < radius_) index_ = i + 1;
  return &waypoints_[index_];
}

}  // namespace relnwm::robot::dds
