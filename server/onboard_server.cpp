#include "server/onboard_server.hpp"

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

#include "engine/core/config.hpp"
#include "engine/core/fault_barrier.hpp"
#include "engine/core/log.hpp"
#include "robot/image_probe.hpp"
#include "server/control_lock.hpp"
#include "server/cpus.hpp"
#include "server/http/multipart.hpp"
#include "server/http/server.hpp"
#include "server/image_planner.hpp"
#include "server/navigator_service.hpp"
#if RELNWM_WITH_SIM
#include "server/sim_robot.hpp"
#endif
#include "server/foxglove.hpp"
#include "server/stream_forms.hpp"
#if RELNWM_WITH_DDS
#include "robot/dds/dds_link.hpp"
#endif

namespace relnwm::server {

#if !RELNWM_WITH_SIM
class SimRobot;  // a build without the simulator serves mode g1 (and sim-dds, without sampled goals)
class SimViewRenderer;
#endif

using http::Access;
using http::HttpError;
using http::Json;
using http::Request;
using http::Response;
using Clock = std::chrono::steady_clock;

void StreamsConfig::validate() const {
  if (!(camera_hz > 0 && camera_hz <= 60)) throw Error("streams.camera_hz must be in (0, 60]");
  if (jpeg_quality < 1 || jpeg_quality > 100) throw Error("streams.jpeg_quality must be in 1..100");
  if (!(state_hz > 0 && state_hz <= 60)) throw Error("streams.state_hz must be in (0, 60]");
  if (!(history_hz > 0 && history_hz <= state_hz)) throw Error("streams.history_hz must be in (0, state_hz]");
  if (energy_history < 1 || path_points < 1) throw Error("streams.energy_history and streams.path_points must be >= 1");
  if (!(path_step_m > 0)) throw Error("streams.path_step_m must be > 0");
}

void TeleopConfig::validate() const {
  if (!(deadman_s >= 0.05 && deadman_s <= 2.0)) throw Error("teleop.deadman_s: must be within [0.05, 2] s");
}

void ServeConfig::validate() const {
  if (mode != "sim" && mode != "sim-dds" && mode != "g1" && mode != "replay")
    throw Error("mode: '" + mode + "' is not one of sim, sim-dds, g1, replay");
  if (mode == "replay") replay.validate();
#if !RELNWM_WITH_DDS
  if (mode != "sim" && mode != "replay")
    throw Error("mode '" + mode + "': this build has no DDS robot link (install cyclonedds-dev cyclonedds-tools and reconfigure)");
#endif
  if (mode == "g1" || mode == "sim-dds") dds.validate();
  sim_peer.validate();
  if (model.empty()) throw Error("model: the world model file is required");
  if (!(control_lease_s > 0)) throw Error("control_lease_s must be > 0");
  if (plan_threads < 0) throw Error("plan_threads must be >= 0");
  http.validate();
  navigator.validate();
  streams.validate();
  teleop.validate();
  recorder.validate();
  sim.sim.validate();
  if (!(sim.camera_hz > 0) || !(sim.physics_hz > 0)) throw Error("sim.camera_hz and sim.physics_hz must be > 0");
  sim.follower.validate();
  sim.safety.validate();
}

namespace {

Json pose_json(const engine::Pose2& p) { return {{"x", p.x}, {"y", p.y}, {"yaw", p.theta}}; }
Json pose_row(const engine::Pose2& p) { return Json::array({p.x, p.y, p.theta}); }

// Trajectories to 0.1 mm and 1e-4 rad: a plan message's 120 candidates take a third of the bytes.
double to_1e4(double v) { return std::round(v * 1e4) / 1e4; }
Json trajectory_json(std::span<const engine::Pose2> poses, const engine::Pose2* origin) {
  Json a = Json::array();
  for (const auto& p : poses) {
    const engine::Pose2 q = origin ? engine::compose(*origin, p) : p;
    a.push_back(Json::array({to_1e4(q.x), to_1e4(q.y), to_1e4(q.theta)}));
  }
  return a;
}

// The plan object of docs/api.md: trajectories composed with `origin` (odom frame) or as planned
// (robot frame) when origin is null.
Json plan_json(const engine::Plan& plan, const engine::Pose2* origin) {
  Json j;
  j["type"] = "plan";
  j["frame"] = origin ? "odom" : "robot";
  j["energy"] = plan.best_energy;
  j["trajectory"] = trajectory_json(plan.best_trajectory, origin);
  Json actions = Json::array();
  for (const auto& a : plan.best_actions_metric) actions.push_back(pose_row(a));
  j["actions"] = std::move(actions);
  Json cands = Json::array();
  const std::size_t h = static_cast<std::size_t>(plan.horizon);
  for (int s = 0; s < plan.samples; ++s)
    cands.push_back({{"energy", plan.candidate_energies[s]},
                     {"trajectory", trajectory_json(std::span(plan.candidate_trajectories).subspan(s * h, h), origin)}});
  j["candidates"] = std::move(cands);
  j["timings"] = {{"plan_ms", plan.timings.total_ms},
                  {"rollout_ms", plan.timings.energy_ms},
                  {"sampling_ms", plan.timings.sampling_ms},
                  {"refit_ms", plan.timings.refit_ms}};
  return j;
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::span<const std::uint8_t> bytes_of(std::string_view s) {
  return {reinterpret_cast<const std::uint8_t*>(s.data()), s.size()};
}

}  // namespace

struct OnboardServer::Impl {
  ServeConfig cfg;
  const engine::VitEncoder& encoder;
  const engine::WorldModel& model;
  Clock::time_point epoch = Clock::now();
  // the epoch on the wall clock (Unix seconds): Foxglove's times
  double unix_epoch = std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  SimRobot* sim_robot = nullptr;  // mode sim: the link (set by make_link: declared before `link`)
  ReplayLink* replay_link = nullptr;  // mode replay: the link (likewise)
  std::unique_ptr<robot::RobotLink> link;
  robot::RobotLink& robot;
  std::shared_ptr<SimViewRenderer> sim_views;  // mode sim-dds: goal views of the peer's world (with the simulator)
  ComputeLane lane;  // the navigator's plans and POST /api/v1/plan take turns (server/plan_executor.hpp)
  NavigatorService nav;
  GoalStore goals;
  ControlLock lock;
  http::HttpServer http;
  ImagePlanner image_planner;
  std::mutex image_planner_mu;

  http::Histogram& plan_seconds;
  http::Histogram& encode_seconds;
  http::Counter& camera_frames;
  http::Counter& plans;
  http::Counter& faults;
  http::Counter& estops;
  http::Gauge& goal_energy;
  http::Gauge& plan_interval;
  http::Gauge& plan_latency;
  http::Gauge& frame_age;
  http::Gauge& still_share;
  http::Gauge& planner_behind;
  http::Gauge& thread_faults_metric;
  http::Counter& drive_commands;

  // the run recorder (server/recorder.hpp) and its thread
  std::unique_ptr<Recorder> recorder;
  std::thread recorder_thread;
  std::mutex rec_mu;
  std::condition_variable rec_cv;

  // driving by hand: the limits (the planner's and the motion layer's), the client that drives
  robot::VelocityLimits drive_limits;
  std::atomic<http::ClientId> driver{0};

