// The navigator on its own thread against the embedded simulator in real time
// (server/navigator_service.cpp, server/sim_robot.cpp): commands from another thread, plans that
// move the robot, the e-stop that halts it at once and latches. Small random encoder and model.
#include "server/navigator_service.hpp"
#include "server/sim_robot.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "engine/core/error.hpp"
#include "engine/core/fault_barrier.hpp"
#include "tests/server/small_nets.hpp"

namespace relnwm::server {
namespace {

using Clock = std::chrono::steady_clock;

// Polls `pred` every 10 ms for up to `seconds`.
template <class Pred>
bool eventually(Pred pred, double seconds) {
  const auto until = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
  while (Clock::now() < until) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return pred();
}

// Small plans, one thread, no arrival: the navigator keeps planning.
NavigatorConfig quick_config() {
  NavigatorConfig nc;
  nc.planner.samples = 12, nc.planner.iterations = 1, nc.planner.elites = 3;
  nc.arrival_energy = 0;
  nc.threads = 1;
  nc.memory.enabled = false;  // plans from the first look-around (the memory would explore first)
  return nc;
}
robot::sim::SimConfig plain_sim() {
  robot::sim::SimConfig sc;
  sc.camera.samples = 0;
  return sc;
}

// Waits for the first frame, sets a goal unlike the current view (the current view would be arrival
// at once) and starts navigating; then waits for `plans` plans.
void start_navigating(SimRobot& robot, NavigatorService& svc, int plans = 1) {
  ASSERT_TRUE(eventually([&] { return robot.latest_frame() != nullptr; }, 5.0));
  auto goal = robot.latest_frame()->image;
  for (float& v : goal.data) v = 1.0f - v;
  svc.call([&](Navigator& n, double) { n.set_goal(goal); });
  svc.call([](Navigator& n, double now) { n.start(now); });
  ASSERT_TRUE(eventually([&] { return svc.status().plans >= plans; }, 20.0))
      << "mode " << config::enum_name(svc.status().mode) << ", reason " << svc.status().reason << ", history "
      << svc.status().history_frames << ", plans " << svc.status().plans << ", frame " << svc.status().frame_stamp;
}

TEST(NavigatorService, PlansMoveTheRobotAndTheEstopHaltsIt) {
  const test::SmallNets nets;
  const auto& enc = nets.encoder;
  const auto& model = nets.model;
  const NavigatorConfig nc = quick_config();
  const auto epoch = Clock::now();
  SimRobot robot(plain_sim(), 3, {.camera_hz = 8.0}, epoch);
  NavigatorService svc(nc, enc, model, robot, epoch);
  std::atomic<int> plans_heard{0}, stops_heard{0};
  svc.set_listener([&](const NavigatorStatus& s, const std::shared_ptr<const PlanRecord>& plan, const std::vector<NavEvent>&) {
    if (plan) plans_heard = plan->index;
    if (s.estop) ++stops_heard;
  });
  robot.start();
  svc.start();
  ASSERT_TRUE(eventually([&] { return robot.latest_frame() != nullptr; }, 5.0));
  auto goal = robot.latest_frame()->image;  // not the current view (that would be arrival at once)
  for (float& v : goal.data) v = 1.0f - v;
  EXPECT_THROW(svc.call([](Navigator& n, double now) { n.start(now); }), Error);  // no goal yet: rethrown here
  svc.call([&](Navigator& n, double) { n.set_goal(goal); });
  svc.call([](Navigator& n, double now) { n.start(now); });
  ASSERT_TRUE(eventually([&] { return svc.status().plans >= 2; }, 20.0))
      << "mode " << config::enum_name(svc.status().mode) << ", reason " << svc.status().reason << ", history "
      << svc.status().history_frames << ", plans " << svc.status().plans << ", frame " << svc.status().frame_stamp;
  EXPECT_EQ(svc.status().mode, NavMode::navigating);
  ASSERT_TRUE(svc.last_plan());
  svc.estop();
  ASSERT_TRUE(eventually([&] { return svc.status().estop; }, 5.0));
  EXPECT_EQ(svc.status().mode, NavMode::stopped);
  EXPECT_TRUE(eventually([&] { return stops_heard.load() > 0; }, 2.0));  // the streams hear of it
  EXPECT_GE(plans_heard.load(), 2);
  // halted: the pose settles (the base decelerates within its acceleration limit)
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));
  const auto p0 = robot.latest_pose()->first;
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const auto p1 = robot.latest_pose()->first;
  EXPECT_LT(std::hypot(p1.x - p0.x, p1.y - p0.y), 1e-3);
  EXPECT_THROW(svc.call([](Navigator& n, double now) { n.start(now); }), Error);  // latched
  svc.call([](Navigator& n, double) { n.release_estop(); });
  svc.call([](Navigator& n, double now) { n.start(now); });
  EXPECT_EQ(svc.status().mode, NavMode::navigating);
  svc.stop();
  EXPECT_THROW(svc.call([](Navigator&, double) {}), Error);  // stopped: refused, never a hang
  robot.stop();
}

