// Closed-loop image-goal navigation in the simulator (issue 4 §4, spec §8): episodes in worlds of
// seeds that training never saw, driven by the same Navigator the server runs, through the same
// motion layer (the WaypointFollower of the G1 link) at the control rate. Simulated time runs on
// while the planner thinks (`clock`): by the plan's measured compute time times a factor (a slower
// or faster onboard computer), by a fixed latency (repeatable), or not at all (`frozen`, a
// diagnostic: a robot that stops the world while it plans).
//
//   NavigateEvalConfig cfg;                         // sim, navigator, goal distances, step limit
//   EpisodeResult r = run_episode(cfg, encoder, model, episode_seed(seed, i), i);
//   NavigateSummary s = summarize(results);
#pragma once

#include <array>
#include <cstdint>
#include <string_view>
#include <utility>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "robot/safety_filter.hpp"
#include "robot/sim/simulator.hpp"
#include "robot/waypoint_follower.hpp"
#include "server/navigator.hpp"
#include "server/plan_executor.hpp"

namespace relnwm::server {

/// Which way the goal photo looks: along the shortest free path where it arrives (the view a robot
/// has on walking there, as in a recorded trajectory's later frame), or a uniformly random heading
/// (the goal may face a wall the path never looks at).
enum class GoalHeading { path, random };
constexpr std::array<std::pair<GoalHeading, std::string_view>, 2> enum_table(GoalHeading) {
  return {{{GoalHeading::path, "path"}, {GoalHeading::random, "random"}}};
}

struct NavigateEvalConfig {
  robot::sim::SimConfig sim;
  NavigatorConfig navigator;
  double min_goal_path_m = 2.0;  // the goal's shortest free path from the start
  double max_goal_path_m = 5.0;
  double success_radius_m = 1.0;  // declared arrival within this distance of the goal counts
  int max_steps = 240;            // camera periods (0.25 s) before the episode fails
  double goal_clearance_m = 0.4;  // goal poses keep this far from obstacles
  GoalHeading goal_heading = GoalHeading::path;
  bool goal_in_view = false;  // diagnostic: a goal in straight, free line of sight, the start facing it
  PlanClock clock = PlanClock::measured;  // how simulated time runs while the planner thinks
  double latency_factor = 1.0;            // measured: latency = factor × the plan's compute time
  double fixed_latency_s = 1.0;           // fixed: every plan takes this long
  double control_hz = 20.0;               // the follower's rate (the DDS link's)
  robot::FollowerConfig follower;         // the motion layer
  robot::SafetyConfig safety;             // the scan-based filter after it (robot/safety_filter.hpp)