  // streams: the newest camera JPEG and plan message (newest wins), the path and energy history
  mutable std::mutex mu;
  std::shared_ptr<const std::string> camera_jpeg;
  double camera_stamp = -1;
  double camera_tried = -1;  // the streams thread's last frame (camera_stamp: the last one it could encode)
  std::shared_ptr<const std::string> plan_message;
  std::string active_goal;
  std::deque<std::pair<double, double>> energy_history;
  std::deque<std::pair<double, double>> path;
  double last_energy_stamp = -1;
  bool navigated_since_path_reset = false;

  // the command worker
  std::mutex work_mu;
  std::condition_variable work_cv;
  std::deque<std::function<void()>> work;
  std::atomic<bool> running{false};
  std::thread streams_thread, worker_thread;
  std::mutex run_mu;
  std::condition_variable run_cv;

  Impl(ServeConfig c, const engine::VitEncoder& e, const engine::WorldModel& m, std::optional<Recognizer> rec)
      : cfg(std::move(c)),
        encoder(e),
        model(m),
        link(make_link(cfg, epoch, sim_robot, replay_link)),
        robot(*link),
        nav(cfg.navigator, e, m, robot, epoch, 20.0, &lane, rec),
        goals(cfg.goals),
        lock(cfg.control_lease_s),
        http(cfg.http),
        image_planner(e, m, resolve_threads(cfg.plan_threads), cfg.navigator.image_size),
        plan_seconds(http.metrics().histogram("relnwm_plan_seconds", "time of one CEM plan of the navigator",
                                              {0.05, 0.1, 0.25, 0.5, 0.75, 1, 1.5, 2, 3, 5, 10})),
        encode_seconds(http.metrics().histogram("relnwm_encode_seconds", "time to encode one camera frame",
                                                {0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1})),
        camera_frames(http.metrics().counter("relnwm_camera_frames_total", "camera frames streamed")),
        plans(http.metrics().counter("relnwm_plans_total", "plans made by the navigator")),
        faults(http.metrics().counter("relnwm_faults_total", "times the navigator entered fault")),
        estops(http.metrics().counter("relnwm_estops_total", "e-stops received")),
        goal_energy(http.metrics().gauge("relnwm_goal_energy", "1 - cos(newest observation, goal)")),
        plan_interval(http.metrics().gauge("relnwm_plan_interval_seconds", "median gap between the navigator's last plans")),
        plan_latency(http.metrics().gauge("relnwm_plan_latency_seconds",
                                          "the last plan: from its start until its waypoints were sent")),
        frame_age(http.metrics().gauge("relnwm_plan_frame_age_seconds",
                                       "the last plan: age of its newest context frame when it started")),
        still_share(http.metrics().gauge("relnwm_navigating_still_ratio",
                                         "share of the time navigating (since the last start) the robot stood still")),
        planner_behind(http.metrics().gauge("relnwm_planner_behind",
                                            "1 while plans take longer than a plan's executed steps (the path is extended)")),
        thread_faults_metric(http.metrics().gauge("relnwm_thread_faults",
                                                  "exceptions caught by a thread's barrier since the start (each stopped the robot)")),
        drive_commands(http.metrics().counter("relnwm_drive_commands_total", "drive-by-hand commands taken")),
        drive_limits(teleop_limits(cfg)) {
#if RELNWM_WITH_SIM
    if (cfg.mode == "sim-dds") sim_views = std::make_shared<SimViewRenderer>(cfg.sim.sim, cfg.sim.seed);
#endif
    if (!cfg.recorder.dir.empty())  // `relnwm serve` fills in the default; an embedding may leave it out
      recorder = std::make_unique<Recorder>(
          cfg.recorder, RecordingInfo{.frame_rate_hz = m.config().frame_rate_hz,
                                      .metric_waypoint_spacing = m.config().metric_waypoint_spacing,
                                      .source = "relnwm serve, mode " + cfg.mode +
                                                (cfg.mode == "sim" ? ", world seed " + std::to_string(cfg.sim.seed) : "")});
    add_routes();
    http.foxglove_channels(foxglove::channels());
    http.on_ws_message([this](http::ClientId c, std::string_view m, http::Scope s) { on_ws(c, m, s); });
    http.on_ws_close([this](http::ClientId c) {
      if (driver.load() == c && nav.stop_driving("the driver's connection closed"))
        log::warn("drive_stopped").kv("why", "the driver's connection closed");
    });
    http.on_fault([this](const std::string& what) { nav.fault("internal error on an HTTP thread: " + what); });
    nav.set_listener([this](const NavigatorStatus& s, const std::shared_ptr<const PlanRecord>& p,
                            const std::vector<NavEvent>& events) { on_nav(s, p, events); });
  }

  double now() const { return robot::seconds_since(epoch); }
  double unix_time(double t) const { return unix_epoch + t; }

  // A plan message (odometry frame) to the Foxglove clients that want it.
  void publish_plan_foxglove(const Json& plan, double stamp) {
    const auto ns = foxglove::ns(unix_time(stamp));
    if (http.foxglove_wanted(foxglove::trajectory))
      http.foxglove_publish(foxglove::trajectory, ns, std::make_shared<const http::FixedForms>(foxglove::trajectory_message(plan, unix_time(stamp))));
    if (http.foxglove_wanted(foxglove::candidates))
      http.foxglove_publish(foxglove::candidates, ns, foxglove::candidates_message(plan, unix_time(stamp)));
  }

  static std::unique_ptr<robot::RobotLink> make_link(const ServeConfig& c, Clock::time_point epoch, SimRobot*& sim,
                                                     ReplayLink*& replay) {
    if (c.mode == "replay") {
      auto r = std::make_unique<ReplayLink>(c.replay, epoch);
      replay = r.get();
      return r;
    }
    if (c.mode == "sim") {
#if RELNWM_WITH_SIM
      auto r = std::make_unique<SimRobot>(c.sim.sim, c.sim.seed,
                                          SimRobotOptions{.camera_hz = c.sim.camera_hz, .physics_hz = c.sim.physics_hz, .follower = c.sim.follower,
                                                          .safety = c.sim.safety},
                                          epoch);
      sim = r.get();
      return r;
#else
      (void)sim, (void)epoch;
      throw Error("mode sim: this build has no simulator (MuJoCo, OSMesa): use mode g1, or sim-dds against a `relnwm sim "
                  "serve-dds` built with it");
#endif
    }
#if RELNWM_WITH_DDS
    return std::make_unique<robot::dds::DdsLink>(c.dds, epoch);
#else
    throw Error("mode '" + c.mode + "': this build has no DDS robot link");
#endif
  }

  // ---- driving by hand ----
  // Forward, sideways and turning within both the planner's and the motion layer's limits (an
  // operator drives no faster than the navigator); backward within the motion layer's, which the
  // planner never uses (its camera cannot see behind) but an operator backing out of a corner needs.
  static robot::VelocityLimits teleop_limits(const ServeConfig& c) {
    robot::VelocityLimits l = c.mode == "sim" ? c.sim.follower.limits : c.dds.follower.limits;
    const engine::PlannerConfig& p = c.navigator.planner;
    l.max_forward_mps = std::min(l.max_forward_mps, p.max_forward_mps);
    l.max_lateral_mps = std::min(l.max_lateral_mps, p.max_lateral_mps);
    l.max_yaw_rate_rps = std::min(l.max_yaw_rate_rps, p.max_yaw_rate_rps);
    return l;
  }

