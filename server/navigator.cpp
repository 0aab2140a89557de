#include "server/navigator.hpp"

#include <cstring>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <thread>

#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/preprocess.hpp"
#include "robot/view_match.hpp"
#include "server/cpus.hpp"

namespace relnwm::server {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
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
  if (!(arrival_look_deg >= 0 && arrival_look_deg <= 180)) throw Error("arrival_look_deg: must be in [0, 180]");
  if (!(arrival_confirm_energy >= 0 && arrival_confirm_energy <= 2)) throw Error("arrival_confirm_energy: must be in [0, 2]");
  if (arrival_min_inliers < 0) throw Error("arrival_min_inliers: must be >= 0");
  if (!(arrival_max_zoom >= 1)) throw Error("arrival_max_zoom: must be >= 1");
  if (arrival_min_goal_features < 0) throw Error("arrival_min_goal_features: must be >= 0");
  if (!(arrival_max_baseline >= 0)) throw Error("arrival_max_baseline: must be >= 0");
  if (!(camera_hfov_deg > 0 && camera_hfov_deg < 180)) throw Error("camera_hfov_deg: must be in (0, 180)");
  if (!(rescan_after_s >= 0)) throw Error("rescan_after_s: must be >= 0");
  if (!(scan_yaw_rate_rps > 0 && scan_yaw_rate_rps <= planner.max_yaw_rate_rps))
    throw Error("scan_yaw_rate_rps: must be in (0, planner.max_yaw_rate_rps]");
  if (!(camera_timeout_s > 0)) throw Error("camera_timeout_s: must be > 0");
  if (!(odometry_timeout_s > 0)) throw Error("odometry_timeout_s: must be > 0");
  if (!(plan_timeout_s > 0)) throw Error("plan_timeout_s: must be > 0");
  if (image_size != 0 && image_size < 8) throw Error("image_size: must be 0 (from the model and encoder) or >= 8");
  if (threads < 0) throw Error("threads: must be >= 0");
  if (encoder_threads < 0) throw Error("encoder_threads: must be >= 0");
  memory.validate();
  if (!engine::PackedLinear::supported(precision))
    throw Error("precision " + std::string(config::enum_name(precision)) + ": " +
                engine::PackedLinear::unsupported_reason(precision) + "; use fp32");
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
  if (c.encoder_threads == 0) c.encoder_threads = c.threads;
  c.validate();
  if (c.precision != encoder.precision())
    throw Error("precision " + std::string(config::enum_name(c.precision)) + ": the encoder was loaded with " +
                std::string(config::enum_name(encoder.precision())) + " products (load it with the navigator's precision)");
  c.image_size = engine::image_size_for(mc, encoder.config(), c.image_size);
  return c;
}

}  // namespace

// A plan being computed: everything it starts from (copied: the navigator goes on meanwhile) and
// what the executor's job fills in.
struct Navigator::Pending {
  std::vector<float> context, goal, fixed;  // [T, M, Ds], [M, Ds], [committed, 3] normalised
  engine::Pose2 origin;
  double stamp = 0, started = 0, encode_ms = 0;
  int committed = 0;
  bool cold = false;  // the robot stood (nothing followed): the waypoints start when the plan is used
  std::uint64_t generation = 0;
  engine::Plan plan;
  std::string error;
};

// The recognizer's encoder, its workspace and its goal state.
struct Navigator::Recognition {
  Recognizer r;
  engine::VitWorkspace ws;
  int grid = 0, tokens = 0, dim = 0;
  std::vector<float> pixels, goal, state;
  Recognition(const Recognizer& rec, int threads)
      : r(rec),
        ws(*rec.encoder, {.max_batch = 1, .max_height = rec.image_size, .max_width = rec.image_size, .threads = threads}) {
    const auto& c = rec.encoder->config();
    if (rec.image_size < c.patch_size || rec.image_size % c.patch_size != 0)
      throw Error("recognizer: image size " + std::to_string(rec.image_size) + " is not a multiple of its patch size " +
                  std::to_string(c.patch_size));
    grid = rec.image_size / c.patch_size;
    if (rec.state_pool < 1 || grid % rec.state_pool != 0)
      throw Error("recognizer: state pool " + std::to_string(rec.state_pool) + " does not divide its " + std::to_string(grid) +
                  " x " + std::to_string(grid) + " patch grid");
    tokens = (grid / rec.state_pool) * (grid / rec.state_pool);
    dim = c.embed_dim;
    pixels.assign(static_cast<std::size_t>(3) * rec.image_size * rec.image_size, 0.0f);
    goal.assign(static_cast<std::size_t>(tokens) * dim, 0.0f);
    state = goal;
  }
  /// The image's recognition state into `out`; false if any value is not finite.
  bool encode(const robot::RgbImage& image, std::span<float> out) {
    const int size = r.image_size;
    engine::preprocess_rgb(image.data, image.height, image.width, pixels, size, size);
    r.encoder->forward(pixels, 1, size, size, ws);
    engine::pool_patch_grid(ws.patches(0), grid, grid, dim, r.state_pool, out);
    return std::all_of(out.begin(), out.end(), [](float v) { return std::isfinite(v); });
  }
};

