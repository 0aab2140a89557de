#include "robot/dds/ros_topics.hpp"

#include <dds/dds.h>

#include <cmath>
#include <cstring>
#include <limits>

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

Scan scan_from_cloud(const sensor_msgs_msg_dds__PointCloud2_& c, const engine::Pose2& T, const ScanConfig& cfg) {
  if (!std::isfinite(T.x) || !std::isfinite(T.y) || !std::isfinite(T.theta)) throw Error("point cloud: the robot's pose is not finite");
  if (c.is_bigendian) throw Error("point cloud: big-endian data is not supported");
  int off[3] = {-1, -1, -1}, type[3] = {0, 0, 0};
  for (std::uint32_t i = 0; i < c.fields._length; ++i) {
    const auto& f = c.fields._buffer[i];
    const std::string name = f.name ? f.name : "";
    const int k = name == "x" ? 0 : name == "y" ? 1 : name == "z" ? 2 : -1;
    if (k < 0) continue;
    if (f.datatype != 7 && f.datatype != 8)
      throw Error("point cloud: field " + name + " has datatype " + std::to_string(f.datatype) + " (FLOAT32 7 or FLOAT64 8 expected)");
    off[k] = static_cast<int>(f.offset);
    type[k] = f.datatype;
  }
  for (int k = 0; k < 3; ++k)
    if (off[k] < 0) throw Error(std::string("point cloud: no field ") + "xyz"[k]);
  for (int k = 0; k < 3; ++k)
    if (static_cast<std::uint64_t>(off[k]) + (type[k] == 7 ? 4 : 8) > c.point_step)
      throw Error(std::string("point cloud: field ") + "xyz"[k] + " lies beyond point_step " + std::to_string(c.point_step));
  if (static_cast<std::uint64_t>(c.point_step) * c.width > c.row_step)
    throw Error("point cloud: row_step " + std::to_string(c.row_step) + " is shorter than width x point_step");
  if (static_cast<std::uint64_t>(c.row_step) * c.height > c.data._length)
    throw Error("point cloud: " + std::to_string(c.data._length) + " data bytes, the header needs " +
                std::to_string(static_cast<std::uint64_t>(c.row_step) * c.height));
  Scan s;
  s.angle_min = -M_PI;
  s.angle_step = 2 * M_PI / cfg.beams;
  s.range_max = cfg.range_max;
  s.ranges.assign(static_cast<std::size_t>(cfg.beams), std::numeric_limits<float>::infinity());
  auto value = [&](const std::uint8_t* p, int k) {
    if (type[k] == 7) {
      float v;
      std::memcpy(&v, p + off[k], 4);
      return static_cast<double>(v);
    }
    double v;
    std::memcpy(&v, p + off[k], 8);
    return v;
  };
  const double cs = std::cos(T.theta), sn = std::sin(T.theta);
  for (std::uint32_t r = 0; r < c.height; ++r)
    for (std::uint32_t i = 0; i < c.width; ++i) {
      const std::uint8_t* p = c.data._buffer + static_cast<std::size_t>(r) * c.row_step + static_cast<std::size_t>(i) * c.point_step;
      const double x = value(p, 0), y = value(p, 1), z = value(p, 2);
      if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z) || z < cfg.z_min || z > cfg.z_max) continue;
      double bx = x, by = y;  // into the robot's frame
      if (cfg.registered) {
        const double dx = x - T.x, dy = y - T.y;
        bx = cs * dx + sn * dy, by = -sn * dx + cs * dy;
      }
      const double d = std::hypot(bx, by);
      if (d > cfg.range_max || d <= 1e-3) continue;
      // atan2 is in [-pi, pi]: the beam in [0, beams] (pi itself wraps to beam 0, which also looks back)
      const int beam = static_cast<int>((std::atan2(by, bx) - s.angle_min) / s.angle_step) % cfg.beams;
      auto& slot = s.ranges[static_cast<std::size_t>(beam)];
      slot = std::min(slot, static_cast<float>(d));
    }
  return s;
}

std::vector<float> cloud_points(const Scan& scan, const engine::Pose2& T, bool registered, const std::vector<double>& heights) {
  std::vector<float> out;
  const double cs = std::cos(T.theta), sn = std::sin(T.theta);
  for (std::size_t i = 0; i < scan.ranges.size(); ++i) {
    const double r = scan.ranges[i];
    if (!std::isfinite(r)) continue;
    const double a = scan.angle_min + static_cast<double>(i) * scan.angle_step;
    double x = r * std::cos(a), y = r * std::sin(a);
    if (registered) {
      const double wx = T.x + cs * x - sn * y, wy = T.y + sn * x + cs * y;
      x = wx, y = wy;
    }
    for (double h : heights) out.insert(out.end(), {static_cast<float>(x), static_cast<float>(y), static_cast<float>(h)});
  }
  return out;
}

}  // namespace relnwm::robot::dds
