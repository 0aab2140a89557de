#include "server/eval/navigate_eval.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include "engine/core/error.hpp"
#include "engine/rng.hpp"
#include "robot/image_io.hpp"
#include "robot/sim/map_image.hpp"

namespace relnwm::server {

namespace sim = robot::sim;

void NavigateEvalConfig::validate() const {
  sim.validate();
  navigator.validate();
  if (!(min_goal_path_m > 0 && max_goal_path_m >= min_goal_path_m))
    throw Error("min_goal_path_m, max_goal_path_m: need 0 < min <= max");
  if (!(success_radius_m > 0)) throw Error("success_radius_m: must be > 0");
  if (max_steps < 1) throw Error("max_steps: must be >= 1");
  if (!(goal_clearance_m >= 0)) throw Error("goal_clearance_m: must be >= 0");
  if (!(latency_factor >= 0 && std::isfinite(latency_factor))) throw Error("latency_factor: must be >= 0");
  if (!(fixed_latency_s >= 0 && std::isfinite(fixed_latency_s))) throw Error("fixed_latency_s: must be >= 0");
  if (!(control_hz >= 4 && control_hz <= 1000)) throw Error("control_hz: must be in [4, 1000]");
  follower.validate();
  safety.validate();
}

std::uint64_t episode_seed(std::uint64_t seed, int episode) {
  engine::Rng r(seed ^ engine::Rng::stream_of("relnwm-eval-navigate"), static_cast<std::uint64_t>(episode) + 1);
  return r.next_u64();
}

namespace {

double distance(const sim::Pose2& a, const sim::Pose2& b) { return std::hypot(a.x - b.x, a.y - b.y); }

// Whether a disc of `radius` moves from a to b in a straight line without touching anything.
bool straight_line_free(const sim::OccupancyGrid& grid, const sim::Pose2& a, const sim::Pose2& b, double radius) {
  const double d = distance(a, b);
  const int n = std::max(1, static_cast<int>(std::ceil(d / (0.5 * grid.resolution()))));
  for (int i = 0; i <= n; ++i) {
    const double t = static_cast<double>(i) / n;
    if (!grid.is_free(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y), radius)) return false;
  }
  return true;
}

// The heading of a path's last `span` metres: from the point that far back along it to its end.
double arrival_heading(const std::vector<sim::Point>& path, double span) {
  if (path.size() < 2) return 0;
  const sim::Point& end = path.back();
  double left = span;
  sim::Point from = path[path.size() - 2];
  for (std::size_t i = path.size() - 1; i > 0; --i) {
    const double seg = std::hypot(path[i].x - path[i - 1].x, path[i].y - path[i - 1].y);
    from = path[i - 1];
    left -= seg;
    if (left <= 0) break;
  }
  return std::atan2(end.y - from.y, end.x - from.x);
}

}  // namespace