Navigator::Navigator(NavigatorConfig config, const engine::VitEncoder& encoder, const engine::WorldModel& model,
                     std::unique_ptr<PlanExecutor> executor, std::optional<Recognizer> recognizer)
    : config_(fitted(std::move(config), encoder, model)),
      executor_(executor ? std::move(executor) : std::make_unique<ModelledLatencyExecutor>(PlanClock::frozen, 0.0, 0.0)),
      encoder_(encoder),
      model_(model),
      ws_(encoder, {.max_batch = 1, .max_height = config_.image_size, .max_width = config_.image_size,
                    .threads = config_.encoder_threads}),
      rollout_(model, {.max_candidates = config_.planner.samples, .horizon = config_.planner.horizon, .threads = config_.threads,
                       .precision = config_.precision}),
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
  if (recognizer) {
    if (recognizer->encoder == nullptr) throw Error("recognizer: no encoder");
    recognition_ = std::make_unique<Recognition>(*recognizer, config_.encoder_threads);
  }
  if (config_.memory.enabled) memory_ = std::make_unique<TopoMemory>(config_.memory);
}

Navigator::~Navigator() { executor_->wait(); }  // the job uses the planner and the rollouts

void Navigator::event(const std::string& name, const std::string& reason) {
  {
    auto line = (name == "fault" || name == "estop" || name == "planner_behind") ? log::warn("navigator") : log::info("navigator");
    line.kv("transition", name).kv("mode", config::enum_name(mode_));
    if (mode_ == NavMode::navigating) line.kv("phase", config::enum_name(phase_));
    if (!reason.empty()) line.kv("reason", reason);
    line.kv("t", now_);  // the navigator's clock (simulated seconds in eval navigate)
  }
  if (events_.size() >= 256) events_.erase(events_.begin());  // nobody takes them (eval): keep the newest
  events_.push_back({name, reason});
}

std::vector<NavEvent> Navigator::take_events() { return std::exchange(events_, {}); }

void Navigator::enter(NavMode mode, const std::string& reason) {
  mode_ = mode;
  reason_ = reason;
  if (mode != NavMode::navigating) {
    ++generation_;  // a plan in progress no longer applies
    following_ = false;
  }
  switch (mode) {
    case NavMode::navigating: event(reason, {}); break;  // "started" | "resumed"
    case NavMode::arrived: event("arrived", reason); break;
    case NavMode::stopped: event(reason == "e-stop" ? "estop" : "stopped", reason); break;
    case NavMode::paused: event("paused", reason); break;
    case NavMode::fault: event("fault", reason); break;
    case NavMode::idle: break;
  }
}

void Navigator::set_phase(NavPhase phase) {
  const bool changed = phase != phase_;
  phase_ = phase;
  if (changed && mode_ == NavMode::navigating) event(std::string(config::enum_name(phase)));
}

bool Navigator::encode(const robot::RgbImage& image, std::span<float> state) {
  const int size = config_.image_size, grid = size / encoder_.config().patch_size;
  engine::preprocess_rgb(image.data, image.height, image.width, pixels_, size, size);
  encoder_.forward(pixels_, 1, size, size, ws_);
  engine::pool_patch_grid(ws_.patches(0), grid, grid, encoder_.config().embed_dim, model_.config().state_pool, state);
  return std::all_of(state.begin(), state.end(), [](float v) { return std::isfinite(v); });
}

void Navigator::set_goal(const robot::RgbImage& image) {
  std::vector<float> g(goal_.size());
  if (!encode(image, g)) throw Error("goal image: the encoder produced non-finite features");
  if (recognition_) {
    std::vector<float> rg(recognition_->goal.size());
    if (!recognition_->encode(image, rg)) throw Error("goal image: the recognizer produced non-finite features");
    recognition_->goal = std::move(rg);
  }
  goal_ = std::move(g);
  if (memory_) {  // what each stored view looks like against the new goal
    memory_->rescore([this](std::span<const float> st) {
      return recognition_ ? energy(st, recognition_->goal, recognition_->tokens, recognition_->dim)
                          : energy(st, goal_, model_.config().state_tokens(), model_.config().state_dim);
    });
    update_snapshot();
  }
  if (config_.arrival_min_inliers > 0) {  // kept only for the geometric check
    goal_image_ = image;
    goal_features_ = robot::match_views(image, image).features_a;
  }
  has_goal_ = true;
  frames_below_ = 0;
  fresh_goal_ = true;  // a warm start toward the old goal means nothing for the new one
  ++generation_;       // nor does a plan in progress
  goal_energy_ = newest_energy();
  if (phase_ != NavPhase::plan) begin_scan();  // what the scan saw was compared with the old goal
}

void Navigator::begin_verify(double now) {
  set_phase(NavPhase::verify);
  ++generation_;      // a plan in progress would move the robot off the spot being checked
  following_ = false;
  verify_center_ = pose_ ? pose_->theta : 0;
  verify_leg_ = 0;
  verify_min_ = goal_energy_.value_or(2.0f);  // the candidate's own view counts
  verify_best_.reset();
  if (config_.arrival_min_inliers > 0 && frame_) verify_best_ = frame_;
  verify_started_ = now;
  scan_started_ = -1;  // the first command goes out at once
}

