// The MuJoCo simulator: a procedural world (world.hpp), a G1-like holonomic base driven by
// robot-frame velocity commands with speed and acceleration limits, collisions through MuJoCo
// contacts, and a chest camera rendered headless with OSMesa. MuJoCo and OSMesa headers stay in
// simulator.cpp.
//
//   SimConfig cfg;                               // from JSON: config::from_json<SimConfig>(j, "sim")
//   Simulator sim(cfg, /*seed=*/42);             // generates the world, places the robot at a free pose
//   sim.step(0.25, {.vx = 0.5, .wz = 0.2});      // simulated seconds, robot-frame command
//   Pose2 p = sim.pose();                        // ground truth
//   Frame f = sim.render();                      // the chest camera, RGB 8-bit, top row first
//   Frame goal = sim.render_at({3, 2, 1.57});    // the camera at another pose; the robot stays
//
// A Simulator owns an OpenGL (OSMesa) context; use it from one thread at a time.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "robot/frame.hpp"
#include "robot/image_io.hpp"
#include "robot/sim/world.hpp"

namespace relnwm::robot::sim {

/// The base's collider and limits. Defaults: a G1 walking, as the planner's robot limits.
struct RobotConfig {
  double radius = 0.25;
  double body_height = 1.3;
  double mass = 35.0;
  double max_forward_mps = 0.8;
  double max_backward_mps = 0.3;
  double max_lateral_mps = 0.3;
  double max_yaw_rate_rps = 1.0;
  double max_linear_accel = 1.0;
  double max_yaw_accel = 2.0;

  template <class V>
  void visit(V& v) {
    v("radius", radius, "collider (capsule) radius (m)");
    v("body_height", body_height, "collider height (m)");
    v("mass", mass, "kg");
    v("max_forward_mps", max_forward_mps, "forward speed limit (m/s)");
    v("max_backward_mps", max_backward_mps, "backward speed limit (m/s)");
    v("max_lateral_mps", max_lateral_mps, "sideways speed limit either way (m/s)");
    v("max_yaw_rate_rps", max_yaw_rate_rps, "yaw rate limit either way (rad/s)");
    v("max_linear_accel", max_linear_accel, "limit on the change of the commanded planar velocity (m/s^2)");
    v("max_yaw_accel", max_yaw_accel, "limit on the change of the commanded yaw rate (rad/s^2)");
  }
  void validate() const;
};

struct CameraConfig {
  double height = 1.0;
  double pitch_deg = 0.0;
  double hfov_deg = 90.0;
  double forward = 0.15;
  int width = 224;
  int height_px = 224;
  int samples = 4;

  template <class V>
  void visit(V& v) {
    v("height", height, "camera height above the floor (m)");
    v("pitch_deg", pitch_deg, "downward tilt (degrees; negative looks up)");
    v("hfov_deg", hfov_deg, "horizontal field of view (degrees)");
    v("forward", forward, "camera ahead of the body's centre (m)");
    v("width", width, "image width (pixels)");
    v("height_px", height_px, "image height (pixels)");
    v("samples", samples, "multisample anti-aliasing samples (0 = off, ~3x faster to render)");
  }
  void validate() const;
};

/// The range scan standing for the G1's LiDAR: horizontal rays from the base's axis at a few
/// heights against the world's geometry (walls, furniture: what the collider meets), the nearest
/// return per bearing.
struct ScanConfig {
  int beams = 180;  // over 360°
  double range_max = 8;
  std::vector<double> heights = {0.1, 0.5, 1.0};
  template <class V>
  void visit(V& v) {
    v("beams", beams, "rays over 360 degrees");
    v("range_max", range_max, "the farthest return (m)");
    v("heights", heights, "ray heights above the floor; the nearest return per bearing (m)");
  }
};

struct SimConfig {
  WorldConfig world;
  RobotConfig robot;
  CameraConfig camera;
  ScanConfig scan;
  double timestep = 0.01;
  double start_clearance = 0.4;

  template <class V>
  void visit(V& v) {
    v("world", world, "procedural world");
    v("robot", robot, "base collider and limits");
    v("camera", camera, "chest camera");
    v("scan", scan, "the range scan (the LiDAR's stand-in)");
    v("timestep", timestep, "physics step (s)");
    v("start_clearance", start_clearance, "clearance of the sampled start pose (m)");
  }
  void validate() const;
};

/// A robot-frame velocity command: forward, left (m/s), counter-clockwise yaw rate (rad/s).
struct Command {
  double vx = 0, vy = 0, wz = 0;
};

/// An 8-bit RGB frame, interleaved, top row first.
struct Frame {
  int width = 0;
  int height = 0;
  std::vector<std::uint8_t> rgb;
};

/// The frame as the engine's float image in [0, 1].
RgbImage to_rgb_image(const Frame& frame);

/// The complete MJCF document: the world's assets and bodies, the robot and its camera.
std::string model_xml(const World& world, const SimConfig& config);

class Simulator {
 public:
  /// Generates the world of `seed` and starts at a pose sampled from it (seed-determined).
  Simulator(const SimConfig& config, std::uint64_t seed);
  /// Uses a given world and start pose.
  Simulator(const SimConfig& config, World world, const Pose2& start);
  ~Simulator();
  Simulator(const Simulator&) = delete;
  Simulator& operator=(const Simulator&) = delete;

  /// Advances simulated time by dt seconds (whole physics steps; a remainder carries over) under
  /// `command`, clamped to the limits; the commanded velocity changes at most at the acceleration
  /// limits.
  void step(double dt_seconds, const Command& command);
  /// Puts the robot at `pose` at rest (commanded velocity zero).
  void reset(const Pose2& pose);

  Pose2 pose() const;
  /// The robot-frame velocity the base is tracking (after clamping and acceleration limits).
  Command commanded() const;
  /// The measured robot-frame velocity.
  Command velocity() const;
  double time() const;
  /// The range scan at the current pose (config.scan; robot frame, stamped with time()).
  robot::Scan scan() const;
  /// Times a contact between the robot and the world began (touching walls or furniture).
  int collisions() const;
  /// Simulated seconds spent in contact.
  double contact_seconds() const;
  bool in_contact() const;

  Frame render();
  Frame render_at(const Pose2& pose);

  const World& world() const;
  const SimConfig& config() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace relnwm::robot::sim