EpisodeResult run_episode(const NavigateEvalConfig& config, const engine::VitEncoder& encoder,
                          const engine::WorldModel& model, std::uint64_t world_seed, int index,
                          std::optional<Recognizer> recognizer) {
  sim::Simulator s(config.sim, world_seed);
  const auto& grid = s.world().grid;
  const double radius = config.sim.robot.radius;
  EpisodeResult r;
  r.index = index;
  r.world_seed = world_seed;
  r.family = std::string(config::enum_name(s.world().family));
  r.start = s.pose();
  engine::Rng rng(world_seed, engine::Rng::stream_of("goal"));
  bool found = false;
  for (int attempt = 0; attempt < 1000 && !found; ++attempt) {
    const sim::Pose2 g = grid.sample_free_pose(rng, std::max(config.goal_clearance_m, radius));
    const double d = grid.geodesic_distance(r.start.x, r.start.y, g.x, g.y, radius);
    if (config.goal_in_view && !straight_line_free(grid, r.start, g, radius)) continue;
    if (d >= config.min_goal_path_m && d <= config.max_goal_path_m) {
      r.goal = g;
      r.shortest_path_m = d;
      r.goal_in_sight = straight_line_free(grid, r.start, g, 1e-6);  // every free cell has clearance >= half a cell
      if (config.goal_heading == GoalHeading::path)
        r.goal.yaw = arrival_heading(grid.geodesic_path(r.start.x, r.start.y, g.x, g.y, radius), 1.0);
      found = true;
    }
  }
  if (!found)
    throw Error("world " + std::to_string(world_seed) + ": no goal " + std::to_string(config.min_goal_path_m) + "–" +
                std::to_string(config.max_goal_path_m) + " m of free path from the start" +
                (config.goal_in_view ? " in a straight line" : ""));
  if (config.goal_in_view) {  // turn the start to see the goal, off centre by up to the view less 10°
    const double half = (0.5 * config.sim.camera.hfov_deg - 10.0) * 3.14159265358979323846 / 180.0;
    r.start.yaw = std::atan2(r.goal.y - r.start.y, r.goal.x - r.start.x) + std::max(0.0, half) * rng.uniform_pm1();
    s.reset(r.start);
  }

  Navigator nav(config.navigator, encoder, model,
                std::make_unique<ModelledLatencyExecutor>(config.clock, config.latency_factor, config.fixed_latency_s),
                recognizer);
  nav.set_goal(sim::to_rgb_image(s.render_at(r.goal)));
  // control ticks at control_hz (the follower, odometry), a camera frame every model period
  const double period = nav.config().planner.step_seconds;
  const int ticks_per_frame = std::max(1, static_cast<int>(std::lround(period * config.control_hz)));
  const double dt = period / ticks_per_frame;
  robot::WaypointFollower follower(config.follower);
  const robot::SafetyFilter safety(config.safety);
  double now = 0, plan_ms = 0, latency_s = 0;
  nav.start(now);
  r.path.push_back(r.start);
  r.end_reason = "step limit";
  const long long ticks = static_cast<long long>(config.max_steps) * ticks_per_frame;
  for (long long tick = 0; tick < ticks; ++tick) {
    const sim::Pose2 p = s.pose();
    if (tick % ticks_per_frame == 0) {
      nav.on_frame(sim::to_rgb_image(s.render()), now);
      if (nav.config().memory.enabled) nav.on_scan(s.scan(), now);  // the memory's open directions
    }
    nav.on_odometry({p.x, p.y, p.yaw}, now);
    const int plans_before = nav.status().plans;
    const MotionCommand c = nav.tick(now);  // a plan started here is used when the clock has run on by its latency
    if (nav.status().plans > plans_before) {
      plan_ms += nav.status().last_plan_ms;
      latency_s += nav.last_plan()->latency_s;
    }
    for (const auto& e : nav.take_events()) r.arrival_rejections += e.event == "arrival_rejected";
    if (c.kind == MotionCommand::Kind::follow) follower.set_path(c.waypoints);
    if (c.kind == MotionCommand::Kind::stop) follower.clear();
    const NavigatorStatus st = nav.status();
    if (st.mode != NavMode::navigating) {
      r.arrived = st.mode == NavMode::arrived;
      r.end_reason = st.reason;
      break;
    }
    const robot::Velocity v = safety.filter_now(follower.step({p.x, p.y, p.yaw}, now, dt), [&] { return s.scan(); });
    s.step(dt, {v.vx, v.vy, v.omega});
    now = static_cast<double>(tick + 1) * dt;
    r.path_m += distance(p, s.pose());
    r.time_s = now;
    if ((tick + 1) % ticks_per_frame == 0) {
      r.path.push_back(s.pose());
      r.steps = static_cast<int>((tick + 1) / ticks_per_frame);
    }
  }
  const NavigatorStatus st = nav.status();
  r.plan_extensions = st.plan_extensions;
  r.still_ratio = st.navigating_s > 0 ? st.still_s / st.navigating_s : 0.0;
  r.phase_s = st.phase_s;
  r.loop_ms = st.tick_ms - plan_ms;
  r.memory_ms = st.memory_ms;
  r.frames = st.encoded_frames;
  r.final_pose = s.pose();
  r.final_distance_m = distance(r.final_pose, r.goal);
  measure_approach(r, config.success_radius_m);
  r.success = r.arrived && r.final_distance_m <= config.success_radius_m;
  r.spl = r.success ? r.shortest_path_m / std::max(r.path_m, r.shortest_path_m) : 0.0;
  r.collisions = s.collisions();
  r.plans = nav.status().plans;
  r.mean_plan_ms = r.plans ? plan_ms / r.plans : 0.0;
  r.mean_latency_s = r.plans ? latency_s / r.plans : 0.0;
  return r;
}