  // One drive command (WebSocket "drive", POST /api/v1/drive): {vx, vy, omega} in m/s and rad/s,
  // each optional (0), under the control lock; holds for teleop.deadman_s unless renewed.
  Json drive(const Json& body, const std::string& lease, http::ClientId client) {
    require_lock(lease);
    auto number = [&](const char* k) {
      if (!body.contains(k)) return 0.0;
      if (!body[k].is_number() || !std::isfinite(body[k].get<double>()))
        throw HttpError(400, "bad request", std::string(k) + ": must be a finite number (m/s, rad/s for omega)");
      return body[k].get<double>();
    };
    const robot::Velocity v = robot::clamp_velocity({number("vx"), number("vy"), number("omega")}, drive_limits);
    const bool was = nav.drive_status().active;
    try {
      nav.drive(v, cfg.teleop.deadman_s);
    } catch (const Error& e) {
      throw HttpError(409, "refused", e.what());
    }
    driver.store(client);
    drive_commands.inc();
    rec_log({{"kind", "drive"}, {"vx", v.vx}, {"vy", v.vy}, {"omega", v.omega}, {"hold_s", cfg.teleop.deadman_s}});
    if (!was && (v.vx != 0 || v.vy != 0 || v.omega != 0)) log::info("drive_started").kv("client", client);
    return {{"vx", v.vx}, {"vy", v.vy}, {"omega", v.omega}, {"hold_s", cfg.teleop.deadman_s}};
  }

  Json drive_json() const {
    const auto d = nav.drive_status();
    const auto& l = drive_limits;
    return {{"active", d.active},
            {"velocity", {{"vx", d.velocity.vx}, {"vy", d.velocity.vy}, {"omega", d.velocity.omega}}},
            {"since", d.active ? Json(d.since) : Json(nullptr)},
            {"ended", d.ended.empty() ? Json(nullptr) : Json(d.ended)},
            {"deadman_s", cfg.teleop.deadman_s},
            {"limits",
             {{"max_forward_mps", l.max_forward_mps},
              {"max_backward_mps", l.max_backward_mps},
              {"max_lateral_mps", l.max_lateral_mps},
              {"max_yaw_rate_rps", l.max_yaw_rate_rps}}}};
  }

  // ---- state ----
  // The state object; `histories`: with the path and the energy history (GET /api/v1/state always,
  // the stream at streams.history_hz: they are most of its bytes).
  Json state_json(bool histories = true) {
    const double t = now();
    const NavigatorStatus s = nav.status();
    Json j;
    j["type"] = "state";
    j["time"] = t;
    j["mode"] = std::string(config::enum_name(s.mode));
    j["estop"] = s.estop;
    j["reason"] = s.reason;
    j["pose"] = s.pose ? pose_json(*s.pose) : Json(nullptr);
    j["history_frames"] = s.history_frames;
    j["phase"] = config::enum_name(s.phase);
    j["plans"] = s.plans;
    j["timings"] = {{"plan_ms", s.last_plan_ms}, {"encode_ms", s.last_encode_ms}};
    j["realtime"] = realtime_json(s);
    const auto frame = robot.latest_frame();
    const auto pose = robot.latest_pose();
    const double cam_age = frame ? t - frame->stamp : -1, odo_age = pose ? t - pose->second : -1;
    const std::string fault = robot.fault();
    Json link = robot.describe();
    link["mode"] = cfg.mode;
    link["ok"] = fault.empty() && frame && pose && cam_age < cfg.navigator.camera_timeout_s &&
                 odo_age < cfg.navigator.odometry_timeout_s;
    link["fault"] = fault.empty() ? Json(nullptr) : Json(fault);
    link["camera_age_s"] = frame ? Json(cam_age) : Json(nullptr);
    link["odometry_age_s"] = pose ? Json(odo_age) : Json(nullptr);
    link["collisions"] = robot.collisions();
    j["link"] = std::move(link);
    const auto c = lock.snapshot(t);
    j["control"] = {{"held", c.held}, {"holder", c.holder}, {"expires_in_s", c.expires_in_s}, {"lease_s", lock.lease_s()}};
    j["drive"] = drive_json();
    j["recording"] = recording_json();
    std::lock_guard g(mu);
    j["goal"] = {{"id", active_goal.empty() ? Json(nullptr) : Json(active_goal)},
                 {"energy", s.goal_energy ? Json(*s.goal_energy) : Json(nullptr)}};
    if (!histories) return j;
    Json eh = Json::array();
    for (const auto& [ts, e] : energy_history) eh.push_back(Json::array({ts, e}));
    j["energy_history"] = std::move(eh);
    Json pa = Json::array();
    for (const auto& [x, y] : path) pa.push_back(Json::array({x, y}));
    j["path"] = std::move(pa);
    j["memory"] = memory_json(s.memory.get());
    return j;
  }

  // The navigator's topological memory (odometry frame): places with their views' goal energy,
  // free range and frontier per heading, the edges walked, where it is and what it is walking to.
  static Json memory_json(const MemorySnapshot* m) {
    if (!m) return nullptr;
    Json nodes = Json::array();
    auto finite_or_null = [](float v, float missing) { return v == missing ? Json(nullptr) : Json(std::round(v * 1e4) / 1e4); };
    for (const auto& n : m->nodes) {
      Json e = Json::array(), f = Json::array(), fr = Json::array();
      for (std::size_t b = 0; b < n.energy.size(); ++b) {
        e.push_back(finite_or_null(n.energy[b], 2.0f));
        f.push_back(finite_or_null(n.free_m[b], -1.0f));
        fr.push_back(n.frontier[b] != 0);
      }
      nodes.push_back({{"id", n.id}, {"x", n.x}, {"y", n.y}, {"energy", std::move(e)}, {"free_m", std::move(f)}, {"frontier", std::move(fr)}});
    }
    Json edges = Json::array();
    for (const auto& [a, b] : m->edges) edges.push_back(Json::array({a, b}));
    Json target = nullptr;
    if (!m->target.empty()) target = {{"kind", m->target}, {"node", m->target_node}, {"heading", m->target_bin}};
    return {{"headings", m->headings}, {"nodes", std::move(nodes)}, {"edges", std::move(edges)},
            {"current", m->current >= 0 ? Json(m->current) : Json(nullptr)}, {"target", std::move(target)}};
  }

  // The streams' bookkeeping from a status snapshot: the energy history and the driven path.
  void record(const NavigatorStatus& s) {
    std::lock_guard g(mu);
    if (s.goal_energy && s.history_stamp != last_energy_stamp) {
      last_energy_stamp = s.history_stamp;
      energy_history.emplace_back(s.history_stamp, *s.goal_energy);
      while (static_cast<int>(energy_history.size()) > cfg.streams.energy_history) energy_history.pop_front();
      goal_energy.set(*s.goal_energy);
    }
    if (s.pose && (s.mode == NavMode::navigating || nav.drive_status().active || replay_link)) {
      const bool far = path.empty() || std::hypot(s.pose->x - path.back().first, s.pose->y - path.back().second) >=
                                           cfg.streams.path_step_m;
      if (far) path.emplace_back(s.pose->x, s.pose->y);
      while (static_cast<int>(path.size()) > cfg.streams.path_points) path.pop_front();
    }
  }