void Navigator::begin_scan() {
  set_phase(NavPhase::scan);
  ++generation_;
  following_ = false;  // the scan's own commands replace the path
  scan_.clear();
  scan_turned_ = 0;
  scan_started_ = -1;  // set by the first scan command
  route_.reset();
  if (memory_) {  // the headings to look at are chosen at its first step (the place and its scan known by then)
    look_bins_.clear();
    look_pending_ = true;
    look_stop_started_ = -1;
    target_.clear();
    update_snapshot();
  }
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
  const bool resumed = mode_ == NavMode::paused;
  ++generation_;
  fresh_goal_ = fresh_goal_ || !resumed;  // the planner starts cold (reset at the next plan)
  behind_ = false;
  extensions_ = 0;
  navigating_s_ = still_s_ = 0;
  phase_s_ = {};
  plan_times_.clear();
  enter(NavMode::navigating, resumed ? "resumed" : "started");
  if (!resumed) {
    if (config_.scan_on_start) begin_scan();
    else set_phase(NavPhase::plan);
  } else if (phase_ != NavPhase::plan) {
    begin_scan();  // paused during the look-around: its clocks ran on, so it starts over
  }
  started_ = now;
  planned_since_start_ = false;
}

void Navigator::pause(const std::string& reason) {
  if (mode_ != NavMode::navigating) throw Error("cannot pause: not navigating (mode " + std::string(config::enum_name(mode_)) + ")");
  enter(NavMode::paused, reason);
}

void Navigator::resume(double now) {
  if (mode_ != NavMode::paused) throw Error("cannot resume: not paused (mode " + std::string(config::enum_name(mode_)) + ")");
  start(now);
}

void Navigator::stop(const std::string& reason) { enter(NavMode::stopped, reason); }

void Navigator::fault(const std::string& reason) {
  if (mode_ == NavMode::navigating || mode_ == NavMode::paused) enter(NavMode::fault, reason);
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
  if (mode_ == NavMode::navigating && !odometry_.empty() && stamp > odometry_.back().first) {
    // the share of navigating time the robot stood still (walking is >= 0.1 m/s, turning >= 0.2 rad/s)
    const double dt = stamp - odometry_.back().first;
    const engine::Pose2& q = odometry_.back().second;
    if (dt < 1.0) {
      navigating_s_ += dt;
      phase_s_[static_cast<std::size_t>(phase_)] += dt;
      const double v = std::hypot(pose.x - q.x, pose.y - q.y) / dt;
      const double w = std::abs(std::remainder(pose.theta - q.theta, 6.283185307179586)) / dt;
      if (v < 0.02 && w < 0.05) still_s_ += dt;
    }
  }
  pose_ = pose;
  pose_stamp_ = stamp;
  if (!odometry_.empty() && stamp <= odometry_.back().first) {  // a restarted clock: another odometry session
    odometry_.clear();
    if (memory_) {
      memory_->clear();
      plan_node_ = plan_bin_ = -1;
      if (route_) route_.reset(), begin_scan();
      update_snapshot();
    }
  }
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
  recognition_has_newest_ = false;
  if (!has_goal_) return;
  if (recognition_) {
    const auto t1 = Clock::now();
    recognition_has_newest_ = recognition_->encode(*frame_, recognition_->state);
    last_encode_ms_ += ms_since(t1);
    if (!recognition_has_newest_) {
      enter(NavMode::fault, "camera frame at t=" + seconds(frame_stamp_) + " gave non-finite recognition features");
      return;
    }
  }
  goal_energy_ = newest_energy();
  frames_below_ = *goal_energy_ <= config_.arrival_energy ? frames_below_ + 1 : 0;
  ++encoded_frames_;
  if (memory_ && mode_ == NavMode::navigating) {
    const auto t1 = Clock::now();
    remember();
    memory_ms_ += ms_since(t1);
  }
}

std::optional<float> Navigator::newest_energy() const {
  if (history_->count == 0) return std::nullopt;
  if (!recognition_)
    return energy(history_->newest_state(), goal_, model_.config().state_tokens(), model_.config().state_dim);
  if (!recognition_has_newest_) return std::nullopt;
  return energy(recognition_->state, recognition_->goal, recognition_->tokens, recognition_->dim);
}

MotionCommand Navigator::tick(double now) {
  const auto tick_start = Clock::now();
  now_ = now;
  MotionCommand out = tick_inner(now);
  tick_ms_ += ms_since(tick_start);
  return out;
}