void measure_approach(EpisodeResult& e, double success_radius_m) {
  e.closest_distance_m = e.path.empty() ? distance(e.final_pose, e.goal) : std::numeric_limits<double>::infinity();
  e.reached = false;
  e.reached_path_m = 0;
  double walked = 0;
  for (std::size_t i = 0; i < e.path.size(); ++i) {
    if (i > 0) walked += distance(e.path[i - 1], e.path[i]);
    const double d = distance(e.path[i], e.goal);
    e.closest_distance_m = std::min(e.closest_distance_m, d);
    if (!e.reached && d <= success_radius_m) {
      e.reached = true;
      e.reached_path_m = walked;
    }
  }
}

NavigateSummary summarize(const std::vector<EpisodeResult>& episodes) {
  NavigateSummary s;
  s.episodes = static_cast<int>(episodes.size());
  if (episodes.empty()) return s;
  int plans = 0, frames = 0;
  double plan_ms = 0, latency = 0;
  for (const auto& e : episodes) {
    GoalSplit& g = e.goal_in_sight ? s.in_sight : s.out_of_sight;
    ++g.episodes;
    g.success_rate += e.success;
    g.spl += e.spl;
    g.never_within_2m += e.closest_distance_m > 2.0;
    s.mean_time_s += e.time_s;
    for (std::size_t k = 0; k < e.phase_s.size(); ++k) s.phase_share[k] += e.phase_s[k];
    s.loop_ms_per_frame += e.loop_ms, s.memory_ms_per_frame += e.memory_ms, frames += e.frames;
    s.mean_path_m += e.path_m;
    s.success_rate += e.success;
    s.spl += e.spl;
    s.collisions += e.collisions;
    s.episodes_with_collisions += e.collisions > 0;
    s.success_rate_2m += e.arrived && e.final_distance_m <= 2.0;
    s.never_within_2m += e.closest_distance_m > 2.0;
    s.mean_final_distance_m += e.final_distance_m;
    s.reached_rate += e.reached;
    if (e.reached) s.reached_spl += e.shortest_path_m / std::max(e.reached_path_m, e.shortest_path_m);
    plans += e.plans;
    plan_ms += e.mean_plan_ms * e.plans;
    latency += e.mean_latency_s * e.plans;
    s.still_ratio += e.still_ratio;
    s.false_arrivals += e.arrived && !e.success;
    s.arrival_rejections += e.arrival_rejections;
  }
  s.mean_latency_s = plans ? latency / plans : 0.0;
  s.still_ratio /= s.episodes;
  s.collisions_per_episode = static_cast<double>(s.collisions) / s.episodes;
  s.success_rate /= s.episodes;
  s.success_rate_2m /= s.episodes;
  s.spl /= s.episodes;
  s.mean_final_distance_m /= s.episodes;
  s.mean_time_s /= s.episodes;
  s.mean_path_m /= s.episodes;
  s.memory_share = s.loop_ms_per_frame > 0 ? s.memory_ms_per_frame / s.loop_ms_per_frame : 0.0;
  s.loop_ms_per_frame = frames ? s.loop_ms_per_frame / frames : 0.0;
  s.memory_ms_per_frame = frames ? s.memory_ms_per_frame / frames : 0.0;
  double phases = 0;
  for (double v : s.phase_share) phases += v;
  for (double& v : s.phase_share) v = phases > 0 ? v / phases : 0.0;
  for (GoalSplit* g : {&s.in_sight, &s.out_of_sight})
    if (g->episodes > 0) g->success_rate /= g->episodes, g->spl /= g->episodes;
  s.reached_rate /= s.episodes;
  s.reached_spl /= s.episodes;
  s.mean_plan_ms = plans ? plan_ms / plans : 0.0;
  return s;
}

namespace {
config::Json phases_json(const std::array<double, 5>& v) {
  config::Json j = config::Json::object();
  for (std::size_t k = 0; k < v.size(); ++k) j[std::string(config::enum_name(static_cast<NavPhase>(k)))] = v[k];
  return j;
}
config::Json pose_json(const sim::Pose2& p) { return {{"x", p.x}, {"y", p.y}, {"yaw", p.yaw}}; }
sim::Pose2 pose_of(const config::Json& j) { return {j.at("x").get<double>(), j.at("y").get<double>(), j.at("yaw").get<double>()}; }
}  // namespace

