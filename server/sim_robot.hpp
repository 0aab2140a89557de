// The embedded simulator as the robot (runtime mode `sim`, ARCHITECTURE.md): one thread owns the
// MuJoCo world and its OpenGL context, steps physics in real time under the velocity that follows
// the latest waypoints, and renders the chest camera at a fixed rate. Everything else reads the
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
#include "robot/sim/simulator.hpp"
#include "server/navigator.hpp"

namespace relnwm::server {

using robot::seconds_since;
using robot::StampedFrame;

struct SimRobotOptions {
  double camera_hz = 10.0;   // frames rendered per second of wall time
  double physics_hz = 50.0;  // control updates per second (each advances the physics by 1/physics_hz)
};

class SimRobot {
 public:
  SimRobot(const robot::sim::SimConfig& config, std::uint64_t seed, SimRobotOptions options = {},
           std::chrono::steady_clock::time_point epoch = std::chrono::steady_clock::now());
  ~SimRobot();
  SimRobot(const SimRobot&) = delete;
  SimRobot& operator=(const SimRobot&) = delete;

  void start();
  void stop();

  std::shared_ptr<const StampedFrame> latest_frame() const;
  std::optional<std::pair<engine::Pose2, double>> latest_pose() const;
  /// Follow these waypoints (odometry frame, navigator clock) from now on.
  void follow(std::vector<Waypoint> waypoints);
  /// Stand still until the next follow().
  void halt();
  int collisions() const { return collisions_.load(); }
  /// A view of a free place `min_m`..`max_m` of free path from the robot, rendered on the
  /// simulator's thread (it owns the OpenGL context): a goal photo for the demo. Throws
  /// relnwm::Error when the world has no such place.
  std::pair<engine::Pose2, robot::RgbImage> sample_goal_view(double min_m, double max_m, std::uint64_t seed);
  const robot::sim::World& world() const { return sim_->world(); }

 private:
  void loop();
  std::unique_ptr<robot::sim::Simulator> sim_;
  SimRobotOptions options_;
  std::chrono::steady_clock::time_point epoch_;
  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<int> collisions_{0};
  mutable std::mutex mu_;  // guards the three below
  std::shared_ptr<const StampedFrame> frame_;
  std::optional<std::pair<engine::Pose2, double>> pose_;
  std::vector<Waypoint> waypoints_;
  std::deque<std::pair<std::function<void(robot::sim::Simulator&)>, std::promise<void>>> tasks_;  // under mu_
};

}  // namespace relnwm::server