  static Json realtime_json(const NavigatorStatus& s) {
    return {{"planning", s.planning},
            {"plan_interval_s", s.plan_interval_s},
            {"plan_latency_s", s.plan_latency_s},
            {"frame_age_s", s.frame_age_s},
            {"committed_steps", s.committed_steps},
            {"planner_behind", s.planner_behind},
            {"plan_extensions", s.plan_extensions},
            {"navigating_s", s.navigating_s},
            {"still_ratio", s.navigating_s > 0 ? s.still_s / s.navigating_s : 0.0}};
  }

  void on_nav(const NavigatorStatus& s, const std::shared_ptr<const PlanRecord>& p, const std::vector<NavEvent>& events) {
    for (const auto& e : events)
      rec_log({{"kind", "navigator"}, {"event", e.event}, {"mode", config::enum_name(s.mode)}, {"reason", s.reason}});
    for (const auto& e : events) {
      http.metrics().counter("relnwm_navigator_events_total", "navigator transitions by event", "event=\"" + e.event + "\"").inc();
      if (e.event == "fault") faults.inc();
    }
    plan_interval.set(s.plan_interval_s);
    plan_latency.set(s.plan_latency_s);
    frame_age.set(s.frame_age_s);
    still_share.set(s.navigating_s > 0 ? s.still_s / s.navigating_s : 0.0);
    planner_behind.set(s.planner_behind ? 1.0 : 0.0);
    if (p && p != last_plan) {
      last_plan = p;
      plans.inc();
      plan_seconds.observe(p->plan.timings.total_ms / 1000.0);
      if (p->encode_ms > 0) encode_seconds.observe(p->encode_ms / 1000.0);
      Json j = plan_json(p->plan, &p->origin);
      j["index"] = p->index;
      j["committed_steps"] = p->committed;
      j["latency_s"] = p->latency_s;
      j["frame_age_s"] = p->frame_age_s;
      j["time"] = p->stamp;
      j["origin"] = pose_json(p->origin);
      Json wps = Json::array();
      for (const auto& w : p->waypoints) wps.push_back({{"t", w.t}, {"x", w.pose.x}, {"y", w.pose.y}, {"yaw", w.pose.theta}});
      j["waypoints"] = std::move(wps);
      j["timings"]["encode_ms"] = p->encode_ms;
      j["published"] = now();
      auto forms = plan_forms(j);
      {
        std::lock_guard g(mu);
        plan_message = forms->form(0);
      }
      http.broadcast(http::Channel::plan, std::move(forms));
      publish_plan_foxglove(j, p->stamp);
      if (recorder && recorder->status().active) {  // the plan as the UI saw it, without its candidates
        Json r = j;
        r.erase("candidates");
        r.erase("type");
        r["kind"] = "plan";
        r["t"] = p->stamp;
        rec_log(std::move(r));
      }
    }
    record(s);
    http.broadcast(http::Channel::state, http::dump_json(state_json(false)));  // the change; the histories follow at history_hz
  }
  std::atomic<std::uint64_t> sample_seed{0};
  std::shared_ptr<const PlanRecord> last_plan;  // navigator thread only

  // A line of the recording's log (when recording), stamped now unless it says when.
  void rec_log(Json j) {
    if (!recorder) return;
    if (!j.contains("t")) j["t"] = now();
    recorder->log(j);
  }

  Json recording_json() const {
    if (!recorder) return Json{{"available", false}};
    const auto r = recorder->status();
    return {{"available", true}, {"active", r.active}, {"name", r.name.empty() ? Json(nullptr) : Json(r.name)},
            {"path", r.path.empty() ? Json(nullptr) : Json(r.path)}, {"frames", r.frames},
            {"trajectories", r.trajectories}, {"bytes", r.bytes}, {"ended", r.ended.empty() ? Json(nullptr) : Json(r.ended)},
            {"dir", recorder->dir()}, {"frame_rate_hz", 1.0 / recorder->frame_period_s()}};
  }

  // The recorder's thread: the newest camera frame at the model's rate, with its pose and energy
  // (disk I/O here, never on the navigator's or the streams' threads).
  void recorder_loop() {
    const auto period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(recorder->frame_period_s()));
    auto next = Clock::now();
    double last = -1;
    std::unique_lock l(rec_mu);
    while (running) {
      guarded("recorder", [&] {
        if (!recorder->status().active) return;
        const auto f = robot.latest_frame();
        const auto pose = robot.latest_pose();
        if (!f || !pose || f->stamp == last) return;
        last = f->stamp;
        const int q = cfg.recorder.jpeg_quality;
        const auto jpeg = f->rgb8.empty() ? robot::encode_jpeg(f->image, q)
                                          : robot::encode_jpeg_rgb8(f->image.width, f->image.height, f->rgb8, q);
        const auto e = nav.status().goal_energy;
        recorder->frame(jpeg, pose->first, f->stamp, e ? std::optional<double>(*e) : std::nullopt);
      }, [&](const std::string& what) { recorder->stop("internal error on the recorder's thread: " + what); });
      next += period;
      if (next < Clock::now()) next = Clock::now();
      rec_cv.wait_until(l, next);
    }
  }