config::Json episode_json(const EpisodeResult& e) {
  config::Json path = config::Json::array();
  for (const auto& p : e.path) path.push_back({p.x, p.y, p.yaw});
  return {{"index", e.index},
          {"world_seed", e.world_seed},
          {"family", e.family},
          {"start", pose_json(e.start)},
          {"goal", pose_json(e.goal)},
          {"final", pose_json(e.final_pose)},
          {"shortest_path_m", e.shortest_path_m},
          {"goal_in_sight", e.goal_in_sight},
          {"path_m", e.path_m},
          {"time_s", e.time_s},
          {"final_distance_m", e.final_distance_m},
          {"closest_distance_m", e.closest_distance_m},
          {"reached", e.reached},
          {"reached_path_m", e.reached_path_m},
          {"arrived", e.arrived},
          {"success", e.success},
          {"spl", e.spl},
          {"steps", e.steps},
          {"collisions", e.collisions},
          {"plans", e.plans},
          {"mean_plan_ms", e.mean_plan_ms},
          {"mean_latency_s", e.mean_latency_s},
          {"plan_extensions", e.plan_extensions},
          {"still_ratio", e.still_ratio},
          {"phase_s", phases_json(e.phase_s)},
          {"loop_ms", e.loop_ms},
          {"memory_ms", e.memory_ms},
          {"frames", e.frames},
          {"arrival_rejections", e.arrival_rejections},
          {"end_reason", e.end_reason},
          {"path", std::move(path)}};
}

EpisodeResult episode_from_json(const config::Json& j) {
  EpisodeResult e;
  e.index = j.at("index").get<int>();
  e.world_seed = j.at("world_seed").get<std::uint64_t>();
  e.family = j.at("family").get<std::string>();
  e.start = pose_of(j.at("start"));
  e.goal = pose_of(j.at("goal"));
  e.final_pose = pose_of(j.at("final"));
  e.shortest_path_m = j.at("shortest_path_m").get<double>();
  e.goal_in_sight = j.at("goal_in_sight").get<bool>();
  e.path_m = j.at("path_m").get<double>();
  e.time_s = j.at("time_s").get<double>();
  e.final_distance_m = j.at("final_distance_m").get<double>();
  e.closest_distance_m = j.at("closest_distance_m").get<double>();
  e.reached = j.at("reached").get<bool>();
  e.reached_path_m = j.at("reached_path_m").get<double>();
  e.arrived = j.at("arrived").get<bool>();
  e.success = j.at("success").get<bool>();
  e.spl = j.at("spl").get<double>();
  e.steps = j.at("steps").get<int>();
  e.collisions = j.at("collisions").get<int>();
  e.plans = j.at("plans").get<int>();
  e.mean_plan_ms = j.at("mean_plan_ms").get<double>();
  e.mean_latency_s = j.at("mean_latency_s").get<double>();
  e.plan_extensions = j.at("plan_extensions").get<int>();
  e.still_ratio = j.at("still_ratio").get<double>();
  e.loop_ms = j.at("loop_ms").get<double>();
  e.memory_ms = j.at("memory_ms").get<double>();
  e.frames = j.at("frames").get<int>();
  for (std::size_t k = 0; k < e.phase_s.size(); ++k)
    e.phase_s[k] = j.at("phase_s").at(std::string(config::enum_name(static_cast<NavPhase>(k)))).get<double>();
  e.arrival_rejections = j.value("arrival_rejections", 0);  // journals written before verified arrival have none
  e.end_reason = j.at("end_reason").get<std::string>();
  for (const auto& p : j.at("path")) e.path.push_back({p.at(0).get<double>(), p.at(1).get<double>(), p.at(2).get<double>()});
  return e;
}

namespace {
config::Json split_json(const GoalSplit& g) {
  return {{"episodes", g.episodes}, {"success_rate", g.success_rate}, {"spl", g.spl}, {"never_within_2m", g.never_within_2m}};
}
}  // namespace

config::Json navigate_json(const NavigateEvalConfig& config, const NavigateSummary& summary,
                           const std::vector<EpisodeResult>& episodes) {
  config::Json j = {{"success_rate", summary.success_rate},
                    {"spl", summary.spl},
                    {"collisions", summary.collisions},
                    {"success_rate_2m", summary.success_rate_2m},
                    {"never_within_2m", summary.never_within_2m},
                    {"collisions_per_episode", summary.collisions_per_episode},
                    {"episodes_with_collisions", summary.episodes_with_collisions},
                    {"mean_plan_ms", summary.mean_plan_ms},
                    {"mean_latency_s", summary.mean_latency_s},
                    {"still_ratio", summary.still_ratio},
                    {"phase_share", phases_json(summary.phase_share)},
                    {"loop_ms_per_frame", summary.loop_ms_per_frame},
                    {"memory_ms_per_frame", summary.memory_ms_per_frame},
                    {"memory_share", summary.memory_share},
                    {"mean_final_distance_m", summary.mean_final_distance_m},
                    {"mean_time_s", summary.mean_time_s},
                    {"mean_path_m", summary.mean_path_m},
                    {"in_sight", split_json(summary.in_sight)},
                    {"out_of_sight", split_json(summary.out_of_sight)},
                    {"false_arrivals", summary.false_arrivals},
                    {"arrival_rejections", summary.arrival_rejections},
                    {"reached_rate", summary.reached_rate},
                    {"reached_spl", summary.reached_spl},
                    {"episodes", summary.episodes},
                    {"config", config::to_json(config)},
                    {"records", config::Json::array()}};
  for (const auto& e : episodes) j["records"].push_back(episode_json(e));
  return j;
}

