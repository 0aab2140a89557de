#include "robot/sim/explorer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "engine/core/error.hpp"

namespace relnwm::robot::sim {

namespace {

constexpr double kPi = 3.14159265358979323846;

double approach(double from, double to, double max_change) {
  return from + std::clamp(to - from, -max_change, max_change);
}

}  // namespace

void ExplorerConfig::validate() const {
  if (!(goal_clearance > 0)) throw Error("goal_clearance: must be > 0");
  if (!(min_goal_distance >= 0)) throw Error("min_goal_distance: must be >= 0");
  if (!(path_clearance > 0)) throw Error("path_clearance: must be > 0");
  if (!(lookahead > 0)) throw Error("lookahead: must be > 0");
  if (!(goal_tolerance > 0)) throw Error("goal_tolerance: must be > 0");
  if (!(min_cruise_mps > 0 && max_cruise_mps >= min_cruise_mps))
    throw Error("min_cruise_mps, max_cruise_mps: need 0 < min <= max");
  if (!(heading_gain > 0)) throw Error("heading_gain: must be > 0");
  if (!(turn_in_place_rad > 0 && turn_in_place_rad <= kPi)) throw Error("turn_in_place_rad: must be in (0, pi]");
  if (!(safety_margin >= 0)) throw Error("safety_margin: must be >= 0");
  if (!(noise_tau_s > 0)) throw Error("noise_tau_s: must be > 0");
  if (!(noise_vx >= 0 && noise_vy >= 0 && noise_wz >= 0)) throw Error("noise_vx, noise_vy, noise_wz: must be >= 0");
  if (!(look_around_per_min >= 0 && pause_per_min >= 0 && sidestep_per_min >= 0 && backstep_per_min >= 0))
    throw Error("behaviour rates: must be >= 0");
  if (!(stuck_seconds > 0 && max_goal_seconds > 0)) throw Error("stuck_seconds, max_goal_seconds: must be > 0");
}

std::string_view mode_name(Explorer::Mode m) {
  switch (m) {
    case Explorer::Mode::follow: return "follow";
    case Explorer::Mode::look_around: return "look_around";
    case Explorer::Mode::pause: return "pause";
    case Explorer::Mode::sidestep: return "sidestep";
    case Explorer::Mode::backstep: return "backstep";
  }
  return "?";
}

std::uint64_t dataset_world_seed(std::uint64_t seed, std::uint64_t index) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ull * (index + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

Explorer::Explorer(const ExplorerConfig& config, const RobotConfig& robot, const OccupancyGrid& grid, std::uint64_t seed)
    : cfg_(config), robot_(robot), grid_(&grid), rng_(seed, engine::Rng::stream_of("explorer")) {
  cfg_.validate();
  robot_.validate();
}

double Explorer::uniform(double lo, double hi) { return lo + (hi - lo) * static_cast<double>(rng_.uniform()); }

void Explorer::start(const Pose2& pose) {
  mode_ = Mode::follow;
  mode_left_s_ = 0;
  path_.clear();
  along_.clear();
  progress_ = 0;
  noise_ = {};
  stuck_time_s_ = 0;
  stuck_from_ = {pose.x, pose.y};
}

Command Explorer::clamp(Command c) const {
  c.vx = std::clamp(c.vx, -robot_.max_backward_mps, robot_.max_forward_mps);
  c.vy = std::clamp(c.vy, -robot_.max_lateral_mps, robot_.max_lateral_mps);
  c.wz = std::clamp(c.wz, -robot_.max_yaw_rate_rps, robot_.max_yaw_rate_rps);
  return c;
}

bool Explorer::new_goal(const Pose2& pose) {
  path_.clear();
  along_.clear();
  progress_ = 0;
  goal_time_s_ = 0;
  stuck_time_s_ = 0;
  stuck_from_ = {pose.x, pose.y};
  // near a wall (after a sidestep, say) the start cell may lack the path's clearance: relax it
  const double radii[3] = {cfg_.path_clearance, std::min(cfg_.path_clearance, robot_.radius + 0.05), robot_.radius};
  std::vector<Point> best;
  for (int attempt = 0; attempt < 12; ++attempt) {
    const Pose2 goal = grid_->sample_free_pose(rng_, cfg_.goal_clearance);
    std::vector<Point> p;
    for (double r : radii) {
      p = grid_->geodesic_path(pose.x, pose.y, goal.x, goal.y, r);
      if (!p.empty()) break;
    }
    if (p.empty()) continue;
    if (best.empty() || p.size() > best.size()) best = std::move(p);
    double length = 0;
    for (std::size_t i = 1; i < best.size(); ++i) length += std::hypot(best[i].x - best[i - 1].x, best[i].y - best[i - 1].y);
    if (length >= cfg_.min_goal_distance) break;
  }
  if (best.empty()) return false;
  path_ = std::move(best);
  along_.assign(path_.size(), 0.0);
  for (std::size_t i = 1; i < path_.size(); ++i)
    along_[i] = along_[i - 1] + std::hypot(path_[i].x - path_[i - 1].x, path_[i].y - path_[i - 1].y);
  cruise_ = uniform(cfg_.min_cruise_mps, std::min(cfg_.max_cruise_mps, robot_.max_forward_mps));
  ++stats_.goals;
  return true;
}

Command Explorer::follow(const Pose2& pose) {
  // the nearest path point, searched forwards from the last one (the path never doubles back)
  double best = std::numeric_limits<double>::infinity();
  const std::size_t end = std::min(path_.size(), progress_ + 60);
  for (std::size_t i = progress_; i < end; ++i) {
    const double d = std::hypot(path_[i].x - pose.x, path_[i].y - pose.y);
    if (d < best) best = d, progress_ = i;
  }
  // the lookahead point, but no farther than the straight line to it keeps the safety clearance:
  // cutting a doorway's corner is what brings the robot close to its jamb
  std::size_t target = std::min(progress_ + 1, path_.size() - 1);
  const double clear = robot_.radius + cfg_.safety_margin;
  for (std::size_t i = target + 1; i < path_.size() && along_[i - 1] - along_[progress_] < cfg_.lookahead; ++i) {
    const double lx = path_[i].x - pose.x, ly = path_[i].y - pose.y, len = std::hypot(lx, ly);
    bool visible = true;
    for (double t = 0.05; t < len && visible; t += 0.05) visible = grid_->clearance(pose.x + lx * t / len, pose.y + ly * t / len) >= clear;
    if (!visible) break;
    target = i;
  }
  const double dx = path_[target].x - pose.x, dy = path_[target].y - pose.y;
  const double c = std::cos(pose.yaw), s = std::sin(pose.yaw);
  const double fx = c * dx + s * dy, fy = -s * dx + c * dy;  // the target in the robot's frame
  const double alpha = std::atan2(fy, fx);
  const double to_goal = along_.back() - along_[progress_] + best;
  Command cmd;
  cmd.wz = cfg_.heading_gain * alpha;
  // full speed when aligned, none at turn_in_place_rad and beyond (then it turns on the spot), so
  // that it does not swing wide of the path
  const double cos_limit = std::cos(cfg_.turn_in_place_rad);
  const double align = std::max(0.0, (std::cos(alpha) - cos_limit) / (1 - cos_limit));
  // slower near the goal and where it is narrow (doorways, between furniture)
  const double room = std::clamp((grid_->clearance(pose.x, pose.y) - robot_.radius) / 0.25, 0.4, 1.0);
  cmd.vx = cruise_ * align * room * std::min(1.0, 0.3 + to_goal / 1.5);
  // a small sideways correction towards the nearest path point: pure pursuit alone cuts corners,
  // and at a doorway that is where the jamb is
  const double nx = path_[progress_].x - pose.x, ny = path_[progress_].y - pose.y;
  cmd.vy = std::clamp(1.0 * (-s * nx + c * ny), -0.1, 0.1);
  return cmd;
}

void Explorer::maybe_start_behaviour(double dt) {
  const double rates[4] = {cfg_.look_around_per_min, cfg_.pause_per_min, cfg_.sidestep_per_min, cfg_.backstep_per_min};
  const double total = rates[0] + rates[1] + rates[2] + rates[3];
  if (total <= 0) return;
  const double u = rng_.uniform();
  if (u >= total * dt / 60.0) return;
  double pick = uniform(0, total);
  int which = 0;
  while (which < 3 && pick >= rates[which]) pick -= rates[which++];
  const double sign = rng_.uniform() < 0.5f ? -1.0 : 1.0;
  behaviour_cmd_ = {};
  switch (which) {
    case 0: {
      mode_ = Mode::look_around;
      const double rate = uniform(0.4, robot_.max_yaw_rate_rps);
      const double angle = uniform(kPi / 3, 1.5 * kPi);
      behaviour_cmd_.wz = sign * rate;
      mode_left_s_ = angle / rate;
      ++stats_.look_arounds;
      break;
    }
    case 1:
      mode_ = Mode::pause;
      mode_left_s_ = uniform(0.5, 2.0);
      ++stats_.pauses;
      break;
    case 2: {
      mode_ = Mode::sidestep;
      behaviour_cmd_.vy = sign * uniform(0.1, robot_.max_lateral_mps);
      behaviour_cmd_.vx = uniform(-0.05, 0.2);
      behaviour_cmd_.wz = uniform(-0.2, 0.2);
      mode_left_s_ = uniform(0.5, 1.5);
      ++stats_.sidesteps;
      break;
    }
    default: {
      mode_ = Mode::backstep;
      behaviour_cmd_.vx = -uniform(0.1, robot_.max_backward_mps);
      behaviour_cmd_.vy = uniform(-0.08, 0.08);
      behaviour_cmd_.wz = uniform(-0.3, 0.3);
      mode_left_s_ = uniform(0.5, 1.5);
      ++stats_.backsteps;
      break;
    }
  }
}

double Explorer::predicted_clearance(const Pose2& pose, const Command& current, const Command& cmd, double dt) const {
  constexpr double h = 0.05;
  const double dv = robot_.max_linear_accel * h, dw = robot_.max_yaw_accel * h;
  double x = pose.x, y = pose.y, yaw = pose.yaw, vx = current.vx, vy = current.vy, wz = current.wz;
  double least = grid_->clearance(x, y);
  // the command for dt, then braking until at rest (at most 2 s)
  for (double t = 0; t < dt + 2.0; t += h) {
    const bool braking = t >= dt;
    vx = approach(vx, braking ? 0.0 : cmd.vx, dv);
    vy = approach(vy, braking ? 0.0 : cmd.vy, dv);
    wz = approach(wz, braking ? 0.0 : cmd.wz, dw);
    const double c = std::cos(yaw), s = std::sin(yaw);
    x += (c * vx - s * vy) * h;
    y += (s * vx + c * vy) * h;
    yaw += wz * h;
    least = std::min(least, grid_->clearance(x, y));
    if (braking && vx == 0 && vy == 0) break;
  }
  return least;
}

Command Explorer::next(const Pose2& pose, const Command& current, double dt) {
  goal_time_s_ += dt;
  if (mode_ == Mode::follow) {
    stuck_time_s_ += dt;
  } else {  // a behaviour stands still on purpose
    stuck_time_s_ = 0;
    stuck_from_ = {pose.x, pose.y};
  }
  if (stuck_time_s_ >= cfg_.stuck_seconds) {
    const bool moved = std::hypot(pose.x - stuck_from_.x, pose.y - stuck_from_.y) >= 0.3;
    if (!moved && mode_ == Mode::follow && !path_.empty()) {
      ++stats_.goals_dropped;
      path_.clear();
    }
    stuck_time_s_ = 0;
    stuck_from_ = {pose.x, pose.y};
  }
  if (!path_.empty()) {
    const bool reached = std::hypot(path_.back().x - pose.x, path_.back().y - pose.y) < cfg_.goal_tolerance;
    if (reached) ++stats_.goals_reached;
    else if (goal_time_s_ > cfg_.max_goal_seconds) ++stats_.goals_dropped;
    if (reached || goal_time_s_ > cfg_.max_goal_seconds) path_.clear();
  }
  // a behaviour may have pushed the robot off the path: plan again from here
  if (!path_.empty() && mode_ == Mode::follow &&
      std::hypot(path_[progress_].x - pose.x, path_[progress_].y - pose.y) > 1.0) {
    const auto goal = path_.back();
    std::vector<Point> p;
    for (double r : {cfg_.path_clearance, robot_.radius}) {
      p = grid_->geodesic_path(pose.x, pose.y, goal.x, goal.y, r);
      if (!p.empty()) break;
    }
    path_ = std::move(p);
    along_.assign(path_.size(), 0.0);
    for (std::size_t i = 1; i < path_.size(); ++i)
      along_[i] = along_[i - 1] + std::hypot(path_[i].x - path_[i - 1].x, path_[i].y - path_[i - 1].y);
    progress_ = 0;
  }
  if (path_.empty() && !new_goal(pose)) {
    // nowhere reachable from here (boxed in): look around in place, the only safe motion
    return clamp({0, 0, 0.5});
  }

  if (mode_ != Mode::follow) {
    mode_left_s_ -= dt;
    if (mode_left_s_ <= 0) mode_ = Mode::follow;
  }
  if (mode_ == Mode::follow) maybe_start_behaviour(dt);

  // the perturbations evolve every step, so that they are smooth across behaviours
  const double a = std::exp(-dt / cfg_.noise_tau_s), b = std::sqrt(1 - a * a);
  const double n0 = rng_.normal();
  noise_.vx = a * noise_.vx + b * cfg_.noise_vx * n0;
  const double n1 = rng_.normal();
  noise_.vy = a * noise_.vy + b * cfg_.noise_vy * n1;
  const double n2 = rng_.normal();
  noise_.wz = a * noise_.wz + b * cfg_.noise_wz * n2;

  Command cmd;
  if (mode_ == Mode::follow) {
    cmd = follow(pose);
    cmd.vx += noise_.vx;
    cmd.vy += noise_.vy;
    cmd.wz += noise_.wz;
  } else {
    cmd = behaviour_cmd_;
    if (mode_ != Mode::pause) cmd.wz += 0.5 * noise_.wz;
  }
  cmd = clamp(cmd);

  // safety: keep radius + margin of clearance; closer than that, lose at most a little more (the
  // grid's cells make the clearance jump) down to 3 cm beyond the radius, never below what it is now
  const double now = grid_->clearance(pose.x, pose.y);
  const double keep =
      std::min(now, std::max(robot_.radius + 0.03, std::min(robot_.radius + cfg_.safety_margin, now - 0.03)));
  for (double scale : {1.0, 0.6, 0.3}) {
    Command c = cmd;
    c.vx *= scale;
    c.vy *= scale;
    if (predicted_clearance(pose, current, c, dt) >= keep) {
      if (scale < 1.0) ++stats_.safety_slowdowns;
      return c;
    }
  }
  // blocked: a behaviour ends; following steps slowly towards the path a little ahead (whose
  // clearance is larger) if that is safe, else stands and turns towards it
  ++stats_.safety_stops;
  mode_ = Mode::follow;
  const double c = std::cos(pose.yaw), s = std::sin(pose.yaw);
  for (const std::size_t i : {progress_ + 4, progress_ + 1, progress_}) {
    const Point& to = path_[std::min(path_.size() - 1, i)];
    const double wx = to.x - pose.x, wy = to.y - pose.y;
    const double fx = c * wx + s * wy, fy = -s * wx + c * wy, d = std::hypot(fx, fy);
    if (d < 0.03) continue;
    const Command step = clamp({0.12 * fx / d, 0.12 * fy / d, cmd.wz});
    if (predicted_clearance(pose, current, step, dt) >= std::min(keep, now) - 0.01) return step;
  }
  return {0, 0, cmd.wz};
}

}  // namespace relnwm::robot::sim
