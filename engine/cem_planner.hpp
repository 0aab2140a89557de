// The cross-entropy-method planner of ../shared/spec/world-model.md §7, independent of the world
// model: candidates are scored through an energy callback (in practice: batched rollouts and the
// cosine energy against the goal state).
//
//   PlannerConfig cfg = ...;                 // from JSON
//   cfg = fit_to_model(cfg, model_config);   // the model's units and time step (world_model.hpp)
//   CemPlanner planner(cfg);
//   Plan p = planner.plan(energy_fn);        // p.best_trajectory[k]: pose after step k+1, metres
//   send(p.best_trajectory[0..execute_steps));
//   planner.executed(execute_steps);         // warm start: the next plan begins where this one goes on
//
// Actions are spec §2's (x, y, θ) per-step displacements in the robot frame, x and y in normalised
// units (metres / metric_waypoint_spacing), θ in radians. Everything the planner returns in metres
// is marked so.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <span>
#include <string_view>
#include <utility>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/se2.hpp"

namespace relnwm::engine {

/// What CEM searches over: an independent (x, y, θ) per step, or one (x, y, θ) repeated over the
/// horizon (NWM's planner: constant-velocity arcs).
enum class Parameterization { per_step, constant };
constexpr std::array<std::pair<Parameterization, std::string_view>, 2> enum_table(Parameterization) {
  return {{{Parameterization::per_step, "per_step"}, {Parameterization::constant, "constant"}}};
}

/// How per-step energies become a candidate's energy: the last step only (the paper), or the
/// uniform mean over all H steps (DINO-WM's "all"; equal weights, so `all` is on the same scale).
enum class EnergyMode { last, all };
constexpr std::array<std::pair<EnergyMode, std::string_view>, 2> enum_table(EnergyMode) {
  return {{{EnergyMode::last, "last"}, {EnergyMode::all, "all"}}};
}

struct PlannerConfig {
  int samples = 120;
  int iterations = 3;
  int horizon = 8;
  int elites = 12;
  Parameterization parameterization = Parameterization::per_step;
  EnergyMode energy = EnergyMode::last;
  std::vector<double> init_std = {0.3, 0.1, 0.1};  // x, y (normalised), θ (rad)
  double min_std = 0.01;
  std::uint64_t seed = 0;
  bool warm_start = true;
  double max_forward_mps = 0.8;
  double max_backward_mps = 0.0;  // a forward-looking camera cannot see where reversing leads
  double max_lateral_mps = 0.3;
  double max_yaw_rate_rps = 1.0;
  double step_seconds = 0.25;
  double metric_waypoint_spacing = 1.0;

