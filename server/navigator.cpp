#include "server/navigator.hpp"

#include <cstring>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <thread>

#include "engine/core/error.hpp"
#include "engine/preprocess.hpp"

namespace relnwm::server {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

int resolve_threads(int threads) {
  if (threads > 0) return threads;
  const unsigned n = std::thread::hardware_concurrency();
  return n == 0 ? 1 : static_cast<int>(n);
}

std::string seconds(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f s", s);
  return buf;
}

}  // namespace

void NavigatorConfig::validate() const {
  planner.validate();
  if (execute_steps < 1 || execute_steps > planner.horizon)
    throw Error("execute_steps: must be in [1, planner.horizon = " + std::to_string(planner.horizon) + "]");
  if (!(arrival_energy >= 0 && arrival_energy <= 2)) throw Error("arrival_energy: must be in [0, 2]");
  if (arrival_frames < 1 || arrival_frames > 100) throw Error("arrival_frames: must be in 1..100");
  if (!(rescan_after_s >= 0)) throw Error("rescan_after_s: must be >= 0");
  if (!(scan_yaw_rate_rps > 0 && scan_yaw_rate_rps <= planner.max_yaw_rate_rps))
    throw Error("scan_yaw_rate_rps: must be in (0, planner.max_yaw_rate_rps]");
  if (!(camera_timeout_s > 0)) throw Error("camera_timeout_s: must be > 0");
  if (!(odometry_timeout_s > 0)) throw Error("odometry_timeout_s: must be > 0");
  if (!(plan_timeout_s > 0)) throw Error("plan_timeout_s: must be > 0");
  if (image_size < 16) throw Error("image_size: must be >= 16");
  if (threads < 0) throw Error("threads: must be >= 0");
}

// T encoded frames, oldest first when read out, with the stamp and odometry pose of each.
struct Navigator::History {
  int capacity = 0;
  std::size_t state = 0;
  std::vector<float> states;  // ring [capacity][state]
  std::vector<double> stamps;
  std::vector<engine::Pose2> poses;
  int count = 0, next = 0;

  void clear() { count = 0, next = 0; }
  void push(std::span<const float> s, double stamp, const engine::Pose2& pose) {
    std::copy(s.begin(), s.end(), states.begin() + static_cast<std::ptrdiff_t>(next * state));
    stamps[next] = stamp;
    poses[next] = pose;
    next = (next + 1) % capacity;
    count = std::min(count + 1, capacity);
  }
  int newest() const { return (next + capacity - 1) % capacity; }
  std::span<const float> newest_state() const { return {states.data() + newest() * state, state}; }
  void context(std::span<float> out) const {  // oldest first
    for (int i = 0; i < count; ++i) {
      const int slot = (next + capacity - count + i) % capacity;
      std::copy_n(states.begin() + static_cast<std::ptrdiff_t>(slot * state), state, out.begin() + static_cast<std::ptrdiff_t>(i * state));
    }
  }
};

float Navigator::energy(std::span<const float> a, std::span<const float> b, int tokens, int dim) {
  double sum = 0;
  for (int i = 0; i < tokens; ++i) {
    double dot = 0, na = 0, nb = 0;
    for (int j = 0; j < dim; ++j) {
      const double x = a[static_cast<std::size_t>(i) * dim + j], y = b[static_cast<std::size_t>(i) * dim + j];
      dot += x * y, na += x * x, nb += y * y;
    }
    sum += dot / std::max(std::sqrt(na * nb), 1e-8);
  }
  return static_cast<float>(1.0 - sum / tokens);
}

namespace {

NavigatorConfig fitted(NavigatorConfig c, const engine::VitEncoder& encoder, const engine::WorldModel& model) {
  const auto& mc = model.config();
  c.planner = engine::fit_to_model(std::move(c.planner), mc);
  c.threads = resolve_threads(c.threads);
  c.validate();
  engine::check_compatible(mc, encoder.config(), c.image_size);
  return c;
}

}  // namespace

Navigator::Navigator(NavigatorConfig config, const engine::VitEncoder& encoder, const engine::WorldModel& model)
    : config_(fitted(std::move(config), encoder, model)),
      encoder_(encoder),
      model_(model),
      ws_(encoder, {.max_batch = 1, .max_height = config_.image_size, .max_width = config_.image_size, .threads = config_.threads}),
      rollout_(model, {.max_candidates = config_.planner.samples, .horizon = config_.planner.horizon, .threads = config_.threads}),
      planner_(config_.planner),
      history_(std::make_unique<History>()) {
  const auto& mc = model.config();
  const std::size_t state = static_cast<std::size_t>(mc.state_tokens()) * mc.state_dim;
  history_->capacity = mc.history;
  history_->state = state;
  history_->states.assign(mc.history * state, 0.0f);
  history_->stamps.assign(mc.history, 0.0);
  history_->poses.assign(mc.history, {});
  pixels_.assign(static_cast<std::size_t>(3) * config_.image_size * config_.image_size, 0.0f);
  goal_.assign(state, 0.0f);
}

