// The offline NWM "trajectory prediction" planning evaluation (../shared/spec/nwm-protocol-facts.md
// §1.2 and §1.5, world-model.md §8): which samples a dataset split gives, their ground truth, the
// baselines and the aggregation of ATE / RPE. The command around it is `relnwm eval trajectory`
// (server/cli/cmd_eval.cpp); the protocol and formulas are written up in docs/evaluation.md.
//
//   auto samples = build_samples(trajectories, {.context = 4, .horizon = 8});   // curr = 3, 11, 19, ...
//   auto truth = ground_truth(poses, s.curr_time, 8);        // T_curr_{curr+k}, k = 1..8, metres
//   SampleErrors e = sample_errors(planned, truth);          // ATE / RPE in metres, no alignment
//   MethodSummary m = summarize("planner", errors, spacing); // mean and median, metres and units
#pragma once

#include <cstddef>
#include <span>
#include <string>
#include <vector>

#include "engine/se2.hpp"

namespace relnwm::eval {

/// The sample layout of NWM's navigation_eval.pkl (facts §1.2): `context` frames curr−context+1 …
/// curr, goal = frame curr + horizon, ground truth = the `horizon` poses after curr, and samples
/// `horizon` frames apart starting at curr = context − 1 (NWM: context 4, horizon 8 → 3 + 8k).
struct Protocol {
  int context = 4;
  int horizon = 8;
  int stride() const { return horizon; }
  int first() const { return context - 1; }
};

/// The curr_time values of a trajectory of `frames` frames: first() + k·stride() while the goal
/// frame exists, i.e. curr + horizon ≤ frames − 1. Empty when the trajectory is too short.
std::vector<int> sample_times(int frames, const Protocol& protocol);

struct TrajectoryFrames {
  std::string name;
  int frames = 0;
};

struct Sample {
  std::size_t index = 0;  // position in the full list of the split (seeds derive from it)
  std::size_t trajectory = 0;  // index into the list given to build_samples
  int curr_time = 0;
};

/// Every sample of the trajectories, in their order (give them sorted by name), curr ascending.
std::vector<Sample> build_samples(std::span<const TrajectoryFrames> trajectories, const Protocol& protocol);

/// A deterministic subset of n items of at most `max` (0: all): positions floor(i·n / max) for
/// i = 0 … max−1, spread evenly over the list and ascending. All of them when max ≥ n.
std::vector<std::size_t> spread_subset(std::size_t n, std::size_t max);

/// The `horizon` poses curr+1 … curr+horizon of a trajectory expressed in the frame of pose curr
/// (engine::between: x forward, y left), in the poses' unit. Throws relnwm::Error past the end.
std::vector<engine::Pose2> ground_truth(std::span<const engine::Pose2> poses, int curr, int horizon);

/// The actions that drive the recorded motion (spec §2): step k's displacement from pose curr+k to
/// curr+k+1 in the frame of the former, x and y divided by `spacing`, θ in radians wrapped;
/// [horizon, 3] row-major. Throws relnwm::Error past the end.
std::vector<float> true_actions(std::span<const engine::Pose2> poses, int curr, int horizon, double spacing);

/// Baseline "zero motion": every waypoint at the origin.
std::vector<engine::Pose2> zero_motion(int horizon);
/// Baseline "straight ahead": waypoint k at (k·step, 0), k = 1 … horizon.
std::vector<engine::Pose2> straight_ahead(int horizon, double step);
/// The mean distance between consecutive poses over every pair of every trajectory (the unit of
/// the poses); 0 when there is no pair.
double mean_step_length(std::span<const std::vector<engine::Pose2>> trajectories);

/// One sample's errors against its ground truth, in the poses' unit (metres here): ATE = RMSE of
/// the positions, RPE = RMSE of the consecutive-displacement errors (engine::ate_rmse / rpe_rmse).
struct SampleErrors {
  double ate = 0;
  double rpe = 0;
};
SampleErrors sample_errors(std::span<const engine::Pose2> estimate, std::span<const engine::Pose2> truth);

struct Stats {
  double mean = 0;
  double median = 0;
};
/// Arithmetic mean (NWM's global_avg) and median (the mean of the middle two for an even count).
Stats stats(std::vector<double> values);

/// A method's (the planner's, a baseline's) errors over the samples, in metres and in units
/// (metres / metric_waypoint_spacing).
struct MethodSummary {
  std::string name;
  std::string description;
  std::size_t samples = 0;
  Stats ate_m, rpe_m, ate_units, rpe_units;
};
MethodSummary summarize(std::string name, std::string description, std::span<const SampleErrors> errors_m,
                        double metric_waypoint_spacing);

/// The Markdown table of the methods: one row each, ATE and RPE mean (median) in units and metres.
std::string markdown_table(std::span<const MethodSummary> methods);

}  // namespace relnwm::eval