std::string navigate_markdown(const NavigateSummary& s, const std::vector<EpisodeResult>& episodes) {
  std::string md;
  char buf[1024];
  std::snprintf(buf, sizeof buf,
                "| episodes | success rate | SPL | success at 2 m | never within 2 m | collisions (per episode; episodes with any) "
                "| mean plan ms | mean final distance (m) "
                "| came within the radius | SPL had it stopped there | false arrivals | arrivals rejected |\n"
                "|---|---|---|---|---|---|---|---|---|---|---|---|\n| %d | %.1f %% | %.3f | %.1f %% | %d | %d (%.2f; %d) | %.0f | %.2f | %.1f %% | %.3f | %d | %d |\n\n",
                s.episodes, 100 * s.success_rate, s.spl, 100 * s.success_rate_2m, s.never_within_2m, s.collisions,
                s.collisions_per_episode, s.episodes_with_collisions,
                s.mean_plan_ms, s.mean_final_distance_m,
                100 * s.reached_rate, s.reached_spl, s.false_arrivals, s.arrival_rejections);
  md += buf;
  std::snprintf(buf, sizeof buf,
                "| goal | episodes | success rate | SPL | never within 2 m |\n|---|---|---|---|---|\n"
                "| in sight of the start | %d | %.1f %% | %.3f | %d |\n| out of sight | %d | %.1f %% | %.3f | %d |\n\n"
                "Mean time %.1f s (simulated), mean path %.2f m. Time navigating by phase: scan %.0f %%, turn %.0f %%, "
                "plan %.0f %%, verify %.0f %%, explore %.0f %%. The navigator's loop without plans: %.1f ms a frame, of "
                "which the memory %.2f ms (%.1f %%).\n\n",
                s.in_sight.episodes, 100 * s.in_sight.success_rate, s.in_sight.spl, s.in_sight.never_within_2m,
                s.out_of_sight.episodes, 100 * s.out_of_sight.success_rate, s.out_of_sight.spl, s.out_of_sight.never_within_2m,
                s.mean_time_s, s.mean_path_m, 100 * s.phase_share[0], 100 * s.phase_share[1], 100 * s.phase_share[2],
                100 * s.phase_share[3], 100 * s.phase_share[4], s.loop_ms_per_frame, s.memory_ms_per_frame,
                100 * s.memory_share);
  md += buf;
  md += "| # | world | in sight | shortest path (m) | path (m) | time (s) | final distance (m) | closest (m) | arrived | success | SPL | steps "
        "| collisions | end |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  for (const auto& e : episodes) {
    std::snprintf(buf, sizeof buf, "| %d | %s | %s | %.2f | %.2f | %.1f | %.2f | %.2f | %s | %s | %.3f | %d | %d | %s |\n", e.index,
                  e.family.c_str(), e.goal_in_sight ? "yes" : "no", e.shortest_path_m, e.path_m, e.time_s, e.final_distance_m, e.closest_distance_m,
                  e.arrived ? "yes" : "no",
                  e.success ? "yes" : "no", e.spl, e.steps, e.collisions, e.end_reason.c_str());
    md += buf;
  }
  return md;
}

void write_episode_png(const std::string& path, const NavigateEvalConfig& config, const EpisodeResult& e) {
  const sim::World world = sim::generate_world(config.sim.world, e.world_seed);
  sim::MapImage img(world.grid, 2);
  img.path(e.path, {40, 80, 230});
  img.pose(e.start, config.sim.robot.radius, {30, 160, 40});
  img.pose(e.goal, config.sim.robot.radius, {220, 40, 40});
  img.pose(e.final_pose, 0.6 * config.sim.robot.radius, {40, 80, 230});
  robot::write_png(path, img.width(), img.height(), img.rgb());
}

}  // namespace relnwm::server