// Nothing that throws on the navigator thread ends the process (issue 16): a listener that throws
// while the robot navigates halts the robot, ends navigation as a fault that says why, is counted,
// and the service goes on taking commands.
TEST(NavigatorService, AThrowOnItsThreadHaltsTheRobotAndTheServiceGoesOn) {
  const test::SmallNets nets;
  const NavigatorConfig nc = quick_config();
  const auto epoch = Clock::now();
  SimRobot robot(plain_sim(), 3, {.camera_hz = 8.0}, epoch);
  NavigatorService svc(nc, nets.encoder, nets.model, robot, epoch);
  std::atomic<bool> armed{false};
  svc.set_listener([&](const NavigatorStatus&, const std::shared_ptr<const PlanRecord>& plan, const std::vector<NavEvent>&) {
    if (plan && armed.exchange(false)) throw std::runtime_error("listener exploded");
  });
  robot.start();
  svc.start();
  start_navigating(robot, svc);
  if (HasFatalFailure()) return;
  const std::uint64_t faults = thread_faults();
  armed = true;
  ASSERT_TRUE(eventually([&] { return svc.status().mode == NavMode::fault; }, 20.0)) << config::enum_name(svc.status().mode);
  EXPECT_NE(svc.status().reason.find("internal error on the navigator thread: listener exploded"), std::string::npos)
      << svc.status().reason;
  EXPECT_EQ(thread_faults(), faults + 1);
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));  // halted: the base decelerates, then stands
  const auto p0 = robot.latest_pose()->first;
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_LT(std::hypot(robot.latest_pose()->first.x - p0.x, robot.latest_pose()->first.y - p0.y), 1e-3);
  svc.call([](Navigator& n, double now) { n.start(now); });  // still serving
  EXPECT_EQ(svc.status().mode, NavMode::navigating);
  // another thread's fault stops it too
  svc.fault("the streams thread failed");
  ASSERT_TRUE(eventually([&] { return svc.status().mode == NavMode::fault; }, 5.0));
  EXPECT_EQ(svc.status().reason, "the streams thread failed");
  svc.stop();
  robot.stop();
}

// Driving by hand (issue 18): the first drive command pauses navigation (visibly), no plan moves
// the robot while it drives, the robot moves at the commanded pace while the commands keep coming,
// stops within the dead-man once they stop (and the link stops on its own too), stops at once on a
// zero command, and the e-stop ends driving and refuses it until released.
TEST(NavigatorService, DrivingByHandPausesNavigationAndTheDeadManStopsIt) {
  const test::SmallNets nets;
  const auto epoch = Clock::now();
  SimRobot robot(plain_sim(), 3, {.camera_hz = 8.0}, epoch);
  NavigatorService svc(quick_config(), nets.encoder, nets.model, robot, epoch);
  robot.start();
  svc.start();
  start_navigating(robot, svc);
  if (HasFatalFailure()) return;
  auto pose = [&] { return robot.latest_pose()->first; };
  auto moved = [](const engine::Pose2& a, const engine::Pose2& b) { return std::hypot(b.x - a.x, b.y - a.y); };

  // 1.5 s of commands at 10 Hz, 0.3 m/s straight on
  svc.drive({0.3, 0.0, 0.0}, 0.3);
  ASSERT_TRUE(eventually([&] { return svc.status().mode == NavMode::paused; }, 2.0)) << config::enum_name(svc.status().mode);
  EXPECT_EQ(svc.status().reason, "paused: driving by hand");
  const int plans = svc.status().plans;
  std::this_thread::sleep_for(std::chrono::milliseconds(500));  // at speed after 0.3 s (1 m/s² from rest)
  const engine::Pose2 a = pose();
  const auto ta = Clock::now();
  for (int i = 0; i < 10; ++i) {
    svc.drive({0.3, 0.0, 0.0}, 0.3);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  const double pace = moved(a, pose()) / std::chrono::duration<double>(Clock::now() - ta).count();
  EXPECT_NEAR(pace, 0.3, 0.06) << "m/s while the commands keep coming";
  EXPECT_TRUE(svc.drive_status().active);
  EXPECT_EQ(svc.status().plans, plans) << "a paused navigator plans nothing";

  // the commands stop: the dead-man ends it within its hold (+ one 20 Hz tick), the robot stands
  const auto stopped = Clock::now();
  ASSERT_TRUE(eventually([&] { return !svc.drive_status().active; }, 1.0));
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - stopped).count(), 0.3 + 0.1);
  EXPECT_NE(svc.drive_status().ended.find("dead-man"), std::string::npos) << svc.drive_status().ended;
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // the simulated base brakes at 1 m/s²
  const engine::Pose2 b = pose();
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_LT(moved(b, pose()), 0.005) << "standing after the dead-man";
  EXPECT_EQ(svc.status().mode, NavMode::paused);  // navigation stays paused until the operator resumes

  // a zero command is a stop at once
  for (int i = 0; i < 6; ++i) {
    svc.drive({0.0, 0.0, 0.5}, 0.3);  // turning on the spot
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  svc.drive({}, 0.3);
  EXPECT_FALSE(svc.drive_status().active);
  EXPECT_EQ(svc.drive_status().ended, "stopped by the operator");
  std::this_thread::sleep_for(std::chrono::milliseconds(400));  // the simulated base brakes at 2 rad/s²
  const double yaw = pose().theta;
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_NEAR(pose().theta, yaw, 0.005);

  // the e-stop wins: it ends driving and refuses it until released
  svc.drive({0.3, 0.0, 0.0}, 0.3);
  svc.estop();
  EXPECT_FALSE(svc.drive_status().active);
  EXPECT_EQ(svc.drive_status().ended, "e-stop");
  EXPECT_THROW(svc.drive({0.3, 0.0, 0.0}, 0.3), Error);
  ASSERT_TRUE(eventually([&] { return svc.status().estop; }, 2.0));
  EXPECT_THROW(svc.drive({0.3, 0.0, 0.0}, 0.3), Error);
  svc.call([](Navigator& n, double) { n.release_estop(); });
  svc.drive({0.3, 0.0, 0.0}, 0.3);
  EXPECT_TRUE(svc.drive_status().active);
  EXPECT_TRUE(svc.stop_driving("done"));
  EXPECT_FALSE(svc.stop_driving("again"));
  svc.stop();
  EXPECT_THROW(svc.drive({0.3, 0.0, 0.0}, 0.3), Error);  // stopping: refused
  robot.stop();
}

