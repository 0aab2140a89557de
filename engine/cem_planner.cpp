#include "engine/cem_planner.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numbers>
#include <string>

#include "engine/rng.hpp"

namespace relnwm::engine {

namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

}  // namespace

void PlannerConfig::validate() const {
  auto positive = [](double v) { return v > 0 && std::isfinite(v); };
  auto non_negative = [](double v) { return v >= 0 && std::isfinite(v); };
  if (samples < 1) throw Error("samples: must be >= 1");
  if (iterations < 1) throw Error("iterations: must be >= 1");
  if (horizon < 1) throw Error("horizon: must be >= 1");
  if (elites < 1 || elites > samples) throw Error("elites: must be in [1, samples]");
  if (init_std.size() != 3) throw Error("init_std: must hold 3 values (x, y, theta)");
  for (double s : init_std)
    if (!non_negative(s)) throw Error("init_std: every value must be >= 0");
  if (!non_negative(min_std)) throw Error("min_std: must be >= 0");
  if (!positive(max_forward_mps)) throw Error("max_forward_mps: must be > 0");
  if (!non_negative(max_backward_mps)) throw Error("max_backward_mps: must be >= 0");
  if (!non_negative(max_lateral_mps)) throw Error("max_lateral_mps: must be >= 0");
  if (!non_negative(max_yaw_rate_rps)) throw Error("max_yaw_rate_rps: must be >= 0");
  if (!positive(step_seconds)) throw Error("step_seconds: must be > 0");
  if (!positive(metric_waypoint_spacing)) throw Error("metric_waypoint_spacing: must be > 0");
  // θ of an action lives in [-π, π); a larger per-step turn would alias.
  if (max_yaw_rate_rps * step_seconds >= std::numbers::pi)
    throw Error("max_yaw_rate_rps: times step_seconds must be < pi");
}

CemPlanner::CemPlanner(PlannerConfig config) : config_(std::move(config)) {
  config_.validate();
  const double dt = config_.step_seconds, unit = config_.metric_waypoint_spacing;
  lo_ = {static_cast<float>(-config_.max_backward_mps * dt / unit), static_cast<float>(-config_.max_lateral_mps * dt / unit),
         static_cast<float>(-config_.max_yaw_rate_rps * dt)};
  hi_ = {static_cast<float>(config_.max_forward_mps * dt / unit), static_cast<float>(config_.max_lateral_mps * dt / unit),
         static_cast<float>(config_.max_yaw_rate_rps * dt)};
  const int S = config_.samples, H = config_.horizon;
  const int P = config_.parameterization == Parameterization::constant ? 3 : 3 * H;
  mean_.resize(P);
  work_mean_.resize(P);
  work_std_.resize(P);
  best_params_.resize(P);
  params_.resize(static_cast<std::size_t>(S) * P);
  actions_.resize(static_cast<std::size_t>(S) * H * 3);
  step_energies_.resize(static_cast<std::size_t>(S) * H);
  energies_.resize(S);
  order_.resize(S);
  reset();
}

// The centre of the bounds box: half the forward range when reversing is barred, no turn.
void CemPlanner::initial_mean(std::span<float> mean) const {
  for (std::size_t i = 0; i < mean.size(); ++i) mean[i] = 0.5f * (lo_[i % 3] + hi_[i % 3]);
}

void CemPlanner::reset() {
  initial_mean(mean_);
  plan_index_ = 0;
}

void CemPlanner::executed(int steps) {
  if (steps < 0) throw Error("planner: executed steps must be >= 0, got " + std::to_string(steps));
  if (!config_.warm_start || config_.parameterization == Parameterization::constant || steps == 0) return;
  const int H = config_.horizon, shift = std::min(steps, H - 1);
  std::copy(mean_.begin() + 3 * shift, mean_.end(), mean_.begin());
  for (int h = H - shift; h < H; ++h)
    std::copy_n(mean_.begin() + 3 * (H - shift - 1), 3, mean_.begin() + 3 * h);
}