  template <class V>
  void visit(V& v) {
    v("sim", sim, "the simulator (worlds, robot, camera)");
    v("navigator", navigator, "the navigator, as the server runs it");
    v("min_goal_path_m", min_goal_path_m, "shortest collision-free path from start to goal, lower bound (m)");
    v("max_goal_path_m", max_goal_path_m, "... upper bound (m)");
    v("success_radius_m", success_radius_m, "declared arrival within this distance of the goal is a success (m)");
    v("max_steps", max_steps, "camera periods (0.25 s of simulated time) before an episode fails");
    v("goal_clearance_m", goal_clearance_m, "goal poses keep at least this distance to obstacles (m)");
    v("goal_heading", goal_heading,
      "the goal photo looks along the shortest path's last metre (path) or any way (random)");
    v("goal_in_view", goal_in_view,
      "diagnostic: only goals on a free straight line from the start, the start turned to see it (within the "
      "camera's field of view less 10 degrees each side)");
    v("clock", clock,
      "simulated time while the planner thinks: measured (runs on by latency_factor x the plan's compute time), fixed "
      "(by fixed_latency_s), frozen (stands still: a diagnostic)");
    v("latency_factor", latency_factor, "clock measured: latency = this x the plan's measured compute time (a slower computer: > 1)");
    v("fixed_latency_s", fixed_latency_s, "clock fixed: the latency of every plan (s)");
    v("control_hz", control_hz, "rate of the waypoint follower and of the odometry (Hz)");
    v("follower", follower, "the waypoint follower that drives the base (the G1 link's motion layer)");
    v("safety", safety, "the range-scan safety filter between the follower and the base (enabled: false for the old behaviour)");
  }
  void validate() const;
};

struct EpisodeResult {
  int index = 0;
  std::uint64_t world_seed = 0;
  std::string family;
  robot::sim::Pose2 start, goal, final_pose;
  double shortest_path_m = 0;  // geodesic on the occupancy grid, robot radius inflated
  bool goal_in_sight = false;  // a straight line from the start to the goal crosses no obstacle (the start look-around can see it)
  double path_m = 0;           // executed
  double time_s = 0;           // simulated seconds until the episode ended
  double final_distance_m = 0;
  double closest_distance_m = 0;  // the path's closest pose to the goal
  bool reached = false;        // came within success_radius_m at some step (declared or not)
  double reached_path_m = 0;   // the path executed until then (0 when never)
  bool arrived = false;        // the navigator declared arrival
  bool success = false;        // arrived within success_radius_m
  double spl = 0;
  int steps = 0;
  int collisions = 0;
  int plans = 0;
  double mean_plan_ms = 0;
  double mean_latency_s = 0;   // simulated seconds from a plan's start until its waypoints were sent
  int plan_extensions = 0;     // the path extended for a slow plan
  double still_ratio = 0;      // share of the time navigating that the robot stood still
  std::array<double, 5> phase_s{};  // seconds in each navigator phase (scan turn plan verify explore)
  // the navigator's own cost (wall clock): its ticks less the plans computed in them (a worker's on
  // the server), and of that the memory's work; per encoded frame
  double loop_ms = 0, memory_ms = 0;
  int frames = 0;
  int arrival_rejections = 0;  // candidate arrivals the verification turned down
  std::string end_reason;  // the navigator's reason, or "step limit"
  std::vector<robot::sim::Pose2> path;  // poses every 0.25 s
};

/// Success by where the goal was: in sight of the start (a straight free line) or out of it.
struct GoalSplit {
  int episodes = 0;
  double success_rate = 0;
  double spl = 0;
  int never_within_2m = 0;
};

struct NavigateSummary {
  int episodes = 0;
  double success_rate = 0;
  double spl = 0;
  double success_rate_2m = 0;         // arrival declared within 2 m
  int never_within_2m = 0;            // episodes whose path never came within 2 m of the goal
  int collisions = 0;                 // contacts begun, all episodes
  double collisions_per_episode = 0;
  int episodes_with_collisions = 0;
  double mean_plan_ms = 0;
  double mean_latency_s = 0;
  double still_ratio = 0;  // mean over episodes
  std::array<double, 5> phase_share{};  // the share of all navigating time in each phase
  double loop_ms_per_frame = 0, memory_ms_per_frame = 0;  // the navigator's loop without plans, and the memory in it
  double memory_share = 0;                                // memory_ms / loop_ms
  double mean_final_distance_m = 0;
  double mean_time_s = 0;  // simulated, until arrival, a stop or the step limit
  double mean_path_m = 0;  // executed
  GoalSplit in_sight, out_of_sight;
  int false_arrivals = 0;      // arrival declared outside the success radius
  int arrival_rejections = 0;  // candidates the verification turned down, all episodes
  // What a perfect arrival test would make of the same paths: the share that came within the
  // success radius, and the SPL had they stopped there. An episode ended by a false arrival counts
  // as it went. Separates the navigation's failures from the arrival test's.
  double reached_rate = 0;
  double reached_spl = 0;
};

/// The world seed of episode i of an evaluation seeded with `seed`: a hash disjoint in practice
/// from the dataset generator's (different stream tag), so evaluation worlds are unseen.
std::uint64_t episode_seed(std::uint64_t seed, int episode);

/// One episode's record as in the results' "records" (and the resume journal), and back; the
/// reader throws on a missing or mistyped field.
config::Json episode_json(const EpisodeResult& e);
EpisodeResult episode_from_json(const config::Json& j);

/// Runs one episode in the world of `world_seed`. Throws relnwm::Error when the world has no goal
/// at the requested distance.
EpisodeResult run_episode(const NavigateEvalConfig& config, const engine::VitEncoder& encoder,
                          const engine::WorldModel& model, std::uint64_t world_seed, int index,
                          std::optional<Recognizer> recognizer = std::nullopt);

/// Sets closest_distance_m, reached and reached_path_m from the episode's path and goal.
void measure_approach(EpisodeResult& episode, double success_radius_m);

NavigateSummary summarize(const std::vector<EpisodeResult>& episodes);

/// JSON of the summary, the config and one record per episode.
config::Json navigate_json(const NavigateEvalConfig& config, const NavigateSummary& summary,
                           const std::vector<EpisodeResult>& episodes);
/// The Markdown summary table.
std::string navigate_markdown(const NavigateSummary& summary, const std::vector<EpisodeResult>& episodes);
/// A top-down PNG of one episode: the world, the executed path, the start (green) and the goal (red).
void write_episode_png(const std::string& path, const NavigateEvalConfig& config, const EpisodeResult& episode);

}  // namespace relnwm::server
