// What every robot link hands the navigator: camera frames and poses stamped on one clock (seconds
// on the steady clock since the link's epoch), and the waypoints it is asked to follow.
#pragma once

#include <chrono>
#include <cstdint>
#include <vector>

#include "engine/se2.hpp"
#include "robot/image_io.hpp"

namespace relnwm::robot {

/// Seconds on the steady clock since `epoch`: the one time base of the robot link and the navigator.
inline double seconds_since(std::chrono::steady_clock::time_point epoch) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - epoch).count();
}

struct StampedFrame {
  RgbImage image;
  std::vector<std::uint8_t> rgb8;  // the same frame, 8-bit (for JPEG streams)
  double stamp = 0;
};

/// A planar range scan in the robot frame (sensor_msgs/LaserScan's fields): beam i looks along
/// angle_min + i * angle_step (0 ahead, counter-clockwise); a range that is not finite or beyond
/// range_max saw nothing. The simulator's comes from rays against the world's geometry, a G1's
/// from its LiDAR (robot/safety_filter.hpp uses it).
struct Scan {
  double stamp = 0;  // the link's clock
  double angle_min = 0;
  double angle_step = 0;
  double range_max = 0;
  std::vector<float> ranges;
};

/// A pose the robot should reach at time t (seconds, the link's clock), odometry frame.
struct Waypoint {
  double t = 0;
  engine::Pose2 pose;
};

}  // namespace relnwm::robot