  template <class V>
  void visit(V& v) {
    v("samples", samples, "candidates per iteration (sample 0 is the current mean)");
    v("iterations", iterations, "CEM iterations per plan");
    v("horizon", horizon, "steps per candidate (one step = step_seconds)");
    v("elites", elites, "lowest-energy candidates that refit the Gaussian");
    v("parameterization", parameterization, "per_step | constant (one (x, y, theta) repeated, as NWM)");
    v("energy", energy, "last (energy of the last step) | all (uniform mean over all steps)");
    v("init_std", init_std, "initial std of x, y (normalised units) and theta (rad) at each plan");
    v("min_std", min_std, "floor of every std after a refit (normalised units / rad)");
    v("seed", seed, "random seed; plan k of a planner uses the stream (seed, k)");
    v("warm_start", warm_start, "start from the previous mean shifted by the executed steps");
    v("max_forward_mps", max_forward_mps, "robot limit: forward speed (m/s)");
    v("max_backward_mps", max_backward_mps, "robot limit: backward speed (m/s); 0 = never reverse");
    v("max_lateral_mps", max_lateral_mps, "robot limit: sideways speed either way (m/s)");
    v("max_yaw_rate_rps", max_yaw_rate_rps, "robot limit: yaw rate either way (rad/s)");
    v("step_seconds", step_seconds, "duration of one action step (s); set to 1 / the world model's frame_rate_hz");
    v("metric_waypoint_spacing", metric_waypoint_spacing,
      "metres per normalised unit of x, y; set from the world model's file");
  }
  /// Throws relnwm::Error naming the first invalid field.
  void validate() const;
};

/// Per-step energies of a batch of candidates.
///   actions:  [samples, H, 3] row-major, normalised, every one within the planner's bounds.
///   energies: [samples, H] row-major, to be filled: energies[s·H + h] is the energy of candidate s
///             after step h+1 (lower is better). In `energy = last` mode only h = H−1 is read and
///             the rest may be left unwritten. Every value read must be finite, else plan() throws.
/// Called once per iteration with the same buffers' sizes; it may throw (plan() passes it on).
using EnergyFn = std::function<void(std::span<const float> actions, int samples, std::span<float> energies)>;

struct PlanTimings {
  double sampling_ms = 0;  // drawing and clipping candidates, all iterations
  double energy_ms = 0;    // inside the callback, all iterations
  double refit_ms = 0;     // reduction, elite selection, mean/std refit, all iterations
  double total_ms = 0;     // the whole plan() call, output assembly included
};

/// One plan. Trajectories hold H poses T_plan_k, k = 1..H, in metres and radians in the robot frame
/// at plan time; the origin is excluded, so pose [k] is where the robot is after step k+1 (the
/// first `execute_steps` poses are the waypoints).
struct Plan {
  int horizon = 0;
  int samples = 0;
  int iterations = 0;
  std::vector<float> best_actions;         // [H, 3] normalised: the lowest-energy candidate seen
  std::vector<Pose2> best_actions_metric;  // [H] the same per-step displacements in metres / rad
  std::vector<Pose2> best_trajectory;      // [H]
  float best_energy = 0;
  std::vector<float> candidate_actions;       // final iteration: [S, H, 3] normalised
  std::vector<Pose2> candidate_trajectories;  // final iteration: [S, H], row s = candidate s
  std::vector<float> candidate_energies;      // final iteration: [S] (reduced by the energy mode)
  PlanTimings timings;
};

/// CEM over a diagonal Gaussian of the H·3 (per_step) or 3 (constant) normalised action values.
/// Not thread-safe; one planner per navigator. Deterministic: plan k after construction or
/// reset() draws from Rng(seed, k), so equal configs and energies give equal plans.
class CemPlanner {
 public:
  explicit CemPlanner(PlannerConfig config);

  /// Runs `iterations` CEM iterations. A non-finite energy throws relnwm::Error naming the sample
  /// and the iteration; then no plan is returned and the planner's state is as before the call.
  /// `fixed` [c, 3] (normalised, c < horizon) are the first c actions of every candidate, not
  /// optimised: the steps the robot executes while the plan is computed (latency compensation,
  /// docs/design/navigator.md). They are clipped to the bounds; CEM searches the steps after them.
  Plan plan(const EnergyFn& energy, std::span<const float> fixed = {});

  /// The first `steps` actions of the last plan were executed: with warm start on, the mean moves
  /// forward by `steps` and the tail repeats the last step (constant: unchanged). Off: no effect.
  void executed(int steps);

  /// Back to the initial mean and plan counter 0 (a new goal or a teleport).
  void reset();

  const PlannerConfig& config() const { return config_; }
  /// The mean the next plan starts from: [H, 3] (per_step) or [3] (constant), normalised.
  std::span<const float> mean() const { return mean_; }
  /// Per-step bounds (x, y normalised, θ rad) from the robot limits; lower ≤ 0 ≤ upper.
  const std::array<float, 3>& lower_bound() const { return lo_; }
  const std::array<float, 3>& upper_bound() const { return hi_; }

 private:
  int dims() const { return static_cast<int>(mean_.size()); }
  void initial_mean(std::span<float> mean) const;

  PlannerConfig config_;
  std::array<float, 3> lo_{}, hi_{};
  std::vector<float> mean_;  // committed state between plans
  std::uint64_t plan_index_ = 0;
  // Work buffers, sized once.
  std::vector<float> work_mean_, work_std_;  // [P]
  std::vector<float> params_;                // [S, P]
  std::vector<float> actions_;               // [S, H, 3]
  std::vector<float> step_energies_;         // [S, H]
  std::vector<float> energies_;              // [S]
  std::vector<int> order_;                   // [S]
  std::vector<float> best_params_;           // [P]
};

}  // namespace relnwm::engine