  void streams_loop() {
    const auto camera_period = std::chrono::duration<double>(1.0 / cfg.streams.camera_hz);
    const auto state_period = std::chrono::duration<double>(1.0 / cfg.streams.state_hz);
    const auto history_period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / cfg.streams.history_hz));
    auto next_camera = Clock::now(), next_state = Clock::now(), next_history = Clock::now();
    std::unique_lock run_lock(run_mu);
    while (running) {
      // the barrier: a throw (a frame the JPEG encoder refuses, a state that cannot be written)
      // stops the robot and is logged; the streams go on
      guarded("streams", [&] {
        const auto t = Clock::now();
        if (t >= next_camera) {
          next_camera += std::chrono::duration_cast<Clock::duration>(camera_period);
          if (next_camera < t) next_camera = t;
          if (const auto f = robot.latest_frame(); f && f->stamp != camera_tried) {
            camera_tried = f->stamp;  // a frame that throws below is not tried again
            auto forms = std::make_shared<const CameraForms>(f, camera_frames.value() + 1, cfg.streams.jpeg_quality);
            camera_frames.inc();  // encoded: counted (the seq in its COM segment)
            {
              std::lock_guard g(mu);
              camera_jpeg = forms->form(0);
              camera_stamp = f->stamp;
            }
            if (http.foxglove_wanted(foxglove::camera))
              http.foxglove_publish(foxglove::camera, foxglove::ns(unix_time(f->stamp)), foxglove::camera_message(forms, unix_time(f->stamp)));
            http.broadcast(http::Channel::camera, std::move(forms));
          }
          if (const auto pose = robot.latest_pose(); pose && http.foxglove_wanted(foxglove::odom))
            http.foxglove_publish(foxglove::odom, foxglove::ns(unix_time(pose->second)),
                                  std::make_shared<const http::FixedForms>(foxglove::odom_message(pose->first, unix_time(pose->second))));
          if (replay_link)  // the recording's plans at their recorded times
            for (Json p : replay_link->take_plans()) {
              p.erase("kind");
              p["type"] = "plan";
              p["replayed"] = true;
              auto forms = plan_forms(p);
              {
                std::lock_guard g(mu);
                plan_message = forms->form(0);
              }
              http.broadcast(http::Channel::plan, std::move(forms));
              if (p.contains("origin") && p.contains("trajectory")) publish_plan_foxglove(p, p.value("time", now()));
            }
        }
        if (t >= next_state) {
          next_state += std::chrono::duration_cast<Clock::duration>(state_period);
          if (next_state < t) next_state = t;
          record(nav.status());
          thread_faults_metric.set(static_cast<double>(thread_faults()));
          const bool histories = t >= next_history;
          if (histories) next_history = std::max(next_history + history_period, t);
          const Json st = state_json(histories);
          http.broadcast(http::Channel::state, http::dump_json(st));
          const double ut = unix_time(st["time"].get<double>());
          if (http.foxglove_wanted(foxglove::state))
            http.foxglove_publish(foxglove::state, foxglove::ns(ut), std::make_shared<const http::FixedForms>(foxglove::state_message(st, ut)));
          if (const auto e = nav.status().goal_energy; e && http.foxglove_wanted(foxglove::energy))
            http.foxglove_publish(foxglove::energy, foxglove::ns(ut), std::make_shared<const http::FixedForms>(foxglove::energy_message(*e, ut)));
          if (lock.take_expired(now())) post([this] { lease_lapsed(); });
        }
      }, [&](const std::string& what) { nav.fault("internal error on the streams thread: " + what); });
      run_cv.wait_until(run_lock, std::min(next_camera, next_state));
    }
  }

  void lease_lapsed() {
    const NavMode m = nav.status().mode;
    log::warn("control_lease_expired").kv("mode", config::enum_name(m));
    if (m == NavMode::navigating || m == NavMode::paused)
      nav.call([](Navigator& n, double) { n.stop("control lease expired (the operator's link is gone)"); });
  }

  // ---- the command worker (WebSocket commands, the lease watchdog): navigator commands can wait
  // for a plan in progress, which the I/O strands must not ----
  void post(std::function<void()> f) {
    {
      std::lock_guard g(work_mu);
      work.push_back(std::move(f));
    }
    work_cv.notify_one();
  }

  void worker_loop() {
    for (;;) {
      std::function<void()> f;
      {
        std::unique_lock g(work_mu);
        work_cv.wait(g, [&] { return !work.empty() || !running; });
        if (work.empty()) return;
        f = std::move(work.front());
        work.pop_front();
      }
      guarded("worker", f, [&](const std::string& what) { nav.fault("internal error on the worker thread: " + what); });
    }
  }

  // ---- commands shared by HTTP and WebSocket ----
  void require_lock(const std::string& lease) const {
    if (lock.permits(lease, now())) return;
    const auto c = lock.snapshot(now());
    throw HttpError(409, "control held",
                    "'" + c.holder + "' holds the control lock for " + std::to_string(static_cast<int>(c.expires_in_s + 0.5)) +
                        " s more (POST /api/v1/control with {\"force\": true} takes it over)");
  }

  // Runs a navigator command; its refusal (relnwm::Error) becomes 409 with the navigator's reason.
  void command(const NavigatorService::Command& c) {
    try {
      nav.call(c);
    } catch (const HttpError&) {
      throw;
    } catch (const NavigatorTimeout& e) {
      throw HttpError(503, "navigator busy", e.what());
    } catch (const Error& e) {
      throw HttpError(409, "refused", e.what());
    }
  }

  // `lease`: the caller's, checked again on the navigator thread at the moment a start or resume
  // commits the robot to move (prepare_motion can take seconds, and the lock can change hands meanwhile)
  void navigation(const std::string& op, const std::string& lease) {
    if ((op == "start" || op == "resume" || op == "stop") && nav.stop_driving("navigation: " + op))
      log::info("drive_stopped").kv("why", "navigation " + op);
    if (op == "start" || op == "resume") {  // the robot must be able to move first (the G1: its walk mode)
      if (nav.status().estop)  // before the walk mode is touched: a latched e-stop refuses anyway
        throw HttpError(409, "refused", "cannot " + op + ": the e-stop is latched (release it first)");
      try {
        robot.prepare_motion();
      } catch (const Error& e) {
        throw HttpError(409, "refused", std::string("the robot cannot move: ") + e.what());
      }
      if (const std::string f = robot.fault(); !f.empty()) throw HttpError(409, "refused", "robot link: " + f);
    }
    if (op == "start") {
      const NavMode before = nav.status().mode;
      command([this, lease](Navigator& n, double t) {
        commit_check(lease, "start");
        n.start(t);
      });
      if (before != NavMode::paused) {
        std::lock_guard g(mu);
        path.clear();
      }
    } else if (op == "pause") {
      command([](Navigator& n, double) { n.pause(); });
    } else if (op == "resume") {
      command([this, lease](Navigator& n, double t) {
        commit_check(lease, "resume");
        n.resume(t);
      });
    } else if (op == "stop") {
      command([](Navigator& n, double) { n.stop("operator stop"); });
    } else if (op == "release_estop") {
      command([](Navigator& n, double) { n.release_estop(); });
      robot.release_estop();  // the link's latch too (no start lifts it)
    } else {
      throw HttpError(400, "unknown command", "'" + op + "' (start, pause, resume, stop, release_estop, estop, ping, drive, drive_stop)");
    }
  }

  void commit_check(const std::string& lease, const char* op) const {
    if (!lock.permits(lease, now()))
      throw Error(std::string("cannot ") + op + ": the control lock changed hands while the robot was being prepared (" +
                  lock.snapshot(now()).holder + " holds it)");
  }

  void estop() {
    estops.inc();
    nav.estop();  // the robot halts now; the navigator latches at its next step
    log::warn("estop");
  }

  static std::string lease_of(const Request& r) {
    const std::string* h = r.header("x-relnwm-lease");
    return h ? *h : std::string();
  }

  Json goal_json(const Goal& g) {
    std::lock_guard l(mu);
    return {{"id", g.id},
            {"source", g.source},
            {"format", g.format},
            {"width", g.image.width},
            {"height", g.image.height},
            {"created", g.created},
            {"active", g.id == active_goal},
            {"place", g.place ? Json{{"x", (*g.place)[0]}, {"y", (*g.place)[1]}, {"yaw", (*g.place)[2]}} : Json(nullptr)},
            {"thumbnail_url", "/api/v1/goals/" + g.id + "/thumbnail.jpg"},
            {"image_url", "/api/v1/goals/" + g.id + "/image.jpg"}};
  }

  void activate(const std::shared_ptr<const Goal>& g) {
    command([g](Navigator& n, double) { n.set_goal(g->image); });
    std::lock_guard l(mu);
    active_goal = g->id;
    energy_history.clear();
    last_energy_stamp = -1;
  }

  std::shared_ptr<const Goal> goal_or_404(const std::string& id) {
    auto g = goals.get(id);
    if (!g) throw HttpError(404, "no such goal", "'" + id + "'");
    return g;
  }

  // The image of an upload: the raw body, or the file part of a multipart/form-data body.
  std::string_view upload_bytes(const Request& r) {
    const std::string* ct = r.header("content-type");
    if (ct) {
      if (auto boundary = http::multipart_boundary(*ct)) {
        const auto parts = http::parse_multipart(r.body, *boundary);
        for (const auto& p : parts)
          if (p.filename || p.name == "image" || p.name == "file" || p.name == "goal") return p.data;
        throw HttpError(400, "no image", "the multipart body has no file part (name it image, file or goal)");
      }
      const std::string type = lower(ct->substr(0, ct->find(';')));
      if (type.rfind("text/", 0) == 0 || type == "application/json" || type == "application/x-www-form-urlencoded")
        throw HttpError(400, "not an image", "Content-Type " + type + ": send the image itself (image/jpeg, image/png, image/webp)");
    }
    if (r.body.empty()) throw HttpError(400, "not an image", "the body is empty");
    return r.body;
  }

  std::shared_ptr<const Goal> store_upload(std::string_view bytes) {
    try {
      return goals.add(bytes_of(bytes), now());
    } catch (const GoalRejected& e) {
      throw HttpError(e.status(), e.status() == 413 ? "image too large" : "bad image", e.what());
    }
  }

  void add_routes() {
    auto& r = http.router();
    r.add("GET", "/api/v1/state", Access::read, "navigator state, pose, goal, link health, lock, histories",
          [this](const Request&) { return Response::json(state_json()); });
    r.add("GET", "/api/v1/plan", Access::read, "the latest plan (odometry frame)", [this](const Request&) {
      std::lock_guard g(mu);
      if (!plan_message) throw HttpError(503, "no plan yet", "the navigator has not planned since the start");
      return Response::text(*plan_message, "application/json");
    });
    r.add("GET", "/api/v1/camera.jpg", Access::read, "the newest camera frame (JPEG)", [this](const Request&) {
      std::shared_ptr<const std::string> jpeg;
      {
        std::lock_guard g(mu);
        jpeg = camera_jpeg;
      }
      if (!jpeg) throw HttpError(503, "no camera frame yet");
      Response res = Response::text(*jpeg, "image/jpeg");
      res.headers.emplace_back("Cache-Control", "no-store");
      return res;
    });
    r.add("GET", "/api/v1/goals", Access::read, "the goal gallery (oldest first)", [this](const Request&) {
      Json list = Json::array();
      for (const auto& g : goals.list()) list.push_back(goal_json(*g));
      std::lock_guard g(mu);
      return Response::json({{"goals", std::move(list)}, {"active", active_goal.empty() ? Json(nullptr) : Json(active_goal)}});
    });
    r.add("GET", "/api/v1/goals/{id}/thumbnail.jpg", Access::read, "a goal's thumbnail (JPEG)", [this](const Request& q) {
      const auto g = goal_or_404(q.params.at("id"));
      return Response::text(std::string(g->thumbnail.begin(), g->thumbnail.end()), "image/jpeg");
    });
    r.add("GET", "/api/v1/goals/{id}/image.jpg", Access::read, "a goal image (JPEG)", [this](const Request& q) {
      const auto g = goal_or_404(q.params.at("id"));
      const auto jpeg = robot::encode_jpeg(g->image, 90);
      return Response::text(std::string(jpeg.begin(), jpeg.end()), "image/jpeg");
    });
    r.add("POST", "/api/v1/goal", Access::control,
          "upload a goal photo (raw image body or multipart/form-data; ?activate=false only stores it)",
          [this](const Request& q) {
            require_lock(lease_of(q));
            const auto g = store_upload(upload_bytes(q));
            const auto it = q.query.find("activate");
            if (it == q.query.end() || it->second != "false") activate(g);
            log::info("goal_added").kv("id", g->id).kv("format", g->format).kv("width", g->image.width).kv("height", g->image.height);
            return Response::json(goal_json(*g), 201);
          });
    r.add("POST", "/api/v1/goal/from-camera", Access::control, "the current camera view as the goal",
          [this](const Request& q) {
            require_lock(lease_of(q));
            const auto f = robot.latest_frame();
            if (!f) throw HttpError(503, "no camera frame yet");
            const auto g = goals.add_frame(f->image, now());
            activate(g);
            return Response::json(goal_json(*g), 201);
          });
    r.add("POST", "/api/v1/goal/sample", Access::control,
          "sim: a view of a free place 2-5 m of free path away, rendered by the simulator, as the goal (?min_m, ?max_m; ?ahead_m: the view that far straight ahead)",
          [this](const Request& q) {
            require_lock(lease_of(q));
            auto number = [&](const char* key, double def) {
              const auto it = q.query.find(key);
              if (it == q.query.end()) return def;
              try {
                return std::stod(it->second);
              } catch (const std::exception&) {
                throw HttpError(400, "bad request", std::string(key) + ": not a number");
              }
            };
            const double lo = number("min_m", 2.0), hi = number("max_m", 5.0);
            if (!(lo >= 0 && hi >= lo)) throw HttpError(400, "bad request", "need 0 <= min_m <= max_m");
            std::optional<double> ahead;
            if (q.query.count("ahead_m")) {
              ahead = number("ahead_m", 0.0);
              if (!(*ahead > 0 && *ahead <= 20)) throw HttpError(400, "bad request", "ahead_m: must be in (0, 20]");
            }
            if (!sim_robot && !sim_views)
              throw HttpError(409, "no simulator", "mode " + cfg.mode + ": sampled goals need the simulator (mode sim or sim-dds)");
            std::pair<engine::Pose2, robot::RgbImage> view;
#if RELNWM_WITH_SIM
            try {
              if (sim_robot) {
                view = sim_robot->sample_goal_view(lo, hi, ++sample_seed, ahead);
              } else {
                const auto pose = robot.latest_pose();
                if (!pose) throw Error("no odometry from the simulator yet");
                view = sim_views->sample_goal_view(pose->first, lo, hi, ++sample_seed, ahead);
              }
            } catch (const Error& e) {
              throw HttpError(409, "no such place", e.what());
            }
#endif
            const auto g = goals.add_frame(view.second, now(), "sim",
                                           std::array<double, 3>{view.first.x, view.first.y, view.first.theta});
            activate(g);
            return Response::json(goal_json(*g), 201);
          });
    r.add("POST", "/api/v1/goals/{id}/activate", Access::control, "make a stored goal the navigator's goal",
          [this](const Request& q) {
            require_lock(lease_of(q));
            const auto g = goal_or_404(q.params.at("id"));
            activate(g);
            return Response::json(goal_json(*g));
          });
    r.add("DELETE", "/api/v1/goals/{id}", Access::control, "forget a goal (the active one: the robot stops)",
          [this](const Request& q) {
            require_lock(lease_of(q));
            const std::string id = q.params.at("id");
            goal_or_404(id);
            bool was_active;
            {
              std::lock_guard g(mu);
              was_active = active_goal == id;
            }
            if (was_active) {
              command([](Navigator& n, double) { n.clear_goal(); });
              std::lock_guard g(mu);
              active_goal.clear();
            }
            goals.remove(id);
            return Response{204, "application/json", "", {}};
          });
    for (const std::string op : {"start", "pause", "resume", "stop"}) {
      r.add("POST", "/api/v1/navigation/" + op, Access::control, "navigation: " + op, [this, op](const Request& q) {
        require_lock(lease_of(q));
        navigation(op, lease_of(q));
        return Response::json(state_json());
      });
    }
    r.add("POST", "/api/v1/estop", Access::read, "e-stop: stop now and latch (any client, no lock needed)",
          [this](const Request&) {
            estop();
            // the robot has halted; answer once the navigator has latched it (after its current step)
            command([](Navigator&, double) {});
            return Response::json(state_json());
          });
    r.add("POST", "/api/v1/drive", Access::control,
          "drive by hand: {vx, vy, omega} (m/s, rad/s) for teleop.deadman_s unless renewed; pauses navigation",
          [this](const Request& q) {
            const Json b = q.body.empty() ? Json::object() : http::json_body(q);
            if (!b.is_object()) throw HttpError(400, "bad request", "the body must be a JSON object");
            for (const auto& [k, v] : b.items())
              if (k != "vx" && k != "vy" && k != "omega") throw HttpError(400, "bad request", "unknown field '" + k + "' (vx, vy, omega)");
            return Response::json({{"drive", drive(b, lease_of(q), 0)}, {"state", state_json(false)}});
          });
    r.add("POST", "/api/v1/drive/stop", Access::read, "stop driving by hand now (any client, no lock needed)",
          [this](const Request&) {
            nav.stop_driving("stopped by the operator");
            return Response::json(state_json(false));
          });
    r.add("POST", "/api/v1/recording/start", Access::control,
          "record the run as a GNM-layout dataset (docs/api.md, \"Recording runs\") → the recording", [this](const Request& q) {
            require_lock(lease_of(q));
            if (!recorder) throw HttpError(409, "refused", "this server has no recorder (recorder.dir)");
            try {
              recorder->start("api");
            } catch (const Error& e) {
              throw HttpError(409, "refused", e.what());
            }
            return Response::json(recording_json());
          });
    r.add("POST", "/api/v1/recording/stop", Access::control, "end the recording in progress → the recording",
          [this](const Request& q) {
            require_lock(lease_of(q));
            if (recorder) recorder->stop("stopped by the operator");
            return Response::json(recording_json());
          });
    r.add("POST", "/api/v1/estop/release", Access::control, "release a latched e-stop", [this](const Request& q) {
      require_lock(lease_of(q));
      navigation("release_estop", lease_of(q));
      return Response::json(state_json());
    });
    r.add("POST", "/api/v1/control", Access::control, "take or renew the control lock ({\"name\", \"force\"})",
          [this](const Request& q) {
            std::string name = "client";
            bool force = false;
            if (!q.body.empty()) {
              const Json b = http::json_body(q);
              if (!b.is_object()) throw HttpError(400, "bad request", "the body must be a JSON object");
              for (const auto& [k, v] : b.items())
                if (k != "name" && k != "force") throw HttpError(400, "bad request", "unknown field '" + k + "' (name, force)");
              name = b.value("name", name);
              force = b.value("force", false);
            }
            name = http::utf8_prefix(name, 64);  // JSON strings are valid UTF-8: cut between characters
            const auto res = lock.acquire(name, lease_of(q), force, now());
            if (!res.granted)
              throw HttpError(409, "control held",
                              "'" + res.holder + "' holds the control lock for " +
                                  std::to_string(static_cast<int>(res.expires_in_s + 0.5)) +
                                  " s more (send {\"force\": true} to take it over)");
            if (force) log::warn("control_forced").kv("holder", res.holder);
            return Response::json({{"lease", res.lease}, {"holder", res.holder}, {"expires_in_s", res.expires_in_s},
                                   {"lease_s", lock.lease_s()}});
          });
    r.add("DELETE", "/api/v1/control", Access::control, "release the control lock (stops navigation)", [this](const Request& q) {
      const std::string lease = lease_of(q);
      require_lock(lease);
      // the holder letting go while the robot navigates leaves it without a dead-man: stop it first
      const NavMode m = nav.status().mode;
      if (lock.snapshot(now()).held && (m == NavMode::navigating || m == NavMode::paused))
        command([](Navigator& n, double) { n.stop("control released (its holder let go while navigating)"); });
      if (!lock.release(lease, now())) require_lock(lease);
      return Response{204, "application/json", "", {}};
    });
    r.add("POST", "/api/v1/plan", Access::control,
          "plan from images, moving nothing (multipart: T context parts oldest first, a goal part, optional config)",
          [this](const Request& q) { return Response::json(plan_from_images(q)); });
  }

  // What a request may ask of the planner (docs/api.md §POST /api/v1/plan): a plan's work grows with
  // samples x iterations x horizon, and the server's memory with samples x horizon.
  static constexpr int kMaxRequestSamples = 1024, kMaxRequestIterations = 10, kMaxRequestHorizon = 32;

  Json plan_from_images(const Request& q) {
    const std::string* ct = q.header("content-type");
    const auto boundary = ct ? http::multipart_boundary(*ct) : std::nullopt;
    if (!boundary)
      throw HttpError(400, "bad request", "POST /api/v1/plan takes multipart/form-data (parts context..., goal, config)");
    const int history = model.config().history;
    const auto parts = http::parse_multipart(q.body, *boundary, history + 2);
    // first what costs nothing: the parts' names and counts, the config, the images' headers
    std::vector<std::string_view> context_bytes;
    std::optional<std::string_view> goal_bytes;
    engine::PlannerConfig pc = cfg.navigator.planner;
    for (const auto& p : parts) {
      if (p.name == "context") {
        if (static_cast<int>(context_bytes.size()) == history)
          throw HttpError(400, "bad request", "more than " + std::to_string(history) + " context parts (the model's history T)");
        context_bytes.push_back(p.data);
      } else if (p.name == "goal") {
        if (goal_bytes) throw HttpError(400, "bad request", "more than one goal part");
        goal_bytes = p.data;
      } else if (p.name == "config") {
        Json base = config::to_json(pc);
        Json over;
        try {
          over = http::parse_untrusted_json(p.data);
        } catch (const std::exception& e) {
          throw HttpError(400, "malformed JSON", std::string("config part: ") + e.what());
        }
        if (!over.is_object()) throw HttpError(400, "bad request", "the config part must be a JSON object");
        base.merge_patch(over);
        try {
          pc = config::from_json<engine::PlannerConfig>(base, "config");
        } catch (const Error& e) {
          throw HttpError(400, "bad request", e.what());
        }
        if (pc.samples > kMaxRequestSamples || pc.iterations > kMaxRequestIterations || pc.horizon > kMaxRequestHorizon)
          throw HttpError(400, "bad request",
                          "config: samples <= " + std::to_string(kMaxRequestSamples) + ", iterations <= " +
                              std::to_string(kMaxRequestIterations) + ", horizon <= " + std::to_string(kMaxRequestHorizon) +
                              " (asked " + std::to_string(pc.samples) + ", " + std::to_string(pc.iterations) + ", " +
                              std::to_string(pc.horizon) + ")");
      } else {
        throw HttpError(400, "bad request", "unknown part '" + p.name + "' (context, goal, config)");
      }
    }
    if (!goal_bytes) throw HttpError(400, "bad request", "no goal part");
    std::int64_t pixels = 0;
    for (std::size_t i = 0; i <= context_bytes.size(); ++i) {
      const std::string_view b = i < context_bytes.size() ? context_bytes[i] : *goal_bytes;
      try {
        const auto h = robot::probe_image(bytes_of(b), "image");
        pixels += static_cast<std::int64_t>(h.width) * h.height;
      } catch (const Error&) {  // decode_upload below says what is wrong with it
      }
    }
    if (pixels > cfg.goals.max_request_pixels)
      throw HttpError(413, "image too large",
                      "the request's images hold " + std::to_string(pixels) + " pixels together, more than goals.max_request_pixels (" +
                          std::to_string(cfg.goals.max_request_pixels) + ")");
    // then the planner's turn, before anything is decoded: a second request is refused cheaply
    std::unique_lock g(image_planner_mu, std::try_to_lock);
    if (!g.owns_lock()) throw HttpError(503, "planner busy", "one POST /api/v1/plan at a time; retry");
    std::vector<robot::RgbImage> context;
    std::optional<robot::RgbImage> goal;
    try {
      for (const auto b : context_bytes)
        context.push_back(decode_upload(bytes_of(b), cfg.goals, "context image " + std::to_string(context.size() + 1)).image);
      goal = decode_upload(bytes_of(*goal_bytes), cfg.goals, "goal image").image;
    } catch (const GoalRejected& e) {
      throw HttpError(e.status(), e.status() == 413 ? "image too large" : "bad image", e.what());
    }
    ImagePlanner::Result res;
    try {
      const auto turn = lane.enter();  // after the navigator's plan in progress, if any
      res = image_planner.plan(context, *goal, pc);
    } catch (const Error& e) {
      throw HttpError(400, "bad request", e.what());
    }
    Json j = plan_json(res.plan, nullptr);
    j["timings"]["encode_ms"] = res.encode_ms;
    j.erase("type");
    return j;
  }

  // ---- WebSocket commands ----
  void on_ws(http::ClientId client, std::string_view text, http::Scope scope) {
    Json m;
    try {
      m = http::parse_untrusted_json(text);
    } catch (const std::exception&) {
      http.send_reply(client, http::dump_json(Json{{"type", "reply"}, {"ok", false}, {"error", "malformed JSON"}}));
      return;
    }
    if (m.is_object() && m.size() == 1 && m.contains("token")) {  // already authenticated (cookie): say so again
      http.send_reply(client, http::dump_json(Json{{"type", "auth"}, {"ok", true}, {"client", client},
                                                   {"scope", scope == http::Scope::control ? "control" : "view"}}));
      return;
    }
    const Json id = m.is_object() && m.contains("id") ? m["id"] : Json(nullptr);
    auto fail = [&](const std::string& error, const std::string& detail) {
      http.send_reply(client, http::dump_json(Json{{"type", "reply"}, {"id", id}, {"ok", false}, {"error", error}, {"detail", detail}}));
    };
    if (!m.is_object() || m.value("type", "") != "command" || !m.contains("op") || !m["op"].is_string())
      return fail("bad request", "expected {\"type\": \"command\", \"id\": N, \"op\": \"...\"}");
    const std::string op = m["op"];
    const std::string lease = m.contains("lease") && m["lease"].is_string() ? m["lease"].get<std::string>() : "";
    if (op == "estop") {  // at once, on this strand: no lock, no waiting for the navigator
      estop();
      http.send_reply(client, http::dump_json(Json{{"type", "reply"}, {"id", id}, {"ok", true}}));
      return;
    }
    if (op == "ping") {
      http.send_reply(client, http::dump_json(Json{{"type", "reply"}, {"id", id}, {"ok", true}, {"time", now()}}));
      return;
    }
    if (scope != http::Scope::control && op != "drive_stop")  // a watcher may stop, never move or unlatch
      return fail("forbidden", "a view token watches: '" + op + "' needs the control token");
    if (op == "drive" || op == "drive_stop") {  // on this strand too: ~10 per second while a key is held
      Json reply{{"type", "reply"}, {"id", id}};
      try {
        for (const auto& [k, v] : m.items())
          if (k != "type" && k != "id" && k != "op" && k != "lease" && (op == "drive_stop" || (k != "vx" && k != "vy" && k != "omega")))
            throw HttpError(400, "bad request", "unknown field '" + k + "' of " + op);
        if (op == "drive") {
          reply["drive"] = drive(m, lease, client);
        } else {
          nav.stop_driving("stopped by the operator");
        }
        reply["ok"] = true;
      } catch (const HttpError& e) {
        reply["ok"] = false;
        reply["error"] = e.error();
        reply["detail"] = e.detail();
      }
      http.send_reply(client, http::dump_json(reply));
      return;
    }
    post([this, client, id, op, lease] {
      Json reply{{"type", "reply"}, {"id", id}};
      try {
        require_lock(lease);
        navigation(op, lease);
        reply["ok"] = true;
        reply["state"] = state_json();
      } catch (const HttpError& e) {
        reply["ok"] = false;
        reply["error"] = e.error();
        reply["detail"] = e.detail();
      } catch (const Error& e) {  // the navigator has stopped (shutdown)
        reply["ok"] = false;
        reply["error"] = "unavailable";
        reply["detail"] = e.what();
      }
      http.send_reply(client, http::dump_json(reply));
    });
  }

  void start() {
    robot.start();
    nav.start();
    running = true;
    worker_thread = std::thread([this] { worker_loop(); });
    streams_thread = std::thread([this] { streams_loop(); });
    if (recorder) {
      recorder_thread = std::thread([this] { recorder_loop(); });
      if (cfg.recorder.on_start) recorder->start("recorder.on_start");
    }
    http.start();
  }

  void stop() {
    // the robot first (SIGTERM, SIGINT): halted before the HTTP server stops, so that a handler busy
    // in /api/v1/plan or a slow client cannot delay it
    nav.stop();
    http.stop();
    if (!running.exchange(false)) return;
    {
      std::lock_guard g(run_mu);  // the streams thread is between its check and its wait, or waiting
    }
    run_cv.notify_all();
    {
      std::lock_guard g(work_mu);  // likewise the worker
    }
    work_cv.notify_all();
    {
      std::lock_guard g(rec_mu);
    }
    rec_cv.notify_all();
    if (streams_thread.joinable()) streams_thread.join();
    if (recorder_thread.joinable()) recorder_thread.join();
    if (recorder) recorder->stop("the server stopped");
    if (worker_thread.joinable()) worker_thread.join();
    robot.stop();
  }
};

OnboardServer::OnboardServer(ServeConfig config, const engine::VitEncoder& encoder, const engine::WorldModel& model,
                             std::optional<Recognizer> recognizer) {
  config.validate();
  impl_ = std::make_unique<Impl>(std::move(config), encoder, model, recognizer);
}

OnboardServer::~OnboardServer() { stop(); }

void OnboardServer::start() { impl_->start(); }
void OnboardServer::stop() {
  if (impl_) impl_->stop();
}
int OnboardServer::port() const { return impl_->http.port(); }
const std::string& OnboardServer::token() const { return impl_->http.token(); }
double OnboardServer::now() const { return impl_->now(); }

}  // namespace relnwm::server
