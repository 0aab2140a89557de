// A collision-aware exploration policy for recording world-model training data in the simulator:
// random free goal points reached along geodesic paths by a pure-pursuit controller, with smooth
// random perturbations (Ornstein-Uhlenbeck noise on vx, vy, wz), a random cruise speed per goal and
// occasional random behaviours (look around in place, pause, short sidesteps and backward steps),
// every command passed through a safety filter that predicts the motion (and a stop after it) on the
// occupancy grid and slows or stops the translation before the clearance gets too small.
//
//   Explorer ex(ExplorerConfig{}, sim.config().robot, sim.world().grid, seed);
//   ex.start(sim.pose());
//   for (...) { sim.step(0.25, ex.next(sim.pose(), sim.commanded(), 0.25)); }
//
// Deterministic: the same seed, config, grid and pose sequence give the same commands (engine::Rng,
// one draw per statement, so no argument-evaluation order is involved). The controller uses libm's
// trigonometry, so other machines may differ in the last bits, as MuJoCo's physics may anyway.
#pragma once

#include <cstdint>
#include <string_view>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/rng.hpp"
#include "robot/sim/occupancy.hpp"
#include "robot/sim/simulator.hpp"

namespace relnwm::robot::sim {

struct ExplorerConfig {
  double goal_clearance = 0.5;
  double min_goal_distance = 2.0;
  double path_clearance = 0.4;
  double lookahead = 0.6;
  double goal_tolerance = 0.4;
  double min_cruise_mps = 0.3;
  double max_cruise_mps = 0.8;
  double heading_gain = 2.0;
  double turn_in_place_rad = 1.0;
  double safety_margin = 0.1;
  double noise_tau_s = 1.0;
  double noise_vx = 0.08;
  double noise_vy = 0.06;
  double noise_wz = 0.2;
  double look_around_per_min = 0.8;
  double pause_per_min = 0.6;
  double sidestep_per_min = 1.5;
  double backstep_per_min = 2.0;
  double stuck_seconds = 6.0;
  double max_goal_seconds = 60.0;

  template <class V>
  void visit(V& v) {
    v("goal_clearance", goal_clearance, "clearance of sampled goal points (m)");
    v("min_goal_distance", min_goal_distance, "preferred least geodesic distance to a new goal (m)");
    v("path_clearance", path_clearance, "clearance the geodesic path keeps (m; falls back to the robot's radius)");
    v("lookahead", lookahead, "pure-pursuit lookahead along the path (m)");
    v("goal_tolerance", goal_tolerance, "a goal closer than this is reached (m)");
    v("min_cruise_mps", min_cruise_mps, "least cruise speed, drawn per goal (m/s)");
    v("max_cruise_mps", max_cruise_mps, "greatest cruise speed, drawn per goal (m/s; clamped to the robot's limit)");
    v("heading_gain", heading_gain, "yaw rate per radian of heading error (1/s)");
    v("turn_in_place_rad", turn_in_place_rad, "heading error beyond which the robot turns in place (rad)");
    v("safety_margin", safety_margin, "clearance beyond the robot's radius the safety filter keeps (m)");
    v("noise_tau_s", noise_tau_s, "correlation time of the Ornstein-Uhlenbeck perturbations (s)");
    v("noise_vx", noise_vx, "stationary std of the forward perturbation (m/s)");
    v("noise_vy", noise_vy, "stationary std of the lateral perturbation (m/s)");
    v("noise_wz", noise_wz, "stationary std of the yaw-rate perturbation (rad/s)");
    v("look_around_per_min", look_around_per_min, "rate of turning in place to look around (per minute)");
    v("pause_per_min", pause_per_min, "rate of pauses (per minute)");
    v("sidestep_per_min", sidestep_per_min, "rate of short lateral steps (per minute)");
    v("backstep_per_min", backstep_per_min, "rate of short backward steps (per minute)");
    v("stuck_seconds", stuck_seconds, "a goal is dropped when the robot moved < 0.3 m in this time (s)");
    v("max_goal_seconds", max_goal_seconds, "a goal is dropped after this time (s)");
  }
  void validate() const;
};

/// What the policy did, counted over its lifetime.
struct ExplorerStats {
  int goals = 0;            // goals chosen
  int goals_reached = 0;
  int goals_dropped = 0;    // stuck, timed out or unreachable
  int safety_slowdowns = 0; // steps whose translation the safety filter scaled down
  int safety_stops = 0;     // steps it blocked (then: a slow step towards the path, or standing)
  int look_arounds = 0, pauses = 0, sidesteps = 0, backsteps = 0;
};

class Explorer {
 public:
  enum class Mode { follow, look_around, pause, sidestep, backstep };

  /// `grid` must outlive the explorer.
  Explorer(const ExplorerConfig& config, const RobotConfig& robot, const OccupancyGrid& grid, std::uint64_t seed);

  /// A new trajectory from `pose`: forgets the goal, the perturbations and any behaviour (the random
  /// sequence goes on).
  void start(const Pose2& pose);
  /// The command for the next `dt` seconds at `pose`, given the velocity the base tracks now.
  /// Within the robot's limits.
  Command next(const Pose2& pose, const Command& current, double dt);

  Mode mode() const { return mode_; }
  const std::vector<Point>& path() const { return path_; }
  const ExplorerStats& stats() const { return stats_; }

 private:
  bool new_goal(const Pose2& pose);
  Command follow(const Pose2& pose);
  void maybe_start_behaviour(double dt);
  // The smallest clearance along the motion: `cmd` for dt (from `current` at the acceleration
  // limits), then braking to rest.
  double predicted_clearance(const Pose2& pose, const Command& current, const Command& cmd, double dt) const;
  Command clamp(Command c) const;
  double uniform(double lo, double hi);

  ExplorerConfig cfg_;
  RobotConfig robot_;
  const OccupancyGrid* grid_;
  engine::Rng rng_;
  ExplorerStats stats_;

  Mode mode_ = Mode::follow;
  double mode_left_s_ = 0;     // behaviour time left
  Command behaviour_cmd_;
  std::vector<Point> path_;    // to the goal; empty: choose one
  std::vector<double> along_;  // cumulative length at each path point
  std::size_t progress_ = 0;   // index of the path point nearest the robot
  double cruise_ = 0.5;
  double goal_time_s_ = 0;
  double stuck_time_s_ = 0;
  Point stuck_from_;
  Command noise_;
};

std::string_view mode_name(Explorer::Mode m);

/// The seed of world `index` of a generated dataset with seed `seed`: SplitMix64's finaliser of
/// seed + 0x9E3779B97F4A7C15 * (index + 1) (docs/datasets.md).
std::uint64_t dataset_world_seed(std::uint64_t seed, std::uint64_t index);

}  // namespace relnwm::robot::sim