MotionCommand Navigator::tick_inner(double now) {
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
  // a candidate: while planning (with verification: the scan and the turn end where they would, then
  // planning finds it again), or in any phase without verification
  if (mode_ == NavMode::navigating && (phase_ == NavPhase::plan || (config_.arrival_look_deg == 0 && phase_ != NavPhase::verify)) &&
      goal_energy_ && *goal_energy_ <= config_.arrival_energy && frames_below_ >= config_.arrival_frames &&
      now >= verify_blocked_until_) {
    if (config_.arrival_look_deg > 0) {
      begin_verify(now);
    } else {
      char buf[128];
      std::snprintf(buf, sizeof buf, "goal reached: energy %.4f <= arrival_energy %.4f", *goal_energy_, config_.arrival_energy);
      if (config_.arrival_frames > 1)
        std::snprintf(buf + std::strlen(buf), sizeof buf - std::strlen(buf), " in %d frames", frames_below_);
      enter(NavMode::arrived, buf);
    }
  }
  if (mode_ == NavMode::navigating && phase_ == NavPhase::plan && encoded && goal_energy_ && config_.scan_on_start &&
      config_.rescan_after_s > 0) {
    // stuck: planning has not found a view more like the goal for a while (lost, or at the goal
    // facing the wrong way): look around again
    if (*goal_energy_ < best_energy_ - 0.01f) best_energy_ = *goal_energy_, best_energy_time_ = now;
    else if (now - best_energy_time_ > config_.rescan_after_s) {
      if (memory_ && plan_node_ >= 0) memory_->mark_spent(plan_node_, plan_bin_);  // planning from that view led nowhere
      begin_scan();
    }
  }
  auto take = [&out](MotionCommand c) {
    if (c.kind != MotionCommand::Kind::none) out = std::move(c);
  };
  if (pending_ && executor_->ready(now)) take(finish_plan(now));
  if (mode_ == NavMode::navigating && (phase_ == NavPhase::explore || (phase_ == NavPhase::scan && memory_))) {
    const auto t1 = Clock::now();  // the memory's phases: routes, look-arounds and the decisions after them
    take(phase_ == NavPhase::explore ? follow_route(now, encoded) : look_around(now, encoded));
    memory_ms_ += ms_since(t1);
  } else if (mode_ == NavMode::navigating && phase_ != NavPhase::plan) {
    take(look_around(now, encoded));
  }
  if (mode_ == NavMode::navigating && phase_ == NavPhase::plan && history_->count == history_->capacity && !pending_) {
    // a plan is due when the robot has executed execute_steps of the last one (frames since its
    // origin; back to back when plans take longer)
    const double period = config_.planner.step_seconds;
    const double newest = history_->stamps[history_->newest()];
    if (!planned_since_start_ || newest >= last_plan_->t0 + (config_.execute_steps - 0.1) * period) {
      take(begin_plan(now));
      if (pending_ && executor_->ready(now)) take(finish_plan(now));  // an executor with no latency
    }
  }
  if (mode_ != NavMode::navigating && motion_) {
    motion_ = false;
    out = {MotionCommand::Kind::stop, {}, reason_};
  }
  return out;
}

std::vector<Waypoint> Navigator::waypoints_of(const PlanRecord& rec, int steps, double now) const {
  const double period = config_.planner.step_seconds;
  const int H = static_cast<int>(rec.plan.best_trajectory.size());
  std::vector<Waypoint> out;
  engine::Pose2 T = {};
  for (int k = 1; k <= steps; ++k) {
    T = k <= H ? rec.plan.best_trajectory[k - 1] : engine::compose(T, rec.plan.best_actions_metric[H - 1]);
    const double t = rec.t0 + k * period;
    if (t > now || k == steps) out.push_back({t, engine::compose(rec.origin, T)});
  }
  return out;
}

MotionCommand Navigator::begin_plan(double now) {
  const auto& mc = model_.config();
  const double period = config_.planner.step_seconds;
  const int H = config_.planner.horizon, newest = history_->newest();
  if (!pose_) {
    enter(NavMode::fault, "no odometry: cannot place waypoints");
    return {};
  }
  auto p = std::make_unique<Pending>();
  p->origin = history_->poses[newest];
  p->stamp = history_->stamps[newest];
  p->started = now;
  p->encode_ms = last_encode_ms_;
  p->generation = generation_;
  p->context.resize(static_cast<std::size_t>(mc.history) * history_->state);
  history_->context(p->context);
  p->goal = goal_;
  const bool following = following_ && last_plan_;
  const int executed = following ? std::max(0, static_cast<int>(std::lround((p->stamp - last_plan_->t0) / period))) : 0;
  if (fresh_goal_) planner_.reset();
  else if (planned_since_start_)  // the warm start moves by the steps executed between the two context frames
    planner_.executed(std::min(executed, H));
  MotionCommand out;
  p->cold = !following;
  if (following) {
    // The robot goes on along the followed path while this plan is computed: the steps due before
    // its waypoints can be sent (the expected latency on) are fixed, taken from that path.
    const double need_s = now + latency_estimate_s_ - p->stamp;
    const int need = std::clamp(static_cast<int>(std::ceil(need_s / period - 1e-6)), 0, H - config_.execute_steps);
    if (executed + need > followed_steps_) {  // the plan would end before this one arrives: extend it rather than stand
      followed_steps_ = executed + need;
      ++extensions_;
      out = {MotionCommand::Kind::follow, waypoints_of(*last_plan_, followed_steps_, now), {}};
    }
    // behind: a plan takes longer than the steps a plan executes (the cadence of execute_steps
    // cannot be kept: plans come back to back, each committing more of its predecessor)
    const bool behind = latency_estimate_s_ > config_.execute_steps * period;
    if (behind != behind_) {
      char buf[160];
      std::snprintf(buf, sizeof buf, "a plan takes %.2f s until it is used, a plan's executed steps last %.2f s",
                    latency_estimate_s_, config_.execute_steps * period);
      event(behind ? "planner_behind" : "planner_caught_up", buf);
      behind_ = behind;
    }
    p->committed = need;
    p->fixed.resize(static_cast<std::size_t>(need) * 3);
    for (int k = 0; k < need; ++k)  // beyond the followed plan's horizon its last action repeats
      std::copy_n(&last_plan_->plan.best_actions[3 * std::min(executed + k, H - 1)], 3, &p->fixed[3 * k]);
  }
  pending_ = std::move(p);
  Pending* job = pending_.get();
  const bool every_step = config_.planner.energy == engine::EnergyMode::all;
  executor_->start(
      [this, job, every_step, H] {
        try {
          rollout_.observe(job->context);
          job->plan = planner_.plan(
              [&](std::span<const float> actions, int samples, std::span<float> energies) {
                rollout_.rollout(actions, samples, H, job->goal, energies, every_step);
              },
              job->fixed);
        } catch (const std::exception& e) {
          job->error = e.what();
        }
      },
      now);
  return out;
}