// A caller never waits forever on a navigator that does not answer: the command is withdrawn and
// never runs late (a start the client was told had failed must not move the robot afterwards).
TEST(NavigatorService, ACallThatTimesOutIsWithdrawn) {
  const test::SmallNets nets;
  const auto epoch = Clock::now();
  SimRobot robot(plain_sim(), 3, {.camera_hz = 4.0}, epoch);
  NavigatorService svc(quick_config(), nets.encoder, nets.model, robot, epoch);
  robot.start();
  svc.start();
  std::thread busy([&] { svc.call([](Navigator&, double) { std::this_thread::sleep_for(std::chrono::milliseconds(1500)); }); });
  std::this_thread::sleep_for(std::chrono::milliseconds(200));  // the navigator thread is in the sleep
  std::atomic<bool> ran{false};
  const auto t0 = Clock::now();
  EXPECT_THROW(svc.call([&](Navigator&, double) { ran = true; }, std::chrono::milliseconds(300)), NavigatorTimeout);
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 1.0);
  busy.join();
  svc.call([](Navigator&, double) {});  // the queue moves on
  EXPECT_FALSE(ran.load()) << "a withdrawn command ran";
  svc.stop();
  robot.stop();
}

// The embedded simulator is driven by the motion layer of the G1 link (robot/waypoint_follower):
// its limits hold, whatever pace the waypoints ask for.
TEST(SimRobot, FollowsWaypointsThroughTheWaypointFollower) {
  robot::FollowerConfig fc;
  fc.limits.max_forward_mps = 0.1;
  fc.limits.max_lateral_mps = 0.05;
  const auto epoch = Clock::now();
  SimRobot robot(plain_sim(), 3, {.camera_hz = 4.0, .follower = fc}, epoch);
  robot.start();
  ASSERT_TRUE(eventually([&] { return robot.latest_pose().has_value(); }, 5.0));
  const auto [p0, t0] = *robot.latest_pose();
  // 2 m ahead within 1 s: 2 m/s asked for, 0.1 m/s allowed
  robot.follow({{t0 + 1.0, engine::compose(p0, {2.0, 0.0, 0.0})}});
  ASSERT_TRUE(eventually([&] { return robot.latest_pose()->second >= t0 + 1.5; }, 10.0));
  const auto [p1, t1] = *robot.latest_pose();
  const double moved = std::hypot(p1.x - p0.x, p1.y - p0.y);
  EXPECT_GT(moved, 0.01);
  EXPECT_LE(moved, 0.1 * (t1 - t0) + 0.01) << "moved " << moved << " m in " << (t1 - t0) << " s";
  robot.stop();
}

}  // namespace
}  // namespace relnwm::server