Navigator::~Navigator() = default;

void Navigator::enter(NavMode mode, const std::string& reason) {
  mode_ = mode;
  reason_ = reason;
}

bool Navigator::encode(const robot::RgbImage& image, std::span<float> state) {
  const int size = config_.image_size, grid = size / encoder_.config().patch_size;
  engine::preprocess_rgb(image.data, image.height, image.width, pixels_, size, size);
  encoder_.forward(pixels_, 1, size, size, ws_);
  engine::pool_patch_grid(ws_.patches(0), grid, grid, encoder_.config().embed_dim, model_.config().state_pool, state);
  return std::all_of(state.begin(), state.end(), [](float v) { return std::isfinite(v); });
}

void Navigator::set_goal(const robot::RgbImage& image) {
  const auto& mc = model_.config();
  std::vector<float> g(goal_.size());
  if (!encode(image, g)) throw Error("goal image: the encoder produced non-finite features");
  goal_ = std::move(g);
  has_goal_ = true;
  frames_below_ = 0;
  planner_.reset();  // a warm start toward the old goal means nothing for the new one
  fresh_goal_ = true;
  goal_energy_.reset();
  if (history_->count > 0) goal_energy_ = energy(history_->newest_state(), goal_, mc.state_tokens(), mc.state_dim);
  if (phase_ != NavPhase::plan) begin_scan();  // what the scan saw was compared with the old goal
}

void Navigator::begin_scan() {
  phase_ = NavPhase::scan;
  scan_.clear();
  scan_turned_ = 0;
  scan_started_ = -1;  // set by the first scan command
}

void Navigator::clear_goal() {
  if (mode_ == NavMode::navigating || mode_ == NavMode::paused) enter(NavMode::stopped, "goal cleared");
  has_goal_ = false;
  goal_energy_.reset();
}

void Navigator::start(double now) {
  if (estop_) throw Error("cannot start: the e-stop is latched (release it first)");
  if (!has_goal_) throw Error("cannot start: no goal (upload a goal image first)");
  if (mode_ == NavMode::navigating) return;
  if (mode_ != NavMode::paused) {
    planner_.reset();
    fresh_goal_ = true;
    if (config_.scan_on_start) begin_scan();
    else phase_ = NavPhase::plan;
  } else if (phase_ != NavPhase::plan) {
    begin_scan();  // paused during the look-around: its clocks ran on, so it starts over
  }
  enter(NavMode::navigating, mode_ == NavMode::paused ? "resumed" : "started");
  started_ = now;
  planned_since_start_ = false;
}

void Navigator::pause() {
  if (mode_ != NavMode::navigating) throw Error("cannot pause: not navigating (mode " + std::string(config::enum_name(mode_)) + ")");
  enter(NavMode::paused, "paused by the operator");
}

void Navigator::resume(double now) {
  if (mode_ != NavMode::paused) throw Error("cannot resume: not paused (mode " + std::string(config::enum_name(mode_)) + ")");
  start(now);
}

void Navigator::stop(const std::string& reason) { enter(NavMode::stopped, reason); }

void Navigator::fault(const std::string& reason) {
  if (mode_ == NavMode::navigating || mode_ == NavMode::paused) enter(NavMode::fault, "robot link: " + reason);
}

void Navigator::estop() {
  estop_ = true;
  enter(NavMode::stopped, "e-stop");
}

void Navigator::release_estop() {
  if (!estop_) return;
  estop_ = false;
  reason_ = "e-stop released";
}

void Navigator::on_frame(const robot::RgbImage& frame, double stamp) {
  frame_ = frame;
  frame_stamp_ = stamp;
  frame_new_ = true;
}

void Navigator::on_odometry(const engine::Pose2& pose, double stamp) {
  pose_ = pose;
  pose_stamp_ = stamp;
  if (!odometry_.empty() && stamp <= odometry_.back().first) odometry_.clear();  // a restarted clock
  odometry_.emplace_back(stamp, pose);
  while (odometry_.size() > 1 && odometry_.front().first < stamp - 2.0) odometry_.pop_front();
}

engine::Pose2 Navigator::pose_at(double t) const {
  if (odometry_.empty()) return pose_.value_or(engine::Pose2{});
  if (t >= odometry_.back().first) return odometry_.back().second;
  if (t <= odometry_.front().first) return odometry_.front().second;
  const auto b = std::upper_bound(odometry_.begin(), odometry_.end(), t, [](double v, const auto& e) { return v < e.first; });
  const auto a = std::prev(b);
  const double u = (t - a->first) / (b->first - a->first);
  const engine::Pose2 &p = a->second, &q = b->second;
  return {p.x + u * (q.x - p.x), p.y + u * (q.y - p.y),
          p.theta + u * std::remainder(q.theta - p.theta, 6.283185307179586)};
}

