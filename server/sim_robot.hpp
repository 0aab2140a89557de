// The embedded simulator as the robot (runtime mode `sim`, ARCHITECTURE.md): one thread owns the
// MuJoCo world and its OpenGL context, steps physics in real time under the velocity that the
// motion layer's WaypointFollower (the one the DDS link runs on a G1) commands toward the latest
// waypoints, and renders the chest camera at a fixed rate. Everything else reads the
// newest frame and pose (newest wins, nothing queues) and hands over waypoints.
//
//   SimRobot robot(sim_config, seed, {.camera_hz = 10});
//   robot.start();
//   if (auto f = robot.latest_frame()) ...;  robot.follow(waypoints);  robot.halt();
#pragma once

#include <atomic>
#include <deque>
#include <functional>
#include <future>
#include <chrono>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "robot/image_io.hpp"
#include "robot/robot_link.hpp"
#include "robot/safety_filter.hpp"
#include "robot/sim/simulator.hpp"
#include "robot/waypoint_follower.hpp"
#include "server/navigator.hpp"

namespace relnwm::server {

using robot::seconds_since;
using robot::StampedFrame;

struct SimRobotOptions {
  double camera_hz = 10.0;   // frames rendered per second of wall time
  double physics_hz = 50.0;  // control updates per second (each advances the physics by 1/physics_hz)
  robot::FollowerConfig follower;  // the motion layer, as on the G1
  robot::SafetyConfig safety;      // the scan-based filter after it (robot/safety_filter.hpp)
};

class SimRobot final : public robot::RobotLink {
 public:
  SimRobot(const robot::sim::SimConfig& config, std::uint64_t seed, SimRobotOptions options = {},
           std::chrono::steady_clock::time_point epoch = std::chrono::steady_clock::now());
  ~SimRobot() override;
  SimRobot(const SimRobot&) = delete;
  SimRobot& operator=(const SimRobot&) = delete;

  void start() override;
  void stop() override;

  std::shared_ptr<const StampedFrame> latest_frame() const override;
  std::optional<std::pair<engine::Pose2, double>> latest_pose() const override;
  std::shared_ptr<const robot::Scan> latest_scan() const override;
  /// Follow these waypoints (odometry frame, navigator clock) from now on.
  void follow(std::vector<Waypoint> waypoints) override;
  /// Stand still until the next follow().
  void halt() override;
  void drive(const robot::Velocity& v, double hold_s) override;
  nlohmann::json describe() const override;
  int collisions() const override { return collisions_.load(); }
  /// A view of a free place `min_m`..`max_m` of free path from the robot, rendered on the
  /// simulator's thread (it owns the OpenGL context): a goal photo for the demo. Throws
  /// relnwm::Error when the world has no such place.
  std::pair<engine::Pose2, robot::RgbImage> sample_goal_view(double min_m, double max_m, std::uint64_t seed,
                                                             std::optional<double> ahead_m = {});
  const robot::sim::World& world() const { return sim_->world(); }

 private:
  void loop();
  std::unique_ptr<robot::sim::Simulator> sim_;
  SimRobotOptions options_;
  std::chrono::steady_clock::time_point epoch_;
  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<int> collisions_{0};
  mutable std::mutex mu_;  // guards the members below
  std::shared_ptr<const StampedFrame> frame_;
  std::shared_ptr<const robot::Scan> scan_;  // taken with every camera frame
  std::optional<std::pair<engine::Pose2, double>> pose_;
  std::vector<Waypoint> waypoints_;
  std::optional<std::pair<robot::Velocity, double>> drive_;  // driven by hand: the velocity and until when
  bool new_path_ = false;  // waypoints_ or drive_ changed since the loop last took them
  std::deque<std::pair<std::function<void(robot::sim::Simulator&)>, std::promise<void>>> tasks_;  // under mu_
};

/// A view of a free place `min_m`..`max_m` of free path from `from` (or, with `ahead_m`, the view
/// that far straight ahead, facing the same way), rendered by `s`: a goal photo and its place
/// (world frame). Throws relnwm::Error when the world has no such place.
std::pair<engine::Pose2, robot::RgbImage> sample_goal_view(robot::sim::Simulator& s, const robot::sim::Pose2& from,
                                                           double min_m, double max_m, std::uint64_t seed,
                                                           std::optional<double> ahead_m = {});

/// The world of a `relnwm sim serve-dds` peer, rendered in the server (mode sim-dds): the same
/// config and seed give the same world and start pose on any machine, and the peer's odometry is
/// relative to that start, so the server can render goal views for a simulator in another process.
class SimViewRenderer {
 public:
  SimViewRenderer(const robot::sim::SimConfig& config, std::uint64_t seed);
  ~SimViewRenderer();
  /// As sample_goal_view, from the robot at `odom` (the peer's odometry frame); the place is
  /// returned in that frame too.
  std::pair<engine::Pose2, robot::RgbImage> sample_goal_view(const engine::Pose2& odom, double min_m, double max_m,
                                                             std::uint64_t seed, std::optional<double> ahead_m = {});

 private:
  std::mutex mu_;  // one render at a time
  std::unique_ptr<robot::sim::Simulator> sim_;
  robot::sim::Pose2 start_;
};

}  // namespace relnwm::server
