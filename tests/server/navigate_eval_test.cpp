// Closed-loop episodes (server/eval/navigate_eval.cpp) on a small random encoder and world model:
// the mechanics (goal distance, stepping, records, pictures), not navigation skill.
#include "server/eval/navigate_eval.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "robot/image_io.hpp"
#include "tests/server/small_nets.hpp"
#include "tests/test_util.hpp"

namespace relnwm::server {
namespace {

// Short episodes with a small one-iteration planner on one thread.
NavigateEvalConfig tiny_eval(int max_steps, int samples, int elites) {
  NavigateEvalConfig c;
  c.max_steps = max_steps;
  c.navigator.planner.samples = samples;
  c.navigator.planner.iterations = 1;
  c.navigator.planner.elites = elites;
  c.navigator.threads = 1;
  c.clock = PlanClock::fixed;  // repeatable: the measured clock depends on the machine
  c.fixed_latency_s = 0.3;
  return c;
}

TEST(NavigateEval, RunsAnEpisodeAndRecordsIt) {
  const test::SmallNets nets;
  const auto& enc = nets.encoder;
  const auto& model = nets.model;
  NavigateEvalConfig cfg = tiny_eval(10, 12, 3);
  cfg.navigator.arrival_energy = 0;  // never arrives: the episode runs to the step limit
  cfg.navigator.scan_on_start = false;  // plans from the 4th frame
  const auto r = run_episode(cfg, enc, model, episode_seed(7, 0), 0);
  EXPECT_GE(r.shortest_path_m, 2.0);
  EXPECT_LE(r.shortest_path_m, 5.0);
  EXPECT_EQ(r.steps, 10);
  EXPECT_EQ(r.path.size(), 11u);
  EXPECT_FALSE(r.arrived);
  EXPECT_FALSE(r.success);
  EXPECT_EQ(r.spl, 0.0);
  EXPECT_EQ(r.end_reason, "step limit");
  EXPECT_GE(r.plans, 2);  // from the 4th frame on, each 0.3 s late, then every 2 steps it walks
  EXPECT_GT(r.path_m, 0.0);  // it moved
  EXPECT_LE(r.path_m, 10 * 0.25 * 0.8 + 1e-6);  // within the speed limit
  double closest = 1e9;  // the episode's approach is measured on its own path
  for (const auto& p : r.path) closest = std::min(closest, std::hypot(p.x - r.goal.x, p.y - r.goal.y));
  EXPECT_DOUBLE_EQ(r.closest_distance_m, closest);
  EXPECT_EQ(r.reached, closest <= cfg.success_radius_m);
  // the same seed, the same episode
  const auto again = run_episode(cfg, enc, model, episode_seed(7, 0), 0);
  EXPECT_EQ(again.final_pose.x, r.final_pose.x);
  EXPECT_NE(episode_seed(7, 0), episode_seed(7, 1));

  const auto s = summarize({r});
  const auto j = navigate_json(cfg, s, {r});
  for (const char* key : {"success_rate", "spl", "collisions", "mean_plan_ms", "reached_rate", "reached_spl", "records", "config"})
    EXPECT_TRUE(j.contains(key)) << key;
  EXPECT_EQ(j["records"][0]["path"].size(), 11u);
  EXPECT_NE(navigate_markdown(s, {r}).find("| 1 | 0.0 % |"), std::string::npos);
  test::TempDir dir;
  write_episode_png(dir.file("e.png"), cfg, r);
  const auto img = robot::load_image(dir.file("e.png"));
  EXPECT_GT(img.width, 50);
}

// The evaluation sees the clock: with a latency the robot walks on what it was sent while the
// planner thinks, plans come back to back (fewer than with the clock frozen), and the latency is
// reported; frozen, plans are used at once.
TEST(NavigateEval, TheClockRunsOnWhileThePlannerThinks) {
  const test::SmallNets nets;
  NavigateEvalConfig cfg = tiny_eval(24, 12, 3);
  cfg.navigator.arrival_energy = 0;
  cfg.navigator.scan_on_start = false;
  cfg.fixed_latency_s = 1.5;
  cfg.safety.enabled = false;  // the random nets' plans walk into walls; the filter would hold the robot there
  const auto slow = run_episode(cfg, nets.encoder, nets.model, episode_seed(7, 0), 0);
  cfg.clock = PlanClock::frozen;
  const auto frozen = run_episode(cfg, nets.encoder, nets.model, episode_seed(7, 0), 0);
  EXPECT_NEAR(slow.mean_latency_s, 1.5, 1e-6);
  EXPECT_EQ(frozen.mean_latency_s, 0.0);
  EXPECT_LT(slow.plans, frozen.plans);  // one every 1.5 s against one every 2 frames (0.5 s)
  EXPECT_GT(slow.plan_extensions, 0);   // a plan's 2 s end before the next arrives: extended
  EXPECT_EQ(frozen.plan_extensions, 0);
  EXPECT_GT(slow.path_m, 0.0);
  EXPECT_LT(slow.still_ratio, 0.5);  // it walks while it thinks (it stands only before the first plan)
}

// The motion layer is the G1 link's WaypointFollower with its limits, not an ideal one.
TEST(NavigateEval, TheWaypointFollowerDrivesTheRobot) {
  const test::SmallNets nets;
  NavigateEvalConfig cfg = tiny_eval(16, 12, 3);
  cfg.navigator.arrival_energy = 0;
  cfg.navigator.scan_on_start = false;
  cfg.safety.enabled = false;  // the limits under test, not the filter's braking before walls
  const auto free = run_episode(cfg, nets.encoder, nets.model, episode_seed(7, 0), 0);
  cfg.follower.limits.max_forward_mps = 0.1;
  cfg.follower.limits.max_lateral_mps = 0.05;
  cfg.follower.limits.max_yaw_rate_rps = 0.1;
  const auto slow = run_episode(cfg, nets.encoder, nets.model, episode_seed(7, 0), 0);
  EXPECT_GT(free.path_m, 0.0);
  EXPECT_LE(slow.path_m, 16 * 0.25 * std::hypot(0.1, 0.05) + 1e-3);  // the follower's limits, not the simulator's 0.8 m/s
  EXPECT_LT(slow.path_m, free.path_m);
}

// What a perfect arrival test would have made of a path: the first pose within the radius, the
// path walked until then, and the SPL had the robot stopped there; a declared arrival elsewhere
// changes neither.
TEST(NavigateEval, MeasuresTheClosestApproach) {
  EpisodeResult a;
  a.goal = {3, 0, 0};
  a.shortest_path_m = 2.0;
  for (int i = 0; i <= 8; ++i) a.path.push_back({0.5 * i, 0, 0});  // passes the goal, 0.5 m apart
  a.final_pose = a.path.back();
  a.arrived = true;  // a false arrival 1 m past the goal
  a.final_distance_m = 1.0;
  measure_approach(a, 1.0);
  EXPECT_DOUBLE_EQ(a.closest_distance_m, 0.0);
  EXPECT_TRUE(a.reached);
  EXPECT_DOUBLE_EQ(a.reached_path_m, 2.0);  // at x = 2, 1 m before the goal
  EpisodeResult b;
  b.goal = {0, 5, 0};
  b.shortest_path_m = 5.0;
  b.path = {{0, 0, 0}, {0, 3, 0}, {0, 3.5, 0}};
  measure_approach(b, 1.0);
  EXPECT_DOUBLE_EQ(b.closest_distance_m, 1.5);
  EXPECT_FALSE(b.reached);
  EXPECT_EQ(b.reached_path_m, 0.0);
  a.arrival_rejections = 2;
  const auto s = summarize({a, b});
  EXPECT_DOUBLE_EQ(s.success_rate, 0.0);
  EXPECT_EQ(s.false_arrivals, 1);  // a declared arrival where it was not
  EXPECT_EQ(s.arrival_rejections, 2);
  EXPECT_EQ(episode_from_json(episode_json(a)).arrival_rejections, 2);
  EXPECT_DOUBLE_EQ(s.reached_rate, 0.5);
  EXPECT_DOUBLE_EQ(s.reached_spl, 0.5);  // a: 2 m shortest, 2 m walked; b: 0
  EXPECT_DOUBLE_EQ(s.success_rate_2m, 0.5) << "a's arrival 1 m from the goal counts at 2 m";
  EXPECT_EQ(s.never_within_2m, 0) << "b came within 1.5 m";
  EpisodeResult far = b;
  far.path = {{0, 0, 0}, {0, 2.5, 0}};
  measure_approach(far, 1.0);
  EXPECT_EQ(summarize({a, b, far}).never_within_2m, 1);
  // in sight of the start or not: each split counts its own episodes
  a.goal_in_sight = true, a.success = true, a.spl = 0.8, a.time_s = 10, a.path_m = 2;
  b.time_s = 30, b.path_m = 4;
  far.time_s = 60, far.path_m = 6;
  const auto split = summarize({a, b, far});
  EXPECT_EQ(split.in_sight.episodes, 1);
  EXPECT_DOUBLE_EQ(split.in_sight.success_rate, 1.0);
  EXPECT_DOUBLE_EQ(split.in_sight.spl, 0.8);
  EXPECT_EQ(split.out_of_sight.episodes, 2);
  EXPECT_DOUBLE_EQ(split.out_of_sight.success_rate, 0.0);
  EXPECT_EQ(split.out_of_sight.never_within_2m, 1);
  EXPECT_DOUBLE_EQ(split.mean_time_s, 100.0 / 3);
  EXPECT_DOUBLE_EQ(split.mean_path_m, 4.0);
  EXPECT_TRUE(episode_from_json(episode_json(a)).goal_in_sight);
  EXPECT_DOUBLE_EQ(episode_from_json(episode_json(a)).time_s, 10.0);
  const auto back = episode_from_json(episode_json(a));
  EXPECT_EQ(back.reached, a.reached);
  EXPECT_EQ(back.reached_path_m, a.reached_path_m);
  EXPECT_EQ(back.closest_distance_m, a.closest_distance_m);
  EXPECT_NE(navigate_markdown(s, {a, b}).find("| 50.0 % | 0.500 |"), std::string::npos) << navigate_markdown(s, {a, b});
}

// goal_heading path: the goal photo looks the way a robot walking the shortest path arrives (a
// point half a metre behind the goal along its heading lies on that path); random keeps the same
// goal position with another heading.
TEST(NavigateEval, GoalHeadingFollowsTheShortestPath) {
  const test::SmallNets nets;
  const auto& enc = nets.encoder;
  const auto& model = nets.model;
  NavigateEvalConfig cfg = tiny_eval(1, 4, 2);
  int differ = 0;
  for (int i = 0; i < 4; ++i) {
    const auto seed = episode_seed(11, i);
    cfg.goal_heading = GoalHeading::path;
    const auto r = run_episode(cfg, enc, model, seed, i);
    const robot::sim::Simulator s(cfg.sim, seed);
    const auto path = s.world().grid.geodesic_path(r.start.x, r.start.y, r.goal.x, r.goal.y, cfg.sim.robot.radius);
    ASSERT_GE(path.size(), 2u);
    const double bx = r.goal.x - 0.5 * std::cos(r.goal.yaw), by = r.goal.y - 0.5 * std::sin(r.goal.yaw);
    double nearest = 1e9;
    for (std::size_t k = 0; k + 1 < path.size(); ++k) {  // distance to the polyline
      const double ax = path[k].x, ay = path[k].y, dx = path[k + 1].x - ax, dy = path[k + 1].y - ay;
      const double t = std::clamp(((bx - ax) * dx + (by - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0);
      nearest = std::min(nearest, std::hypot(bx - ax - t * dx, by - ay - t * dy));
    }
    EXPECT_LT(nearest, 0.2) << "episode " << i << ": the goal does not face along its path";
    cfg.goal_heading = GoalHeading::random;
    const auto q = run_episode(cfg, enc, model, seed, i);
    EXPECT_EQ(q.goal.x, r.goal.x);
    EXPECT_EQ(q.goal.y, r.goal.y);
    differ += std::abs(std::remainder(q.goal.yaw - r.goal.yaw, 2 * 3.14159265358979323846)) > 0.3;
  }
  EXPECT_GE(differ, 2);

  // goal_in_view: the start is turned to see the goal (within the field of view less 10°), and the
  // goal lies on a free straight line
  cfg.goal_heading = GoalHeading::path;
  cfg.goal_in_view = true;
  for (int i = 0; i < 3; ++i) {
    const auto r = run_episode(cfg, enc, model, episode_seed(12, i), i);
    const double bearing = std::atan2(r.goal.y - r.start.y, r.goal.x - r.start.x);
    EXPECT_LE(std::abs(std::remainder(bearing - r.start.yaw, 2 * 3.14159265358979323846)), 35.0 * 3.14159265358979323846 / 180 + 1e-9);
    ASSERT_EQ(r.path.size(), 2u);  // the robot really starts there: one step (≤ 1 rad/s × 0.25 s) later
    EXPECT_LE(std::abs(std::remainder(r.path[1].yaw - r.start.yaw, 2 * 3.14159265358979323846)), 0.26);
    EXPECT_LE(std::hypot(r.path[1].x - r.start.x, r.path[1].y - r.start.y), 0.21);
    const robot::sim::Simulator s(cfg.sim, episode_seed(12, i));
    for (int k = 0; k <= 20; ++k) {
      const double t = k / 20.0;
      EXPECT_TRUE(s.world().grid.is_free(r.start.x + t * (r.goal.x - r.start.x), r.start.y + t * (r.goal.y - r.start.y),
                                         cfg.sim.robot.radius))
          << "episode " << i << ": the straight line to the goal is blocked at " << t;
    }
  }
}

}  // namespace
}  // namespace relnwm::server
