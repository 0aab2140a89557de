// The navigator's state machine, history, planning, arrival and watchdogs (server/navigator.cpp),
// on a small random encoder and world model (not trained: only the mechanics are under test).
#include "server/navigator.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "engine/core/error.hpp"
#include "engine/preprocess.hpp"
#include "robot/image_io.hpp"
#include "tests/server/small_nets.hpp"
#include "tests/test_util.hpp"

namespace relnwm::server {
namespace {

using engine::Pose2;

using test::small_model;
using test::small_vit;

NavigatorConfig small_nav() {
  NavigatorConfig c;
  c.planner.samples = 12;
  c.planner.iterations = 2;
  c.planner.elites = 3;
  c.arrival_energy = 1e-6;  // random features of different images are close: arrive only on purpose
  c.threads = 1;
  c.scan_on_start = false;  // the planning mechanics; the scan has its own test
  return c;
}

using test::pattern_image;

struct Fixture {
  engine::VitEncoder encoder{small_vit(), engine::init_vit_weights(small_vit(), 1)};
  engine::WorldModel model;
  Navigator nav;
  double now = 0;
  explicit Fixture(engine::WorldModelWeights w = engine::init_world_model_weights(small_model(), 2, false),
                   NavigatorConfig c = small_nav(), std::unique_ptr<PlanExecutor> executor = nullptr)
      : model(small_model(), std::move(w)), nav(c, encoder, model, std::move(executor)) {}
  // one camera period: a frame and a pose at `now`, then a tick
  MotionCommand step(int k, const Pose2& pose = {}) {
    nav.on_frame(pattern_image(k), now);
    nav.on_odometry(pose, now);
    auto c = nav.tick(now);
    now += 0.25;
    return c;
  }
};

TEST(Navigator, PlansOnceTheHistoryIsFullAndStopsWhenPaused) {
  Fixture f;
  EXPECT_THROW(f.nav.start(0), Error);  // no goal
  f.nav.set_goal(pattern_image(40));
  f.nav.start(f.now);
  EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
  const Pose2 pose{1.0, 2.0, 1.5707963};
  for (int k = 0; k < 3; ++k) EXPECT_EQ(f.step(k, pose).kind, MotionCommand::Kind::none) << k;  // T = 4 frames needed
  const double stamp = f.now;
  const auto c = f.step(3, pose);
  ASSERT_EQ(c.kind, MotionCommand::Kind::follow);
  ASSERT_EQ(c.waypoints.size(), 8u);  // the whole plan: the robot walks on it until the next one
  const auto plan = f.nav.last_plan();
  ASSERT_TRUE(plan);
  for (int k = 0; k < 8; ++k) {  // the plan's trajectory, moved to the odometry frame
    const Pose2 want = engine::compose(pose, plan->plan.best_trajectory[k]);
    EXPECT_NEAR(c.waypoints[k].pose.x, want.x, 1e-9);
    EXPECT_NEAR(c.waypoints[k].pose.y, want.y, 1e-9);
    EXPECT_NEAR(c.waypoints[k].t, stamp + 0.25 * (k + 1), 1e-9);
  }
  EXPECT_EQ(f.nav.status().history_frames, 4);
  EXPECT_TRUE(f.nav.status().goal_energy.has_value());
  // the next plan comes after execute_steps new frames
  EXPECT_EQ(f.step(4, pose).kind, MotionCommand::Kind::none);
  EXPECT_EQ(f.step(5, pose).kind, MotionCommand::Kind::follow);
  EXPECT_EQ(f.nav.status().plans, 2);
  f.nav.pause();
  EXPECT_EQ(f.step(6, pose).kind, MotionCommand::Kind::stop);  // once
  EXPECT_EQ(f.step(7, pose).kind, MotionCommand::Kind::none);
  EXPECT_THROW(f.nav.pause(), Error);
  f.nav.resume(f.now);
  EXPECT_EQ(f.step(8, pose).kind, MotionCommand::Kind::follow);  // the ring is still full
  f.nav.stop();
  const auto s = f.step(9, pose);
  EXPECT_EQ(s.kind, MotionCommand::Kind::stop);
  EXPECT_EQ(s.reason, "operator stop");
  EXPECT_EQ(f.nav.status().mode, NavMode::stopped);
}

// A new goal while navigating takes over at the next plan; the watchdogs keep their clocks.
TEST(Navigator, NewGoalWhileNavigatingKeepsPlanning) {
  Fixture f;
  f.nav.set_goal(pattern_image(40));
  f.nav.start(f.now);
  for (int k = 0; k < 20; ++k) f.step(k);  // 5 s of navigating
  const int plans = f.nav.status().plans;
  f.nav.set_goal(pattern_image(41));
  EXPECT_EQ(f.step(20).kind, MotionCommand::Kind::none);
  EXPECT_EQ(f.step(21).kind, MotionCommand::Kind::follow);
  EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
  EXPECT_EQ(f.nav.status().plans, plans + 1);
}

TEST(Navigator, EstopLatchesUntilReleased) {
  Fixture f;
  f.nav.set_goal(pattern_image(40));
  f.nav.start(f.now);
  for (int k = 0; k < 4; ++k) f.step(k);
  f.nav.estop();
  EXPECT_EQ(f.step(4).kind, MotionCommand::Kind::stop);
  EXPECT_TRUE(f.nav.status().estop);
  EXPECT_EQ(f.nav.status().reason, "e-stop");
  EXPECT_THROW(f.nav.start(f.now), Error);
  EXPECT_EQ(f.step(5).kind, MotionCommand::Kind::none);
  f.nav.release_estop();
  f.nav.start(f.now);
  EXPECT_EQ(f.step(6).kind, MotionCommand::Kind::follow);
}

TEST(Navigator, WatchdogsStopTheRobotAndSayWhy) {
  {  // no camera at all: a grace period of camera_timeout_s from the start, then a fault
    Fixture f;
    f.nav.set_goal(pattern_image(40));
    f.nav.start(10.0);
    f.nav.on_odometry({}, 10.5);
    EXPECT_EQ(f.nav.tick(10.5).kind, MotionCommand::Kind::none);
    EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
    f.nav.on_odometry({}, 11.2);
    f.nav.tick(11.2);
    EXPECT_EQ(f.nav.status().mode, NavMode::fault);
    EXPECT_NE(f.nav.status().reason.find("stale camera: no frame for 1.20 s"), std::string::npos) << f.nav.status().reason;
  }
  {  // the camera goes silent
    Fixture f;
    f.nav.set_goal(pattern_image(40));
    f.nav.start(f.now);
    for (int k = 0; k < 4; ++k) f.step(k);
    f.nav.on_odometry({}, f.now + 2.0);
    const auto c = f.nav.tick(f.now + 2.0);
    EXPECT_EQ(c.kind, MotionCommand::Kind::stop);
    EXPECT_EQ(f.nav.status().mode, NavMode::fault);
    EXPECT_NE(c.reason.find("stale camera"), std::string::npos) << c.reason;
  }
  {  // odometry goes silent
    Fixture f;
    f.nav.set_goal(pattern_image(40));
    f.nav.start(f.now);
    for (int k = 0; k < 4; ++k) f.step(k);
    f.nav.on_frame(pattern_image(9), f.now + 0.8);
    const auto c = f.nav.tick(f.now + 0.8);
    EXPECT_EQ(c.kind, MotionCommand::Kind::stop);
    EXPECT_NE(f.nav.status().reason.find("stale odometry"), std::string::npos) << f.nav.status().reason;
  }
  {  // frames arrive but never four in a row one period apart: no plan
    Fixture f;
    f.nav.set_goal(pattern_image(40));
    f.nav.start(0);
    for (double t = 0; t < 4.0; t += 0.75) {  // gaps > 2.5 periods restart the ring
      f.nav.on_frame(pattern_image(1), t);
      f.nav.on_odometry({}, t);
      f.nav.tick(t);
    }
    EXPECT_EQ(f.nav.status().mode, NavMode::fault);
    EXPECT_NE(f.nav.status().reason.find("no new plan"), std::string::npos) << f.nav.status().reason;
  }
}

TEST(Navigator, ARobotLinkFaultStopsNavigationAndOnlyThen) {
  Fixture f;
  f.nav.set_goal(pattern_image(40));
  f.nav.fault("odometry: none for 0.60 s");  // idle: nothing to stop, the mode stays
  EXPECT_EQ(f.nav.status().mode, NavMode::idle);
  f.nav.start(f.now);
  for (int k = 0; k < 4; ++k) f.step(k);
  f.nav.fault("robot link: odometry: none for 0.60 s on rt/odommodestate");
  EXPECT_EQ(f.nav.status().mode, NavMode::fault);
  EXPECT_EQ(f.nav.status().reason, "robot link: odometry: none for 0.60 s on rt/odommodestate");
  EXPECT_EQ(f.step(4).kind, MotionCommand::Kind::stop);
  f.nav.start(f.now);  // the operator's start goes on
  EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
}

TEST(Navigator, ArrivesWhenTheViewMatchesTheGoal) {
  Fixture f;
  f.nav.set_goal(pattern_image(5));
  f.nav.start(f.now);
  for (int k = 0; k < 5; ++k) EXPECT_EQ(f.step(k).kind, k == 3 ? MotionCommand::Kind::follow : MotionCommand::Kind::none);
  EXPECT_EQ(f.step(5).kind, MotionCommand::Kind::stop);  // the newest frame is the goal photo
  EXPECT_EQ(f.nav.status().mode, NavMode::arrived);
  EXPECT_NEAR(*f.nav.status().goal_energy, 0.0f, 1e-6f);
  EXPECT_NE(f.nav.status().reason.find("goal reached"), std::string::npos);
}

TEST(Navigator, ArrivalCanNeedSeveralFramesInARow) {
  NavigatorConfig c = small_nav();
  c.arrival_frames = 2;
  Fixture f(engine::init_world_model_weights(small_model(), 2, false), c);
  f.nav.set_goal(pattern_image(5));
  f.nav.start(f.now);
  for (int k = 0; k < 5; ++k) f.step(k);
  f.step(5);  // one frame like the goal: not yet
  EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
  f.step(6);  // and then not: the count starts over
  f.step(5);
  EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
  f.step(5);
  EXPECT_EQ(f.nav.status().mode, NavMode::arrived);
  EXPECT_NE(f.nav.status().reason.find("in 2 frames"), std::string::npos) << f.nav.status().reason;
}

// With a recognizer the goal energy (and so arrival) is the recognizer's, on its own input size and
// pooling; the plans stay on the model's states.
TEST(Navigator, ARecognizerDecidesTheGoalEnergyAndArrival) {
  engine::VitConfig rc = small_vit();
  rc.embed_dim = 48;  // not the model's width: its states cannot be the model's
  rc.num_heads = 3;
  const engine::VitEncoder recognition(rc, engine::init_vit_weights(rc, 9));
  const Recognizer rec{&recognition, 64, 1};  // a 4 x 4 grid, unpooled
  auto recognition_energy = [&](int frame, int goal) {
    engine::VitWorkspace ws(recognition, {.max_batch = 1, .max_height = 64, .max_width = 64, .threads = 1});
    std::vector<float> px(3 * 64 * 64), a(16 * 48), b(16 * 48);
    for (auto [k, out] : {std::pair{frame, &a}, std::pair{goal, &b}}) {
      const auto im = pattern_image(k);
      engine::preprocess_rgb(im.data, im.height, im.width, px, 64, 64);
      recognition.forward(px, 1, 64, 64, ws);
      engine::pool_patch_grid(ws.patches(0), 4, 4, 48, 1, *out);
    }
    return Navigator::energy(a, b, 16, 48);
  };
  Fixture plain;  // the goal energy on the model's states
  const engine::VitEncoder encoder{small_vit(), engine::init_vit_weights(small_vit(), 1)};
  const engine::WorldModel model(small_model(), engine::init_world_model_weights(small_model(), 2, false));
  NavigatorConfig c = small_nav();
  const float far = recognition_energy(6, 5), near = recognition_energy(7, 5);
  ASSERT_GT(std::abs(far - near), 1e-4f);
  c.arrival_energy = 0.5 * (far + near);  // between the recognizer's energies of frames 6 and 7
  Navigator nav(c, encoder, model, nullptr, rec);
  plain.nav.set_goal(pattern_image(5));
  nav.set_goal(pattern_image(5));
  nav.start(0);
  double now = 0;
  const int lower = near < far ? 7 : 6, higher = near < far ? 6 : 7;
  for (int k : {0, 1, 2, higher}) {
    nav.on_frame(pattern_image(k), now);
    nav.on_odometry({}, now);
    nav.tick(now);
    plain.step(k);
    now += 0.25;
  }
  EXPECT_NEAR(*nav.status().goal_energy, recognition_energy(higher, 5), 1e-5f);
  EXPECT_GT(std::abs(*nav.status().goal_energy - *plain.nav.status().goal_energy), 1e-3f);  // not the model's
  EXPECT_EQ(nav.status().mode, NavMode::navigating);
  EXPECT_EQ(nav.status().plans, 1);  // planning on the model's states as before
  nav.on_frame(pattern_image(lower), now);
  nav.on_odometry({}, now);
  EXPECT_EQ(nav.tick(now).kind, MotionCommand::Kind::stop);
  EXPECT_EQ(nav.status().mode, NavMode::arrived);
  EXPECT_NEAR(*nav.status().goal_energy, recognition_energy(lower, 5), 1e-5f);
  // a new goal is compared with the newest frame at once, on the recognizer's states
  nav.set_goal(pattern_image(lower));
  EXPECT_NEAR(*nav.status().goal_energy, 0.0f, 1e-6f);
  // a recognizer whose grid its pooling does not divide is refused
  EXPECT_THROW(Navigator(c, encoder, model, nullptr, Recognizer{&recognition, 64, 3}), Error);
}

TEST(Navigator, NonFiniteModelOutputIsAFaultWithoutWaypoints) {
  auto w = engine::init_world_model_weights(small_model(), 2, false);
  w.head_out.weight[0] = std::nanf("");
  Fixture f(std::move(w));
  f.nav.set_goal(pattern_image(40));
  f.nav.start(f.now);
  for (int k = 0; k < 3; ++k) f.step(k);
  const auto c = f.step(3);
  EXPECT_EQ(c.kind, MotionCommand::Kind::none);  // never a waypoint; nothing was moving yet
  EXPECT_EQ(f.nav.status().mode, NavMode::fault);
  EXPECT_NE(f.nav.status().reason.find("planning failed"), std::string::npos) << f.nav.status().reason;
  EXPECT_FALSE(f.nav.last_plan());
}

// A frame's pose is the odometry at the frame's stamp, interpolated, not the newest pose: the
// server's camera frames are older than its odometry when they are encoded (a rotating robot's
// plan would start from the wrong heading).
TEST(Navigator, AFramesPoseIsTheOdometryAtItsStamp) {
  Fixture f;
  f.nav.set_goal(pattern_image(40));
  f.nav.start(0);
  auto odo = [](double t) { return Pose2{0.5 * t, 0.1 * t, 0.8 * t}; };  // a robot driving and turning
  MotionCommand c;
  for (int k = 0; k < 4; ++k) {
    const double frame_t = 0.25 * k;
    for (double t = frame_t; t <= frame_t + 0.2001; t += 0.05) f.nav.on_odometry(odo(t), t);  // odometry runs 0.2 s ahead
    f.nav.on_frame(pattern_image(k), frame_t + 0.01);
    c = f.nav.tick(frame_t + 0.2);
  }
  ASSERT_EQ(c.kind, MotionCommand::Kind::follow);
  const auto plan = f.nav.last_plan();
  ASSERT_TRUE(plan);
  const Pose2 want = odo(0.76);
  EXPECT_NEAR(plan->origin.x, want.x, 1e-9);
  EXPECT_NEAR(plan->origin.y, want.y, 1e-9);
  EXPECT_NEAR(plan->origin.theta, want.theta, 1e-9);
  EXPECT_NEAR(c.waypoints[0].pose.x, engine::compose(want, plan->plan.best_trajectory[0]).x, 1e-9);
}

// scan_on_start: the robot turns in place a full circle (no plan, no translation, within the scan
// rate, no plan watchdog), then turns to the heading whose view was most like the goal and plans
// from there. The world: the view depends on the heading only, one image per 45° sector; the goal
// photo is sector 5's image, slightly changed. A robot that does not turn still gets to plan.
TEST(Navigator, VerifiesACandidateArrivalByLookingAround) {
  constexpr double kPi = 3.14159265358979323846;
  auto sector = [&](double yaw) { return static_cast<int>(std::floor(std::remainder(yaw, 2 * kPi) / (kPi / 8) + 16.5)) % 16; };
  auto cfg = small_nav();
  cfg.arrival_look_deg = 30;
  // the robot follows every in-place turn; returns the yaws it was sent to, until `until` holds or 80 steps
  auto sweep = [&](auto& f, Pose2& pose, auto until) {
    std::vector<double> turns;
    for (int k = 0; k < 80 && !until(); ++k) {
      const auto c = f.step(sector(pose.theta), pose);
      if (c.kind != MotionCommand::Kind::follow || f.nav.status().phase != NavPhase::verify) continue;
      EXPECT_EQ(c.waypoints[0].pose.x, pose.x);  // in place
      turns.push_back(std::remainder(c.waypoints[0].pose.theta - pose.theta, 2 * kPi));
      pose = c.waypoints[0].pose;
    }
    return turns;
  };
  {  // the candidate's view is the goal's: the look-around confirms it, turning -30 then +30 degrees
    Fixture f(engine::init_world_model_weights(small_model(), 2, false), cfg);
    Pose2 pose{0.5, 0.5, 5 * kPi / 8 + 0.01};
    f.nav.set_goal(pattern_image(sector(pose.theta)));
    f.nav.start(f.now);
    for (int k = 0; k < 4; ++k) f.step(sector(pose.theta), pose);
    ASSERT_EQ(f.nav.status().phase, NavPhase::verify) << f.nav.status().reason;
    EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
    const auto turns = sweep(f, pose, [&] { return f.nav.status().mode != NavMode::navigating; });
    EXPECT_EQ(f.nav.status().mode, NavMode::arrived);
    EXPECT_NE(f.nav.status().reason.find("verified by a +-30 deg look-around"), std::string::npos) << f.nav.status().reason;
    ASSERT_GE(turns.size(), 4u);
    EXPECT_LT(turns.front(), 0) << "first to -30 degrees";
    EXPECT_GT(turns.back(), 0) << "then to +30";
    EXPECT_NEAR(std::remainder(pose.theta - (5 * kPi / 8 + 0.01), 2 * kPi), 30 * kPi / 180, 0.8 * 0.25);
  }
  {  // every view is a candidate, none is confirmed: the navigator goes back to planning and says why
    auto c2 = cfg;
    c2.arrival_energy = 2;
    c2.arrival_confirm_energy = 1e-9;
    auto goal = pattern_image(3);
    for (auto& v : goal.data) v = std::min(1.0f, v + 0.05f);
    Fixture f(engine::init_world_model_weights(small_model(), 2, false), c2);
    Pose2 pose{0, 0, 0.2};
    f.nav.set_goal(goal);
    f.nav.start(f.now);
    f.nav.take_events();
    for (int k = 0; k < 4; ++k) f.step(sector(pose.theta), pose);
    ASSERT_EQ(f.nav.status().phase, NavPhase::verify);
    sweep(f, pose, [&] { return f.nav.status().phase != NavPhase::verify; });
    EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
    EXPECT_EQ(f.nav.status().phase, NavPhase::plan);
    bool rejected = false;
    for (const auto& e : f.nav.take_events()) rejected |= e.event == "arrival_rejected" && e.reason.find("> 0.0000") != std::string::npos;
    EXPECT_TRUE(rejected);
    f.step(sector(pose.theta), pose);  // not checked again on the spot
    EXPECT_EQ(f.nav.status().phase, NavPhase::plan);
  }
  {  // the geometric check: the goal photo against the look-around's best view (ORB + homography)
    const auto room = robot::load_image(std::string(RELNWM_TEST_DATA_DIR) + "/room.png");
    auto c3 = cfg;
    c3.arrival_energy = 2;  // every view is a candidate and confirmed by its energy: only geometry decides
    c3.arrival_min_inliers = 20;
    for (const bool same : {true, false}) {
      Fixture f(engine::init_world_model_weights(small_model(), 2, false), c3);
      f.nav.set_goal(room);
      f.nav.start(f.now);
      robot::RgbImage other = room;  // the room seen from elsewhere: mirrored and shifted
      for (int y = 0; y < room.height; ++y)
        for (int x = 0; x < room.width; ++x)
          for (int c = 0; c < 3; ++c)
            other.data[(y * room.width + x) * 3 + c] = room.data[(y * room.width + (room.width - 1 - (x + 37) % room.width)) * 3 + c];
      const auto& view = same ? room : other;
      Pose2 pose{0, 0, 0};
      for (int k = 0; k < 40 && f.nav.status().mode == NavMode::navigating; ++k) {
        f.nav.on_frame(view, f.now);
        f.nav.on_odometry(pose, f.now);
        const auto c = f.nav.tick(f.now);
        f.now += 0.25;
        if (c.kind == MotionCommand::Kind::follow && f.nav.status().phase == NavPhase::verify) pose = c.waypoints[0].pose;
        if (!same && k > 4 && f.nav.status().phase == NavPhase::plan) break;
      }
      if (same) {
        EXPECT_EQ(f.nav.status().mode, NavMode::arrived) << f.nav.status().reason;
        EXPECT_NE(f.nav.status().reason.find("homography inliers at zoom 1.00"), std::string::npos) << f.nav.status().reason;
      } else {
        EXPECT_EQ(f.nav.status().mode, NavMode::navigating);
        bool rejected = false;
        for (const auto& e : f.nav.take_events())
          rejected |= e.event == "arrival_rejected" && e.reason.find("homography inliers") != std::string::npos;
        EXPECT_TRUE(rejected);
      }
    }
  }
  NavigatorConfig bad = small_nav();
  bad.arrival_look_deg = 200;
  RELNWM_EXPECT_THROW_MESSAGE(bad.validate(), Error, "arrival_look_deg");
}

TEST(Navigator, ScansTurnsToTheGoalsHeadingThenPlans) {
  constexpr double kPi = 3.14159265358979323846;
  auto cfg = small_nav();
  cfg.scan_on_start = true;
  cfg.memory.enabled = false;  // the full circle without the memory (its look-around has its own test)
  cfg.arrival_energy = 0;
  auto sector = [&](double yaw) { return static_cast<int>(std::floor(std::remainder(yaw, 2 * kPi) / (kPi / 4) + 8.5)) % 8; };
  auto goal = pattern_image(5);
  for (auto& v : goal.data) v = std::min(1.0f, v + 0.02f);
  {
    Fixture f(engine::init_world_model_weights(small_model(), 2, false), cfg);
    f.nav.set_goal(goal);
    f.nav.start(f.now);
    Pose2 pose{1.0, -2.0, 0.1};
    double turned = 0;
    int k = 0;
    for (; k < 200 && f.nav.status().plans == 0; ++k) {
      const auto phase = f.nav.status().phase;
      ASSERT_NE(phase, NavPhase::plan) << "step " << k << ": planned before the scan and the turn";
      const auto c = f.step(sector(pose.theta), pose);
      ASSERT_EQ(f.nav.status().mode, NavMode::navigating) << f.nav.status().reason;
      if (f.nav.status().plans > 0) break;
      ASSERT_EQ(c.kind, MotionCommand::Kind::follow) << "step " << k;
      ASSERT_EQ(c.waypoints.size(), 2u);
      const Pose2 next = c.waypoints[0].pose;
      EXPECT_EQ(next.x, pose.x);  // in place
      EXPECT_EQ(next.y, pose.y);
      const double d = std::remainder(next.theta - pose.theta, 2 * kPi);
      EXPECT_LE(std::abs(d), 0.8 * 0.25 + 1e-9);
      if (f.nav.status().phase == NavPhase::scan) {
        EXPECT_GT(d, 0) << "the scan turns counter-clockwise";
      }
      turned += std::abs(d);
      pose = next;  // the robot follows
    }
    ASSERT_GT(f.nav.status().plans, 0) << "never planned";
    EXPECT_GE(turned, 2 * kPi - 0.2) << "no full circle";
    EXPECT_LE(k, static_cast<int>((2 * kPi + kPi) / (0.8 * 0.25)) + 4);
    EXPECT_EQ(f.nav.status().phase, NavPhase::plan);
    EXPECT_EQ(sector(pose.theta), 5) << "planning from yaw " << pose.theta << ", not facing the goal's sector";
  }
  {  // paused during the scan: the robot stops; resumed, the look-around starts over and still ends facing the goal
    Fixture f(engine::init_world_model_weights(small_model(), 2, false), cfg);
    f.nav.set_goal(goal);
    f.nav.start(f.now);
    Pose2 pose{0, 0, 0.3};
    auto drive = [&](int steps) {
      for (int k = 0; k < steps && f.nav.status().plans == 0; ++k) {
        const auto c = f.step(sector(pose.theta), pose);
        if (c.kind == MotionCommand::Kind::follow && f.nav.status().plans == 0) pose = c.waypoints[0].pose;
      }
    };
    drive(10);
    ASSERT_EQ(f.nav.status().phase, NavPhase::scan);
    f.nav.pause();
    EXPECT_EQ(f.step(sector(pose.theta), pose).kind, MotionCommand::Kind::stop);
    for (int k = 0; k < 60; ++k) f.step(sector(pose.theta), pose);  // longer than the scan's own clock
    f.nav.resume(f.now);
    EXPECT_EQ(f.nav.status().phase, NavPhase::scan);
    drive(200);
    ASSERT_GT(f.nav.status().plans, 0);
    EXPECT_EQ(sector(pose.theta), 5);
  }
  {  // stuck: planning finds no view more like the goal for rescan_after_s, so it looks around again
    auto c2 = cfg;
    c2.rescan_after_s = 3;
    Fixture f(engine::init_world_model_weights(small_model(), 2, false), c2);
    f.nav.set_goal(goal);
    f.nav.start(f.now);
    Pose2 pose{0, 0, 0.3};
    int k = 0;
    for (; k < 200 && f.nav.status().plans == 0; ++k) {
      const auto c = f.step(sector(pose.theta), pose);
      if (c.kind == MotionCommand::Kind::follow && f.nav.status().plans == 0) pose = c.waypoints[0].pose;
    }
    ASSERT_GT(f.nav.status().plans, 0);
    const double t0 = f.now;
    while (f.now - t0 < 10 && f.nav.status().phase == NavPhase::plan) f.step(sector(pose.theta), pose);  // the robot stays put
    EXPECT_EQ(f.nav.status().phase, NavPhase::scan);
    EXPECT_GE(f.now - t0, 3.0);
    EXPECT_LE(f.now - t0, 4.0);
  }
  {  // held back: the robot never turns; the scan and the turn end on their clocks
    Fixture f(engine::init_world_model_weights(small_model(), 2, false), cfg);
    f.nav.set_goal(goal);
    f.nav.start(f.now);
    int k = 0;
    for (; k < 100 && f.nav.status().plans == 0; ++k) f.step(0);
    EXPECT_GT(f.nav.status().plans, 0);
    EXPECT_EQ(f.nav.status().mode, NavMode::navigating) << f.nav.status().reason;
    EXPECT_GE(k, 40);  // the scan's 1.5 circles' time at least
  }
}

// ---- real time: plans computed while perception goes on, their latency compensated ----

// An ideal motion layer: the pose at time t on the latest waypoints (linear between them, from
// where the robot was when they came; standing after the last).
struct IdealRobot {
  Pose2 pose{1.0, 2.0, 0.3};
  std::vector<Waypoint> path;
  double from_t = 0;
  Pose2 from;
  void follow(const std::vector<Waypoint>& w, double now) {
    from = at(now);
    from_t = now;
    path = w;
  }
  Pose2 at(double t) const {
    Pose2 a = from;
    double ta = from_t;
    for (const auto& w : path) {
      if (t <= w.t) {
        const double u = w.t > ta ? std::clamp((t - ta) / (w.t - ta), 0.0, 1.0) : 1.0;
        return {a.x + u * (w.pose.x - a.x), a.y + u * (w.pose.y - a.y),
                a.theta + u * std::remainder(w.pose.theta - a.theta, 6.283185307179586)};
      }
      a = w.pose, ta = w.t;
    }
    return path.empty() ? from : path.back().pose;
  }
};

// Plans that take 1 s (4 camera periods) on the navigator's clock, the robot walking meanwhile.
struct RealTime {
  Fixture f;
  IdealRobot robot;
  std::vector<MotionCommand> commands;
  std::vector<std::shared_ptr<const PlanRecord>> plans;
  int ran_out = 0;  // ticks after the first plan at which the robot had no waypoint ahead
  explicit RealTime(double latency_s, NavigatorConfig c = small_nav())
      : f(engine::init_world_model_weights(small_model(), 2, false), c,
          std::make_unique<ModelledLatencyExecutor>(PlanClock::fixed, 0.0, latency_s)) {
    f.nav.set_goal(pattern_image(40));
    f.nav.start(0);
    robot.from = robot.pose;
  }
  // ticks at 20 Hz, a frame every 0.25 s
  long tick = 0;
  void run_until(double until) {
    for (; (f.now = static_cast<double>(tick) * 0.05) < until - 1e-9; ++tick) {
      const Pose2 p = robot.at(f.now);
      if (tick % 5 == 0) f.nav.on_frame(pattern_image(static_cast<int>(tick / 5)), f.now);
      f.nav.on_odometry(p, f.now);
      const MotionCommand c = f.nav.tick(f.now);
      if (c.kind == MotionCommand::Kind::follow) {
        robot.follow(c.waypoints, f.now);
        commands.push_back(c);
      }
      if (f.nav.last_plan() && (plans.empty() || plans.back() != f.nav.last_plan())) plans.push_back(f.nav.last_plan());
      if (!robot.path.empty() && robot.path.back().t < f.now + 0.05 - 1e-9) ++ran_out;
      ASSERT_EQ(f.nav.status().mode, NavMode::navigating) << f.nav.status().reason;
      if (f.now > 1.0) {
        ASSERT_EQ(f.nav.status().history_frames, 4) << "at " << f.now;  // never emptied by a plan
      }
    }
  }
};

TEST(Navigator, PerceptionGoesOnWhilePlansAreComputed) {
  RealTime rt(1.0);
  rt.run_until(1.55);  // the first plan started at 0.75 (4 frames) and is used at 1.75
  EXPECT_TRUE(rt.f.nav.status().planning);
  EXPECT_EQ(rt.f.nav.status().plans, 0);
  EXPECT_DOUBLE_EQ(rt.f.nav.status().history_stamp, 1.5);  // frames still enter the ring
  rt.run_until(1.8);
  ASSERT_EQ(rt.f.nav.status().plans, 1);
  const auto first = rt.f.nav.last_plan();
  EXPECT_DOUBLE_EQ(first->stamp, 0.75);
  EXPECT_NEAR(first->latency_s, 1.0, 1e-9);
  EXPECT_EQ(first->committed, 0);  // from a standstill: nothing was being executed
  // ... so its motion starts when it is used, at the planned pace
  ASSERT_FALSE(first->waypoints.empty());
  EXPECT_NEAR(first->waypoints[0].t, 1.75 + 0.25, 1e-9);
}

TEST(Navigator, ASlowPlanStartsFromTheStepsExecutedMeanwhileAndContinuesThem) {
  RealTime rt(1.5);
  rt.run_until(9.0);
  ASSERT_GE(rt.plans.size(), 4u);
  // after the first (from a standstill) back to back: each plan starts when the one before is
  // used, 6 steps of it committed (1.5 s)
  for (std::size_t i = 1; i < rt.plans.size(); ++i) {
    const auto& a = *rt.plans[i - 1];
    const auto& b = *rt.plans[i];
    if (i >= 2) {
      EXPECT_NEAR(b.started, a.started + 1.5, 1e-6) << i;
    }
    EXPECT_EQ(b.committed, 6) << i;
    // the committed steps are the followed plan's from the step it had reached at b's newest frame
    const int executed = static_cast<int>(std::lround((b.stamp - a.t0) / 0.25));
    for (int k = 0; k < b.committed; ++k)
      for (int d = 0; d < 3; ++d)
        EXPECT_EQ(b.plan.best_actions[3 * k + d], a.plan.best_actions[3 * std::min(executed + k, 7) + d])
            << "plan " << i << " step " << k;
    // ... so they lead where the followed plan's steps lead (the robot followed it exactly)
    auto step_pose = [](const PlanRecord& r, int n) {  // where step n of r's plan ends, odometry frame
      Pose2 T = {};
      for (int k = 0; k < n; ++k) T = engine::compose(T, r.plan.best_actions_metric[std::min(k, 7)]);
      return engine::compose(r.origin, T);
    };
    for (int k = 1; k <= b.committed; ++k) {
      const Pose2 pb = step_pose(b, k), pa = step_pose(a, executed + k);
      EXPECT_NEAR(pb.x, pa.x, 1e-5) << "plan " << i << " step " << k;
      EXPECT_NEAR(pb.y, pa.y, 1e-5) << "plan " << i << " step " << k;
    }
    for (const auto& w : b.waypoints) EXPECT_GT(w.t, b.started + b.latency_s - 1e-9) << "sent when already due";
  }
  EXPECT_EQ(rt.ran_out, 0);  // the path was extended, never ended before the next plan
  // plans take 1.5 s, a plan executes 2 steps (0.5 s): behind; a plan (8 steps, 2 s) ends before
  // the next can arrive (6 executed + 6 committed), so it was extended each time
  const NavigatorStatus s = rt.f.nav.status();
  EXPECT_TRUE(s.planner_behind);
  EXPECT_GE(s.plan_extensions, 3);
  EXPECT_NEAR(s.plan_interval_s, 1.5, 1e-6);
  EXPECT_NEAR(s.plan_latency_s, 1.5, 1e-6);
  EXPECT_EQ(s.committed_steps, 6);
  EXPECT_LT(s.still_s, 2.6);  // stood only until the first plan was used (at 2.25) and started on the frames' grid (2.5)
  EXPECT_GT(s.navigating_s, 8.5);
  bool behind_event = false;
  for (const auto& e : rt.f.nav.take_events()) behind_event = behind_event || e.event == "planner_behind";
  EXPECT_TRUE(behind_event);
}

TEST(Navigator, APlanFasterThanItsExecutedStepsIsNotBehind) {
  RealTime rt(0.1);
  rt.run_until(5.0);
  const NavigatorStatus s = rt.f.nav.status();
  EXPECT_FALSE(s.planner_behind);
  EXPECT_EQ(s.plan_extensions, 0);
  EXPECT_EQ(s.committed_steps, 1);  // the 0.1 s until it is used fall in the first step
  EXPECT_NEAR(s.plan_interval_s, 0.5, 0.051);  // every execute_steps frames
}

TEST(Navigator, APlanForAnOldGoalIsDropped) {
  RealTime rt(1.0);
  rt.run_until(1.0);  // the first plan is being computed
  ASSERT_TRUE(rt.f.nav.status().planning);
  rt.f.nav.set_goal(pattern_image(41));
  rt.run_until(1.8);  // it was ready at 1.75: dropped, and the next one started
  EXPECT_EQ(rt.f.nav.status().plans, 0);
  EXPECT_TRUE(rt.f.nav.status().planning);
  rt.run_until(2.8);  // ... and used at 2.75
  EXPECT_EQ(rt.f.nav.status().plans, 1);
  EXPECT_EQ(rt.f.nav.last_plan()->committed, 0);
}

TEST(Navigator, EveryTransitionIsAnEvent) {
  NavigatorConfig c = small_nav();
  c.scan_on_start = true;
  c.memory.enabled = false;
  c.scan_yaw_rate_rps = 1.0;
  Fixture f(engine::init_world_model_weights(small_model(), 2, false), c);
  f.nav.set_goal(pattern_image(40));
  f.nav.start(f.now);
  for (int k = 0; k < 60 && f.nav.status().phase != NavPhase::plan; ++k) f.step(k);
  f.nav.pause();
  f.nav.resume(f.now);
  f.nav.stop();
  f.nav.start(f.now);
  f.nav.fault("camera: no frame for 1.2 s");
  f.nav.estop();
  std::vector<std::string> names;
  for (const auto& e : f.nav.take_events()) names.push_back(e.event);
  const std::vector<std::string> want = {"started", "scan", "turn", "plan", "paused", "resumed", "stopped",
                                         "started", "scan", "fault", "estop"};
  EXPECT_EQ(names, want);
  EXPECT_TRUE(f.nav.take_events().empty());  // taken
}

// One action step is one frame of the model's data: a 2 Hz model plans (and executes) 0.5 s steps.
TEST(Navigator, StepsAtTheModelsFrameRate) {
  const engine::VitEncoder enc{small_vit(), engine::init_vit_weights(small_vit(), 1)};
  auto mc = small_model();
  mc.frame_rate_hz = 2.0;
  const engine::WorldModel model(mc, engine::init_world_model_weights(mc, 2));
  const Navigator nav(small_nav(), enc, model);
  EXPECT_EQ(nav.config().planner.step_seconds, 0.5);
  EXPECT_EQ(nav.config().planner.metric_waypoint_spacing, mc.metric_waypoint_spacing);
}

TEST(Navigator, RefusesAModelThatDoesNotFitTheEncoder) {
  const engine::VitEncoder enc{small_vit(), engine::init_vit_weights(small_vit(), 1)};
  auto mc = small_model();
  mc.state_dim = 48;
  const engine::WorldModel model(mc, engine::init_world_model_weights(mc, 2));
  EXPECT_THROW(Navigator(small_nav(), enc, model), Error);
  NavigatorConfig bad = small_nav();
  bad.execute_steps = 99;
  const engine::WorldModel ok(small_model(), engine::init_world_model_weights(small_model(), 2));
  EXPECT_THROW(Navigator(bad, enc, ok), Error);
}

// navigator.precision: a precision this build or CPU lacks is refused naming why; with one it has,
// an encoder loaded with another precision is refused and the navigator plans with finite energies
// (the products' accuracy in that precision: gemm_test, world_model_rollout_test,
// reduced_precision_plan_test).
TEST(Navigator, RunsThePrecisionItIsGivenOrSaysWhyNot) {
  const engine::WorldModel model(small_model(), engine::init_world_model_weights(small_model(), 2));
  const engine::VitEncoder fp32{small_vit(), engine::init_vit_weights(small_vit(), 1)};
  for (const auto p : {engine::Precision::bf16, engine::Precision::fp16}) {
    NavigatorConfig c = small_nav();
    c.precision = p;
    const std::string name(config::enum_name(p));
    if (!engine::PackedLinear::supported(p)) {
      try {
        Navigator nav(c, fp32, model);
        ADD_FAILURE() << name << " accepted without a kernel";
      } catch (const Error& e) {
        EXPECT_NE(std::string(e.what()).find("precision " + name), std::string::npos) << e.what();
        EXPECT_NE(std::string(e.what()).find("use fp32"), std::string::npos) << e.what();
      }
      continue;
    }
    EXPECT_THROW(Navigator(c, fp32, model), Error) << "an fp32 encoder under precision " << name;
    const engine::VitEncoder reduced{small_vit(), engine::init_vit_weights(small_vit(), 1), p};
    Navigator nav(c, reduced, model);
    nav.set_goal(pattern_image(5));
    nav.start(0);
    for (int i = 0; i < 12 && !nav.last_plan(); ++i) {
      nav.on_frame(pattern_image(i % 4), i * 0.25);
      nav.on_odometry({}, i * 0.25);
      nav.tick(i * 0.25);
    }
    ASSERT_TRUE(nav.last_plan()) << name << ": no plan";
    EXPECT_TRUE(std::isfinite(nav.last_plan()->plan.best_energy));
  }
}

}  // namespace
}  // namespace relnwm::server