bool Navigator::encode_due(double) const {
  if (!frame_new_ || !frame_) return false;
  if (history_->count == 0) return true;
  // frames enter the ring at the model's rate; 10 % early is on time (camera jitter)
  const double period = config_.planner.step_seconds;
  return frame_stamp_ >= history_->stamps[history_->newest()] + 0.9 * period;
}

void Navigator::encode_latest() {
  const auto& mc = model_.config();
  const double period = config_.planner.step_seconds;
  // the model assumes frames one period apart: after a gap the ring starts over
  if (history_->count > 0 && frame_stamp_ > history_->stamps[history_->newest()] + 2.5 * period) history_->clear();
  const auto t0 = Clock::now();
  std::vector<float> state(history_->state);
  const bool finite = encode(*frame_, state);
  last_encode_ms_ = ms_since(t0);
  frame_new_ = false;
  if (!finite) {
    enter(NavMode::fault, "camera frame at t=" + seconds(frame_stamp_) + " gave non-finite features");
    return;
  }
  history_->push(state, frame_stamp_, pose_at(frame_stamp_));
  if (has_goal_) {
    goal_energy_ = energy(state, goal_, mc.state_tokens(), mc.state_dim);
    frames_below_ = *goal_energy_ <= config_.arrival_energy ? frames_below_ + 1 : 0;
  }
}

MotionCommand Navigator::tick(double now) {
  if (mode_ == NavMode::navigating) {  // each clock starts at the later of its last event and the start
    const double camera = now - std::max(frame_stamp_, started_), odometry = now - std::max(pose_stamp_, started_);
    const double plan = now - std::max(started_, last_command_time_);
    if (camera > config_.camera_timeout_s)
      enter(NavMode::fault, "stale camera: no frame for " + seconds(camera));
    else if (odometry > config_.odometry_timeout_s)
      enter(NavMode::fault, "stale odometry: no pose for " + seconds(odometry));
    else if (plan > config_.plan_timeout_s)
      enter(NavMode::fault, "no new plan for " + seconds(plan));
  }
  const bool encoded = (has_goal_ || mode_ == NavMode::navigating) && encode_due(now);
  if (encoded) encode_latest();
  MotionCommand out;
  if (mode_ == NavMode::navigating && goal_energy_ && *goal_energy_ <= config_.arrival_energy &&
      frames_below_ >= config_.arrival_frames) {
    char buf[128];
    std::snprintf(buf, sizeof buf, "goal reached: energy %.4f <= arrival_energy %.4f", *goal_energy_, config_.arrival_energy);
    if (config_.arrival_frames > 1)
      std::snprintf(buf + std::strlen(buf), sizeof buf - std::strlen(buf), " in %d frames", frames_below_);
    enter(NavMode::arrived, buf);
  }
  if (mode_ == NavMode::navigating && phase_ == NavPhase::plan && encoded && goal_energy_ && config_.scan_on_start &&
      config_.rescan_after_s > 0) {
    // stuck: planning has not found a view more like the goal for a while (lost, or at the goal
    // facing the wrong way): look around again
    if (*goal_energy_ < best_energy_ - 0.01f) best_energy_ = *goal_energy_, best_energy_time_ = now;
    else if (now - best_energy_time_ > config_.rescan_after_s) begin_scan();
  }
  if (mode_ == NavMode::navigating && phase_ != NavPhase::plan) out = look_around(now, encoded);
  if (mode_ == NavMode::navigating && phase_ == NavPhase::plan && history_->count == history_->capacity) {
    const double period = config_.planner.step_seconds;
    const double newest = history_->stamps[history_->newest()];
    if (!planned_since_start_ || newest >= last_plan_->stamp + (config_.execute_steps - 0.1) * period) out = plan(now);
  }
  if (mode_ != NavMode::navigating && motion_) {
    motion_ = false;
    out = {MotionCommand::Kind::stop, {}, reason_};
  }
  return out;
}