MotionCommand Navigator::finish_plan(double now) {
  const std::unique_ptr<Pending> p = std::move(pending_);
  if (p->generation != generation_ || mode_ != NavMode::navigating || phase_ != NavPhase::plan) return {};
  if (!p->error.empty()) {
    enter(NavMode::fault, "planning failed: " + p->error);
    return {};
  }
  const double period = config_.planner.step_seconds;
  auto rec = std::make_shared<PlanRecord>();
  rec->plan = std::move(p->plan);
  rec->origin = p->origin;
  rec->stamp = p->stamp;
  rec->encode_ms = p->encode_ms;
  rec->index = ++plans_;
  rec->committed = p->committed;
  rec->started = p->started;
  rec->latency_s = now - p->started;
  rec->frame_age_s = p->started - p->stamp;
  // from a standstill the plan's motion starts now (on the context frames' grid, so that the next
  // plan's steps line up with it), at its pace; else it continues the followed path
  rec->t0 = p->cold ? p->stamp + std::ceil((now - p->stamp) / period - 1e-9) * period : p->stamp;
  // the whole plan: the robot walks on it until the next one replaces it
  rec->waypoints = waypoints_of(*rec, config_.planner.horizon, now);
  // the next plan's expected latency: up at once, down slowly (a short estimate makes it late)
  latency_estimate_s_ = planned_since_start_ ? std::max(rec->latency_s, 0.7 * latency_estimate_s_ + 0.3 * rec->latency_s)
                                             : rec->latency_s;
  plan_times_.push_back(now);
  while (plan_times_.size() > 9) plan_times_.pop_front();
  last_plan_ms_ = rec->plan.timings.total_ms;
  last_plan_ = rec;
  following_ = true;
  followed_steps_ = config_.planner.horizon;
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
  following_ = false;
  if (phase_ == NavPhase::verify) return verify_turn(now, encoded);
  if (phase_ == NavPhase::scan && memory_) return look_stops(now);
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
      set_phase(NavPhase::turn);
      scan_started_ = now;  // the turn's own clock
    }
  }
  const engine::Pose2 p = *pose_;
  const double base = history_->count > 0 ? history_->stamps[history_->newest()] : now;
  const double left = std::remainder(turn_target_ - p.theta, kTwoPi);
  // facing it (or held back for longer than half a circle takes): plan from here, cold
  if (phase_ == NavPhase::turn && (std::abs(left) <= 0.5 * rate * period || now - scan_started_ > 0.5 * kTwoPi / rate + 1.0)) {
    set_phase(NavPhase::plan);
    fresh_goal_ = true;  // plan from here, cold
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

MotionCommand Navigator::verify_turn(double now, bool encoded) {
  constexpr double kDeg = 0.017453292519943295;
  const double period = config_.planner.step_seconds, rate = config_.scan_yaw_rate_rps, look = config_.arrival_look_deg * kDeg;
  if (encoded && goal_energy_ && *goal_energy_ < verify_min_) {
    verify_min_ = *goal_energy_;
    if (config_.arrival_min_inliers > 0 && frame_) verify_best_ = frame_;
  }
  const engine::Pose2 p = *pose_;
  const double target = verify_center_ + (verify_leg_ == 0 ? -look : look);
  double left = std::remainder(target - p.theta, 6.283185307179586);
  if (std::abs(left) <= 0.5 * rate * period && verify_leg_ == 0) {
    verify_leg_ = 1;
    left = std::remainder(verify_center_ + look - p.theta, 6.283185307179586);
  }
  // done: the sweep reached +look, or took 1.5 times as long as it should (the robot held back)
  const bool done = (verify_leg_ == 1 && std::abs(left) <= 0.5 * rate * period) || now - verify_started_ > 1.5 * 3 * look / rate + 1.0;
  if (done) {
    const double confirm = config_.arrival_confirm_energy > 0 ? config_.arrival_confirm_energy : config_.arrival_energy;
    char buf[200];
    // the geometric check, where the goal photo has the features for one
    const bool geometric = config_.arrival_min_inliers > 0 &&
                           goal_features_ >= std::max(config_.arrival_min_inliers, config_.arrival_min_goal_features);
    robot::ViewMatch m;
    if (verify_min_ <= confirm && geometric && verify_best_)
      m = robot::match_views(*verify_best_, goal_image_, {.hfov_deg = config_.camera_hfov_deg});
    const bool matched = m.inliers >= config_.arrival_min_inliers && m.scale * config_.arrival_max_zoom >= 1 &&
                         m.scale <= config_.arrival_max_zoom &&
                         (config_.arrival_max_baseline == 0 || (m.baseline >= 0 && m.baseline <= config_.arrival_max_baseline));
    if (verify_min_ <= confirm && (!geometric || matched)) {
      std::snprintf(buf, sizeof buf, "goal reached: verified by a +-%.0f deg look-around, lowest energy %.4f <= %.4f",
                    config_.arrival_look_deg, verify_min_, confirm);
      if (geometric)
        std::snprintf(buf + std::strlen(buf), sizeof buf - std::strlen(buf), ", %d homography inliers at zoom %.2f, baseline %.2f",
                      m.inliers, m.scale, m.baseline);
      enter(NavMode::arrived, buf);
      return {};
    }
    if (verify_min_ <= confirm)
      std::snprintf(buf, sizeof buf, "the look-around's best view matched the goal photo with %d homography inliers at zoom %.2f, "
                    "baseline %.2f (needs >= %d within 1/%.2f..%.2f, <= %.2f)", m.inliers, m.scale, m.baseline,
                    config_.arrival_min_inliers, config_.arrival_max_zoom, config_.arrival_max_zoom, config_.arrival_max_baseline);
    else
      std::snprintf(buf, sizeof buf, "the look-around's lowest energy %.4f > %.4f", verify_min_, confirm);
    event("arrival_rejected", buf);
    set_phase(NavPhase::plan);
    fresh_goal_ = true;  // plan from here, cold
    planned_since_start_ = false;
    frames_below_ = 0;
    verify_blocked_until_ = now + 4 * period;  // the same spot is not checked again at once
    best_energy_ = goal_energy_.value_or(2.0f);
    best_energy_time_ = now;
    return {};
  }
  const double base = history_->count > 0 ? history_->stamps[history_->newest()] : now;
  MotionCommand out{MotionCommand::Kind::follow, {}, {}};
  for (int k = 1; k <= 2; ++k) {
    const double d = std::copysign(std::min(k * rate * period, std::abs(left)), left);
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
  s.planning = pending_ != nullptr;
  if (plan_times_.size() >= 2) {
    std::vector<double> gaps;
    for (std::size_t i = 1; i < plan_times_.size(); ++i) gaps.push_back(plan_times_[i] - plan_times_[i - 1]);
    std::nth_element(gaps.begin(), gaps.begin() + static_cast<std::ptrdiff_t>(gaps.size() / 2), gaps.end());
    s.plan_interval_s = gaps[gaps.size() / 2];
  }
  if (last_plan_) {
    s.plan_latency_s = last_plan_->latency_s;
    s.frame_age_s = last_plan_->frame_age_s;
    s.committed_steps = last_plan_->committed;
  }
  s.planner_behind = behind_;
  s.plan_extensions = extensions_;
  s.navigating_s = navigating_s_;
  s.still_s = still_s_;
  s.phase_s = phase_s_;
  s.tick_ms = tick_ms_;
  s.memory_ms = memory_ms_;
  s.encoded_frames = encoded_frames_;
  s.memory = snapshot_;
  return s;
}

// ---- the memory: places, frontiers and routes (docs/design/exploration.md) ----

void Navigator::on_scan(const robot::Scan& scan, double stamp) {
  scan_latest_ = scan;
  scan_latest_stamp_ = stamp;
}

void Navigator::remember() {
  const int newest = history_->newest();
  const engine::Pose2& fp = history_->poses[newest];
  const int here = memory_->visit(fp);
  if (goal_energy_)
    memory_->view(here, fp.theta, *goal_energy_,
                  recognition_ ? std::span<const float>(recognition_->state) : history_->newest_state());
  if (scan_latest_ && scan_latest_stamp_ > scan_used_stamp_ && here >= 0) {
    const engine::Pose2 sp = pose_at(scan_latest_stamp_);
    const auto& n = memory_->nodes()[here].pose;
    if (std::hypot(sp.x - n.x, sp.y - n.y) < 0.35) memory_->scan(here, sp, *scan_latest_);  // taken at the place
    scan_used_stamp_ = scan_latest_stamp_;
  }
  update_snapshot();
}

void Navigator::update_snapshot() {
  if (!memory_) return;
  auto s = std::make_shared<MemorySnapshot>();
  s->headings = config_.memory.headings;
  for (const auto& n : memory_->nodes()) {
    MemorySnapshot::Node o{n.id, n.pose.x, n.pose.y, n.energy, n.free_m, {}};
    for (int b = 0; b < s->headings; ++b) o.frontier.push_back(memory_->is_frontier(n.id, b) ? 1 : 0);
    s->nodes.push_back(std::move(o));
  }
  for (const auto& e : memory_->edges()) s->edges.emplace_back(e.a, e.b);
  s->current = memory_->current();
  s->target = target_;
  s->target_node = target_node_;
  s->target_bin = target_bin_;
  snapshot_ = std::move(s);
}

void Navigator::plan_from_here(double now) {
  route_.reset();
  set_phase(NavPhase::plan);
  ++generation_;
  following_ = false;
  fresh_goal_ = true;  // plan from here, cold
  planned_since_start_ = false;
  best_energy_ = goal_energy_.value_or(2.0f);  // the stuck clock starts with the plans
  best_energy_time_ = now;
  if (memory_ && pose_) {
    plan_node_ = memory_->visit(*pose_);
    plan_bin_ = memory_->bin_of(pose_->theta);
    target_ = "goal", target_node_ = plan_node_, target_bin_ = plan_bin_;
    update_snapshot();
  }
}

void Navigator::decide(double now) {
  const int here = memory_->visit(*pose_);
  const auto view = memory_->best_view(here);
  auto to_view = [&](const TopoMemory::Target& v) {
    plan_node_ = v.node, plan_bin_ = v.bin;
    target_ = "goal", target_node_ = v.node, target_bin_ = v.bin;
    if (v.node == here) {  // face it, then plan (the turn phase)
      turn_target_ = memory_->bin_yaw(v.bin);
      set_phase(NavPhase::turn);
      scan_started_ = -1;
      update_snapshot();
    } else {
      begin_route(now, v.node, v.bin, true);
    }
  };
  char buf[160];
  if (view && view->energy <= config_.memory.recognise_energy) {
    std::snprintf(buf, sizeof buf, "goal recognised at place %d heading %d (energy %.3f), %.1f m away", view->node, view->bin,
                  view->energy, view->route_m);
    event("recognised", buf);
    to_view(*view);
    return;
  }
  if (const auto f = memory_->best_frontier(here)) {
    memory_->mark_tried(f->node, f->bin);
    std::snprintf(buf, sizeof buf, "frontier at place %d heading %d (energy %.3f), %.1f m away", f->node, f->bin, f->energy,
                  f->route_m);
    event("frontier", buf);
    begin_route(now, f->node, f->bin, false);
    return;
  }
  // nothing left to explore: the best view there is, recognised or not; or plan from here
  if (view) to_view(*view);
  else plan_from_here(now);
}

void Navigator::begin_route(double now, int node, int bin, bool to_goal) {
  constexpr double kMargin = 0.4;  // a frontier walk stops this short of what the scan saw
  const auto& mc = config_.memory;
  const int here = memory_->visit(*pose_);
  const auto places = memory_->route(here, node);
  if (places.empty()) {  // not connected (cannot happen: every place is linked to its predecessor)
    plan_from_here(now);
    return;
  }
  Route r;
  r.to_goal = to_goal, r.node = node, r.bin = bin;
  r.points.push_back(*pose_);
  for (int id : places) {
    const auto& p = memory_->nodes()[id].pose;
    if (std::hypot(p.x - r.points.back().x, p.y - r.points.back().y) > 0.2) r.points.push_back({p.x, p.y, 0});
  }
  if (!to_goal) {  // into the frontier: explore_step_m, or less where the scan saw a wall
    const auto& n = memory_->nodes()[node];
    const double yaw = memory_->bin_yaw(bin);
    double step = mc.explore_step_m;
    if (n.free_m[bin] >= 0) step = std::clamp(n.free_m[bin] - kMargin, 0.5, step);
    r.points.push_back({n.pose.x + step * std::cos(yaw), n.pose.y + step * std::sin(yaw), 0});
  }
  for (std::size_t i = 1; i < r.points.size(); ++i) {
    auto& a = r.points[i - 1];
    auto& b = r.points[i];
    b.theta = std::atan2(b.y - a.y, b.x - a.x);
    r.length_m += std::hypot(b.x - a.x, b.y - a.y);
  }
  if (r.points.size() >= 2) r.points.front().theta = r.points[1].theta;
  r.progressed_at = now;
  route_ = std::move(r);
  target_ = to_goal ? "goal" : "frontier", target_node_ = node, target_bin_ = bin;
  set_phase(NavPhase::explore);
  ++generation_;
  following_ = false;
  scan_started_ = -1;  // the first command at once
  update_snapshot();
}

MotionCommand Navigator::follow_route(double now, bool encoded) {
  constexpr double kTwoPi = 6.283185307179586;
  if (!pose_) {
    enter(NavMode::fault, "no odometry: cannot place waypoints");
    return {};
  }
  if (!encoded && scan_started_ >= 0) return {};  // one command per new frame
  scan_started_ = now;
  following_ = false;
  Route& r = *route_;
  const engine::Pose2 p = *pose_;
  // switch to the goal as soon as it is recognised (not from a view whose plans were spent)
  if (encoded && goal_energy_ && *goal_energy_ <= config_.memory.recognise_energy) {
    const int here = memory_->current();
    if (here < 0 || !memory_->nodes()[here].spent[memory_->bin_of(p.theta)]) {
      char buf[96];
      std::snprintf(buf, sizeof buf, "goal recognised on the way (energy %.3f)", *goal_energy_);
      event("recognised", buf);
      plan_from_here(now);
      return {};
    }
  }
  // progress: the nearest point of the polyline within 1.5 m ahead of the last progress
  auto point_at = [&](double s, double* heading) {
    double at = 0;
    for (std::size_t i = 1; i < r.points.size(); ++i) {
      const auto &a = r.points[i - 1], &b = r.points[i];
      const double len = std::hypot(b.x - a.x, b.y - a.y);
      if (s <= at + len || i + 1 == r.points.size()) {
        const double u = len > 0 ? std::clamp((s - at) / len, 0.0, 1.0) : 1.0;
        if (heading) *heading = b.theta;
        return engine::Pose2{a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), b.theta};
      }
      at += len;
    }
    if (heading) *heading = r.points.back().theta;
    return r.points.back();
  };
  {
    double best = 1e300, best_s = r.progress_m;
    for (double s = r.progress_m; s <= std::min(r.length_m, r.progress_m + 1.5); s += 0.05) {
      const auto q = point_at(s, nullptr);
      if (const double d = std::hypot(q.x - p.x, q.y - p.y); d < best - 1e-9) best = d, best_s = s;
    }
    r.progress_m = best_s;
  }
  if (r.progress_m >= r.progress_mark_m + 0.1) r.progress_mark_m = r.progress_m, r.progressed_at = now;
  const auto& end = r.points.back();
  if (r.length_m - r.progress_m < 0.15 && std::hypot(end.x - p.x, end.y - p.y) < 0.3) {  // there
    if (r.to_goal) {
      plan_node_ = r.node, plan_bin_ = r.bin;
      turn_target_ = memory_->bin_yaw(r.bin);
      route_.reset();
      set_phase(NavPhase::turn);
      scan_started_ = -1;
    } else {
      begin_scan();  // a new place: look around
    }
    return {};
  }
  if (now - r.progressed_at > 4.0) {  // held back (a wall the scan did not see, the safety filter)
    char buf[96];
    std::snprintf(buf, sizeof buf, "no progress for 4 s, %.1f of %.1f m along the route", r.progress_m, r.length_m);
    event("route_blocked", buf);
    if (r.to_goal) memory_->mark_spent(r.node, r.bin);
    begin_scan();
    return {};
  }
  const double period = config_.planner.step_seconds, v = config_.memory.explore_speed_mps;
  const double base = history_->count > 0 ? history_->stamps[history_->newest()] : now;
  double heading = 0;
  point_at(r.progress_m + 0.2, &heading);
  const double left = std::remainder(heading - p.theta, kTwoPi);
  MotionCommand out{MotionCommand::Kind::follow, {}, {}};
  if (std::abs(left) > 1.0) {  // face the way first (the camera sees where the robot goes)
    const double rate = config_.scan_yaw_rate_rps;
    for (int k = 1; k <= 2; ++k)
      out.waypoints.push_back({base + k * period, {p.x, p.y, p.theta + std::copysign(std::min(k * rate * period, std::abs(left)), left)}});
  } else {
    for (int k = 1; k <= 8; ++k) {
      const double s = std::min(r.progress_m + k * v * period, r.length_m);
      out.waypoints.push_back({base + k * period, point_at(s, nullptr)});
      if (s >= r.length_m) break;
    }
  }
  last_command_time_ = now;
  motion_ = true;
  return out;
}

MotionCommand Navigator::look_stops(double now) {
  constexpr double kTwoPi = 6.283185307179586;
  const double period = config_.planner.step_seconds, rate = config_.scan_yaw_rate_rps;
  const engine::Pose2 p = *pose_;
  if (look_stop_started_ < 0) look_stop_started_ = now;
  if (look_pending_) {  // this place's headings without a view, from the robot's own counter-clockwise; not
    look_pending_ = false;  // those the scan saw closed (a wall nearer than frontier_clear_m: nothing to explore there)
    const int here = memory_->visit(p), n = config_.memory.headings, first = memory_->bin_of(p.theta);
    const auto& node = memory_->nodes()[here];
    for (int k = 0; k < n; ++k) {
      const int b = (first + k) % n;
      const bool closed = node.free_m[b] >= 0 && node.free_m[b] < config_.memory.frontier_clear_m;
      if (node.state[b].empty() && !closed) look_bins_.push_back(b);
    }
  }
  // a heading is done when this place has its view (a frame within a quarter bin of it: the turn
  // sweeps on through it to the next), or given up when the turn is held back for 1.5 times a
  // quarter turn's time and a second
  const int here = memory_->current();
  while (!look_bins_.empty()) {
    const bool seen = here >= 0 && !memory_->nodes()[here].state[look_bins_.front()].empty();
    if (!seen && now - look_stop_started_ <= 1.5 * (kTwoPi / config_.memory.headings) / rate + 1.0) break;
    look_bins_.erase(look_bins_.begin());
    look_stop_started_ = now;
  }
  if (look_bins_.empty()) {
    decide(now);
    return {};
  }
  const double left = std::remainder(memory_->bin_yaw(look_bins_.front()) - p.theta, kTwoPi);
  const double base = history_->count > 0 ? history_->stamps[history_->newest()] : now;
  MotionCommand out{MotionCommand::Kind::follow, {}, {}};
  for (int k = 1; k <= 2; ++k)
    out.waypoints.push_back({base + k * period, {p.x, p.y, p.theta + std::copysign(std::min(k * rate * period, std::abs(left)), left)}});
  last_command_time_ = now;
  motion_ = true;
  return out;
}

}  // namespace relnwm::server