namespace relnwm::server {
namespace {

// The memory (issue 19): a world whose view depends on the position's cell and the heading's
// quadrant. The robot follows every command exactly (its first waypoint).
struct Quadrants {
  static int image(const Pose2& p) {
    constexpr double kPi = 3.14159265358979323846;
    const int q = static_cast<int>(std::lround(std::remainder(p.theta, 2 * kPi) / (kPi / 2)) + 4) % 4;
    const int cell = static_cast<int>(std::floor(p.x / 1.5)) & 3;
    return 4 * cell + q;
  }
};

NavigatorConfig memory_nav() {
  auto c = small_nav();
  c.scan_on_start = true;
  c.memory.enabled = true;
  c.arrival_energy = 0;
  return c;
}

TEST(NavigatorMemory, LooksAroundInFourHeadingsThenWalksIntoAFrontier) {
  auto cfg = memory_nav();
  cfg.memory.recognise_energy = 0;  // nothing is recognised: explore
  Fixture f(engine::init_world_model_weights(small_model(), 2, false), cfg);
  f.nav.set_goal(pattern_image(40));
  f.nav.start(f.now);
  Pose2 pose{0.2, 0.0, 0.3};
  std::vector<NavPhase> phases;
  double walked = 0;
  for (int k = 0; k < 120; ++k) {
    const auto c = f.step(Quadrants::image(pose), pose);
    ASSERT_EQ(f.nav.status().mode, NavMode::navigating) << f.nav.status().reason;
    const NavPhase ph = f.nav.status().phase;
    if (phases.empty() || phases.back() != ph) phases.push_back(ph);
    if (c.kind == MotionCommand::Kind::follow) {
      const Pose2 next = c.waypoints[0].pose;
      walked += std::hypot(next.x - pose.x, next.y - pose.y);
      pose = next;
    }
  }
  EXPECT_EQ(f.nav.status().plans, 0) << "no goal recognised: no plan toward it";
  ASSERT_GE(phases.size(), 3u);
  EXPECT_EQ(phases[0], NavPhase::scan);
  EXPECT_EQ(phases[1], NavPhase::explore);
  EXPECT_EQ(phases[2], NavPhase::scan) << "a look-around at the new place";
  EXPECT_GT(walked, 3.0) << "several frontiers walked in 30 s";
  const auto m = f.nav.status().memory;
  ASSERT_TRUE(m);
  EXPECT_GE(m->nodes.size(), 3u);
  EXPECT_GE(m->edges.size(), 2u);
  // the first place saw all four headings; each tried frontier is no longer one
  for (float e : m->nodes[0].energy) EXPECT_LT(e, 2.0f);
  int frontiers0 = 0;
  for (char fr : m->nodes[0].frontier) frontiers0 += fr;
  EXPECT_LT(frontiers0, 4);
}

TEST(NavigatorMemory, RecognisesTheGoalInAStoredViewAndPlansFacingIt) {
  auto goal = pattern_image(2);  // the view at the first cell, heading west (quadrant 2)
  for (auto& v : goal.data) v = std::min(1.0f, v + 0.02f);
  // the threshold between the goal's own view and the others (random features are all close)
  float own = 2, others = 2;
  {
    Fixture probe;
    probe.nav.set_goal(goal);
    for (int img = 0; img < 4; ++img) {
      probe.nav.on_frame(pattern_image(img), probe.now);
      probe.nav.tick(probe.now);
      probe.now += 0.25;
      const float e = *probe.nav.status().goal_energy;
      (img == 2 ? own : others) = img == 2 ? e : std::min(others, e);
    }
  }
  ASSERT_LT(own, others);
  auto cfg = memory_nav();
  cfg.memory.recognise_energy = 0.5 * (own + others);
  Fixture f(engine::init_world_model_weights(small_model(), 2, false), cfg);
  f.nav.set_goal(goal);
  f.nav.start(f.now);
  Pose2 pose{0.2, 0.0, 0.1};
  int k = 0;
  for (; k < 80 && f.nav.status().plans == 0; ++k) {
    const auto c = f.step(Quadrants::image(pose), pose);
    ASSERT_EQ(f.nav.status().mode, NavMode::navigating) << f.nav.status().reason;
    if (c.kind == MotionCommand::Kind::follow && f.nav.status().plans == 0) pose = c.waypoints[0].pose;
  }
  ASSERT_GT(f.nav.status().plans, 0) << "never planned";
  EXPECT_EQ(Quadrants::image(pose), 2) << "planning from yaw " << pose.theta << ", not facing the goal's view";
  EXPECT_NEAR(pose.x, 0.2, 1e-9) << "recognised from where it stood: no walk";
  const auto m = f.nav.status().memory;
  ASSERT_TRUE(m);
  EXPECT_EQ(m->target, "goal");
  EXPECT_EQ(m->target_bin, 2);
}

}  // namespace
}  // namespace relnwm::server