MotionCommand Navigator::plan(double now) {
  const auto& mc = model_.config();
  const double period = config_.planner.step_seconds;
  const int newest = history_->newest();
  if (!pose_) {
    enter(NavMode::fault, "no odometry: cannot place waypoints");
    return {};
  }
  if (planned_since_start_ && !fresh_goal_) {  // the steps executed since the last plan move the warm start
    const int steps = static_cast<int>(std::lround((history_->stamps[newest] - last_plan_->stamp) / period));
    planner_.executed(std::clamp(steps, 0, config_.planner.horizon));
  }
  std::vector<float> context(static_cast<std::size_t>(mc.history) * history_->state);
  history_->context(context);
  auto rec = std::make_shared<PlanRecord>();
  try {
    rollout_.observe(context);
    const bool every_step = config_.planner.energy == engine::EnergyMode::all;
    const int horizon = config_.planner.horizon;
    rec->plan = planner_.plan([&](std::span<const float> actions, int samples, std::span<float> energies) {
      rollout_.rollout(actions, samples, horizon, goal_, energies, every_step);
    });
  } catch (const Error& e) {
    enter(NavMode::fault, std::string("planning failed: ") + e.what());
    return {};
  }
  rec->origin = history_->poses[newest];
  rec->stamp = history_->stamps[newest];
  rec->encode_ms = last_encode_ms_;
  rec->index = ++plans_;
  for (int k = 0; k < config_.execute_steps; ++k)
    rec->waypoints.push_back({rec->stamp + (k + 1) * period, engine::compose(rec->origin, rec->plan.best_trajectory[k])});
  last_plan_ms_ = rec->plan.timings.total_ms;
  last_plan_ = rec;
  last_command_time_ = now;
  planned_since_start_ = true;
  fresh_goal_ = false;
  motion_ = true;
  return {MotionCommand::Kind::follow, rec->waypoints, {}};
}

MotionCommand Navigator::look_around(double now, bool encoded) {
  constexpr double kTwoPi = 6.283185307179586;
  const double period = config_.planner.step_seconds, rate = config_.scan_yaw_rate_rps;
  if (!pose_) {
    enter(NavMode::fault, "no odometry: cannot place waypoints");
    return {};
  }
  if (!encoded && scan_started_ >= 0) return {};  // one command per new frame
  if (scan_started_ < 0) scan_started_ = now;
  if (phase_ == NavPhase::scan) {
    if (encoded && goal_energy_) {
      const double yaw = history_->poses[history_->newest()].theta;
      if (!scan_.empty()) scan_turned_ += std::abs(std::remainder(yaw - scan_.back().yaw, kTwoPi));
      scan_.push_back({yaw, *goal_energy_});
    }
    // a full circle (less half a step), or 1.5 times its time when the robot is held back
    const bool circled = scan_turned_ >= kTwoPi - 0.5 * rate * period;
    if ((circled || now - scan_started_ > 1.5 * kTwoPi / rate) && !scan_.empty()) {
      // the heading whose view (averaged with its neighbours: one frame is noisy) was most like the goal
      const int n = static_cast<int>(scan_.size());
      double best = 1e300;
      for (int i = 0; i < n; ++i) {
        double e = scan_[i].energy, w = 1;
        if (i > 0) e += scan_[i - 1].energy, ++w;
        if (i + 1 < n) e += scan_[i + 1].energy, ++w;
        if (e / w < best) best = e / w, turn_target_ = scan_[i].yaw;
      }
      phase_ = NavPhase::turn;
      scan_started_ = now;  // the turn's own clock
    }
  }
  const engine::Pose2 p = *pose_;
  const double base = history_->count > 0 ? history_->stamps[history_->newest()] : now;
  const double left = std::remainder(turn_target_ - p.theta, kTwoPi);
  // facing it (or held back for longer than half a circle takes): plan from here, cold
  if (phase_ == NavPhase::turn && (std::abs(left) <= 0.5 * rate * period || now - scan_started_ > 0.5 * kTwoPi / rate + 1.0)) {
    phase_ = NavPhase::plan;
    planner_.reset();
    fresh_goal_ = true;
    planned_since_start_ = false;
    best_energy_ = goal_energy_.value_or(2.0f);  // the stuck clock starts with the plans
    best_energy_time_ = now;
    return {};
  }
  MotionCommand out{MotionCommand::Kind::follow, {}, {}};
  for (int k = 1; k <= 2; ++k) {  // turning in place: counter-clockwise while scanning, then the short way
    const double step = k * rate * period;
    const double d = phase_ == NavPhase::scan ? step : std::copysign(std::min(step, std::abs(left)), left);
    out.waypoints.push_back({base + k * period, {p.x, p.y, p.theta + d}});
  }
  last_command_time_ = now;
  motion_ = true;
  return out;
}

NavigatorStatus Navigator::status() const {
  NavigatorStatus s;
  s.mode = mode_;
  s.phase = phase_;
  s.estop = estop_;
  s.reason = reason_;
  s.pose = pose_;
  s.pose_stamp = pose_ ? pose_stamp_ : 0;
  s.frame_stamp = frame_ ? frame_stamp_ : 0;
  s.has_goal = has_goal_;
  s.goal_energy = goal_energy_;
  s.history_frames = history_->count;
  s.history_stamp = history_->count > 0 ? history_->stamps[history_->newest()] : 0;
  s.plans = plans_;
  s.last_plan_ms = last_plan_ms_;
  s.last_encode_ms = last_encode_ms_;
  return s;
}

}  // namespace relnwm::server