Plan CemPlanner::plan(const EnergyFn& energy, std::span<const float> fixed) {
  const auto t_plan = Clock::now();
  const int S = config_.samples, H = config_.horizon, K = config_.elites, P = dims();
  const bool constant = config_.parameterization == Parameterization::constant;
  if (fixed.size() % 3 != 0 || static_cast<int>(fixed.size() / 3) >= H)
    throw Error("planner: fixed actions must be [c, 3] with c < horizon " + std::to_string(H) + ", got " +
                std::to_string(fixed.size()) + " values");
  const int C = static_cast<int>(fixed.size() / 3);
  // per_step: the fixed steps' parameters are not searched (their mean is the fixed action, their
  // std 0); constant: the one searched action fills the steps after them
  const int p0 = constant ? 0 : 3 * C;
  std::array<float, 3> clipped{};
  Plan out;
  out.horizon = H;
  out.samples = S;
  out.iterations = config_.iterations;

  Rng rng(config_.seed, plan_index_);
  if (config_.warm_start)
    std::copy(mean_.begin(), mean_.end(), work_mean_.begin());
  else
    initial_mean(work_mean_);
  for (int p = 0; p < P; ++p) work_std_[p] = static_cast<float>(config_.init_std[p % 3]);
  for (int p = 0; p < p0; ++p) work_mean_[p] = std::clamp(fixed[p], lo_[p % 3], hi_[p % 3]), work_std_[p] = 0;
  float best_energy = 0;
  bool have_best = false;

  for (int it = 0; it < config_.iterations; ++it) {
    auto t0 = Clock::now();
    for (int s = 0; s < S; ++s) {
      float* x = &params_[static_cast<std::size_t>(s) * P];
      std::copy_n(work_mean_.begin(), p0, x);
      for (int p = p0; p < P; ++p) {
        const float v = s == 0 ? work_mean_[p] : work_mean_[p] + work_std_[p] * rng.normal();
        x[p] = std::clamp(v, lo_[p % 3], hi_[p % 3]);
      }
      float* a = &actions_[static_cast<std::size_t>(s) * H * 3];
      for (int h = 0; h < H; ++h) {
        const float* src = constant ? x : x + 3 * h;
        if (constant && h < C) {
          for (int i = 0; i < 3; ++i) clipped[i] = std::clamp(fixed[3 * h + i], lo_[i], hi_[i]);
          src = clipped.data();
        }
        std::copy_n(src, 3, a + 3 * h);
      }
    }
    out.timings.sampling_ms += ms_since(t0);

    t0 = Clock::now();
    energy(actions_, S, step_energies_);
    out.timings.energy_ms += ms_since(t0);

    t0 = Clock::now();
    for (int s = 0; s < S; ++s) {
      const float* e = &step_energies_[static_cast<std::size_t>(s) * H];
      double sum = 0;
      for (int h = config_.energy == EnergyMode::last ? H - 1 : 0; h < H; ++h) {
        if (!std::isfinite(e[h]))
          throw Error("planner: the energy callback returned " + std::to_string(e[h]) + " for sample " +
                      std::to_string(s) + " step " + std::to_string(h) + " at iteration " + std::to_string(it) +
                      "; no plan is made from non-finite energies");
        sum += e[h];
      }
      energies_[s] = config_.energy == EnergyMode::last ? e[H - 1] : static_cast<float>(sum / H);
    }
    for (int s = 0; s < S; ++s) order_[s] = s;
    // Ties go to the lower index, so the order never depends on the sort's implementation.
    std::partial_sort(order_.begin(), order_.begin() + K, order_.end(), [&](int a, int b) {
      return energies_[a] < energies_[b] || (energies_[a] == energies_[b] && a < b);
    });
    if (!have_best || energies_[order_[0]] < best_energy) {
      have_best = true;
      best_energy = energies_[order_[0]];
      std::copy_n(&params_[static_cast<std::size_t>(order_[0]) * P], P, best_params_.begin());
    }
    for (int p = p0; p < P; ++p) {
      double sum = 0, sq = 0;
      for (int k = 0; k < K; ++k) sum += params_[static_cast<std::size_t>(order_[k]) * P + p];
      const double m = sum / K;
      for (int k = 0; k < K; ++k) {
        const double d = params_[static_cast<std::size_t>(order_[k]) * P + p] - m;
        sq += d * d;
      }
      // The mean of clipped samples is inside the box; the clamp only guards against rounding.
      work_mean_[p] = std::clamp(static_cast<float>(m), lo_[p % 3], hi_[p % 3]);
      work_std_[p] = static_cast<float>(std::max(std::sqrt(sq / K), config_.min_std));
    }
    out.timings.refit_ms += ms_since(t0);
  }

  // Output: metric conversion and trajectories of the best and of the final iteration's candidates.
  const double unit = config_.metric_waypoint_spacing;
  auto to_metric = [unit](const float* a) { return Pose2{a[0] * unit, a[1] * unit, static_cast<double>(a[2])}; };
  out.best_energy = best_energy;
  out.best_actions.resize(static_cast<std::size_t>(H) * 3);
  for (int h = 0; h < H; ++h) std::copy_n(&best_params_[constant ? 0 : 3 * h], 3, &out.best_actions[3 * h]);
  for (int h = 0; constant && h < C; ++h)
    for (int i = 0; i < 3; ++i) out.best_actions[3 * h + i] = std::clamp(fixed[3 * h + i], lo_[i], hi_[i]);
  out.best_actions_metric.resize(H);
  for (int h = 0; h < H; ++h) out.best_actions_metric[h] = to_metric(&out.best_actions[3 * h]);
  out.best_trajectory = integrate({}, out.best_actions_metric);
  out.candidate_actions = actions_;
  out.candidate_energies = energies_;
  out.candidate_trajectories.resize(static_cast<std::size_t>(S) * H);
  for (int s = 0; s < S; ++s) {
    Pose2 T = {};
    for (int h = 0; h < H; ++h)
      out.candidate_trajectories[static_cast<std::size_t>(s) * H + h] = T =
          compose(T, to_metric(&actions_[(static_cast<std::size_t>(s) * H + h) * 3]));
  }

  if (config_.warm_start) std::copy(work_mean_.begin(), work_mean_.end(), mean_.begin());
  ++plan_index_;
  out.timings.total_ms = ms_since(t_plan);
  return out;
}

}  // namespace relnwm::engine
