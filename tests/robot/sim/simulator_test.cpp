// Tests for robot/sim/simulator.cpp (MuJoCo physics and OSMesa rendering).
#include "robot/sim/simulator.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "robot/safety_filter.hpp"
#include "tests/test_util.hpp"

namespace relnwm::robot::sim {
namespace {

constexpr double kPi = 3.14159265358979323846;

// A plain room [0, w] × [0, h] with 0.2 m walls inside its outline, grey walls, and optionally a red
// panel on the east wall's inner face (x = w - 0.2) centred at (y, z), 0.4 m wide.
World box_world(double w, double h, double panel_y = -1, double panel_z = 1.0) {
  World world;
  world.bounds = {0, 0, w, h};
  world.bodies_xml = "<light directional=\"true\" castshadow=\"false\" dir=\"0 0 -1\" pos=\"0 0 5\"/>\n";
  world.bodies_xml += "<geom type=\"box\" pos=\"" + std::to_string(w / 2) + " " + std::to_string(h / 2) +
                      " -0.01\" size=\"" + std::to_string(w / 2) + " " + std::to_string(h / 2) + " 0.01\" rgba=\"0.3 0.3 0.3 1\"/>\n";
  const Rect walls[4] = {{0, 0, w, 0.2}, {0, h - 0.2, w, h}, {0, 0, 0.2, h}, {w - 0.2, 0, w, h}};
  world.grid = OccupancyGrid({-0.5, -0.5, w + 0.5, h + 0.5}, 0.05);
  for (const auto& r : walls) {
    const double hx = r.width() / 2, hy = r.depth() / 2;
    world.bodies_xml += "<geom type=\"box\" class=\"solid\" pos=\"" + std::to_string(r.x0 + hx) + " " +
                        std::to_string(r.y0 + hy) + " 1.3\" size=\"" + std::to_string(hx) + " " + std::to_string(hy) +
                        " 1.3\" rgba=\"0.6 0.6 0.6 1\"/>\n";
    world.obstacles.push_back({Obstacle::Shape::box, r.x0 + hx, r.y0 + hy, hx, hy, 2.6, true});
    world.grid.fill_rect(r);
  }
  if (panel_y >= 0)
    world.bodies_xml += "<geom type=\"box\" pos=\"" + std::to_string(w - 0.21) + " " + std::to_string(panel_y) + " " +
                        std::to_string(panel_z) + "\" size=\"0.01 0.2 0.2\" rgba=\"1 0 0 1\"/>\n";
  world.grid.finalize();
  return world;
}

// Distance from (x, y) to the nearest obstacle's footprint, from the exact geometry.
double distance_to_obstacles(const World& w, double x, double y) {
  double best = 1e9;
  for (const auto& o : w.obstacles) {
    const bool box = o.shape == Obstacle::Shape::box;
    const double dx = std::max(std::abs(x - o.cx) - (box ? o.hx : 0), 0.0);
    const double dy = std::max(std::abs(y - o.cy) - (box ? o.hy : 0), 0.0);
    best = std::min(best, box ? std::hypot(dx, dy) : std::hypot(x - o.cx, y - o.cy) - o.hx);
  }
  return best;
}

double variance(const Frame& f) {
  double s = 0, s2 = 0;
  for (auto v : f.rgb) s += v, s2 += static_cast<double>(v) * v;
  const double n = static_cast<double>(f.rgb.size());
  return s2 / n - (s / n) * (s / n);
}

// The mean column and row of strongly red pixels; -1 when there are none.
std::pair<double, double> red_centroid(const Frame& f) {
  double sx = 0, sy = 0, n = 0;
  for (int y = 0; y < f.height; ++y)
    for (int x = 0; x < f.width; ++x) {
      const auto* p = &f.rgb[(static_cast<std::size_t>(y) * f.width + x) * 3];
      if (p[0] > 120 && p[1] < 60 && p[2] < 60) sx += x, sy += y, n += 1;
    }
  return n > 0 ? std::pair{sx / n, sy / n} : std::pair{-1.0, -1.0};
}

TEST(Simulator, GeneratedWorldsLoadAndRenderSomething) {
  for (Family f : {Family::rooms, Family::corridor, Family::open}) {
    SimConfig cfg;
    cfg.world.family = f;
    Simulator sim(cfg, 4);
    const Frame fr = sim.render();
    ASSERT_EQ(fr.width, 224);
    ASSERT_EQ(fr.height, 224);
    ASSERT_EQ(fr.rgb.size(), 224u * 224 * 3);
    EXPECT_GT(variance(fr), 50.0) << config::enum_name(f) << ": the frame is (nearly) constant";
    const auto img = to_rgb_image(fr);
    EXPECT_NEAR(img.data[5], fr.rgb[5] / 255.0f, 1e-7);
    EXPECT_GE(distance_to_obstacles(sim.world(), sim.pose().x, sim.pose().y), cfg.start_clearance - 1e-9);
  }
}

TEST(Simulator, RenderingIsDeterministicAndFollowsThePose) {
  SimConfig cfg;
  cfg.world.family = Family::rooms;
  Simulator a(cfg, 11), b(cfg, 11);
  EXPECT_EQ(model_xml(a.world(), cfg), model_xml(b.world(), cfg));
  const Frame fa = a.render(), fb = b.render();
  EXPECT_EQ(fa.rgb, fb.rgb);
  Pose2 other = a.pose();
  other.yaw += 1.0;
  const Frame turned = a.render_at(other);
  EXPECT_NE(turned.rgb, fa.rgb);
  EXPECT_EQ(b.render_at(other).rgb, turned.rgb);
  // render_at leaves the robot where it was
  EXPECT_EQ(a.pose().yaw, b.pose().yaw);
  EXPECT_EQ(a.render().rgb, fa.rgb);
  // another seed, another place; its GL context going away leaves the others working
  {
    Simulator c(cfg, 12);
    EXPECT_NE(c.render().rgb, fa.rgb);
  }
  EXPECT_EQ(a.render().rgb, fa.rgb);
  EXPECT_EQ(b.render().rgb, fa.rgb);
}

TEST(Simulator, VelocitiesAreClampedAndAccelerationsLimited) {
  SimConfig cfg;
  Simulator sim(cfg, box_world(30, 30), {3, 15, 0});
  // from rest, a command far over the limit: the speed ramps at 1 m/s² and stops at 0.8 m/s
  sim.step(0.2, {5, 0, 0});
  EXPECT_LE(sim.velocity().vx, 0.2 + 1e-3);
  EXPECT_GT(sim.velocity().vx, 0.1);
  EXPECT_LE(sim.pose().x - 3, 0.5 * 1.0 * 0.2 * 0.2 + 2e-3);
  sim.step(2.0, {5, 0, 0});
  EXPECT_NEAR(sim.velocity().vx, 0.8, 2e-3);
  EXPECT_NEAR(sim.commanded().vx, 0.8, 1e-9);
  double x0 = sim.pose().x;
  sim.step(1.0, {5, 0, 0});
  EXPECT_NEAR(sim.pose().x - x0, 0.8, 5e-3);
  EXPECT_NEAR(sim.pose().y, 15, 1e-6);
  // backwards: 0.3 m/s at most, and reversing from 0.8 takes 1.1 s at 1 m/s²
  sim.step(0.5, {-5, 0, 0});
  EXPECT_NEAR(sim.velocity().vx, 0.3, 0.02);
  sim.step(2.0, {-5, 0, 0});
  EXPECT_NEAR(sim.velocity().vx, -0.3, 2e-3);
  // sideways both ways: 0.3 m/s
  sim.step(2.0, {0, 3, 0});
  EXPECT_NEAR(sim.velocity().vy, 0.3, 2e-3);
  EXPECT_NEAR(sim.velocity().vx, 0.0, 2e-3);
  sim.step(2.0, {0, -3, 0});
  EXPECT_NEAR(sim.velocity().vy, -0.3, 2e-3);
  // yaw: 2 rad/s² up to 1 rad/s
  sim.step(2.0, {0, 0, 0});
  sim.step(0.25, {0, 0, 9});
  EXPECT_LE(sim.velocity().wz, 0.5 + 0.01);
  sim.step(1.0, {0, 0, 9});
  const double yaw0 = sim.pose().yaw;
  sim.step(1.0, {0, 0, 9});
  EXPECT_NEAR(std::remainder(sim.pose().yaw - yaw0, 2 * kPi), 1.0, 5e-3);
  EXPECT_EQ(sim.collisions(), 0);
  EXPECT_NEAR(sim.time(), 0.2 + 2 + 1 + 0.5 + 2 + 2 + 2 + 2 + 0.25 + 1 + 1, 1e-6);
}

TEST(Simulator, CommandsAreInTheRobotFrame) {
  SimConfig cfg;
  Simulator sim(cfg, box_world(20, 20), {10, 10, kPi / 2});  // facing +y
  sim.step(2.0, {0.5, 0, 0});
  EXPECT_NEAR(sim.pose().x, 10, 1e-3);
  EXPECT_GT(sim.pose().y, 10.6);
  sim.reset({10, 10, kPi / 2});
  sim.step(2.0, {0, 0.3, 0});  // left of +y is -x
  EXPECT_LT(sim.pose().x, 9.6);
  EXPECT_NEAR(sim.pose().y, 10, 1e-3);
}

TEST(Simulator, WallsAreNeverPenetratedAndCollisionsCounted) {
  SimConfig cfg;
  const World w = box_world(6, 5);
  // straight into the east wall, diagonally into the north-east corner, sideways into the south wall
  const std::pair<Pose2, Command> runs[] = {
      {{4.5, 2.5, 0}, {0.8, 0, 0}}, {{4.5, 3.5, kPi / 4}, {0.8, 0, 0}}, {{3, 1.2, 0}, {0, -0.3, 0}}};
  for (const auto& [start, cmd] : runs) {
    Simulator sim(cfg, w, start);
    double closest = 1e9;
    for (int i = 0; i < 100; ++i) {  // 5 s
      sim.step(0.05, cmd);
      closest = std::min(closest, distance_to_obstacles(w, sim.pose().x, sim.pose().y));
    }
    EXPECT_GE(closest, cfg.robot.radius - 0.01);
    EXPECT_LE(closest, cfg.robot.radius + 0.01) << "the robot reached the wall";
    EXPECT_EQ(sim.collisions(), 1);
    EXPECT_TRUE(sim.in_contact());
    EXPECT_GT(sim.contact_seconds(), 2.0);
    // backing off ends the contact; driving in again is a second collision
    sim.step(1.0, {-cmd.vx, -cmd.vy, 0});
    EXPECT_FALSE(sim.in_contact());
    sim.step(2.0, cmd);
    EXPECT_EQ(sim.collisions(), 2);
  }
}

// The scan: rays against the geometry from the base's axis, in the robot frame.
TEST(Simulator, TheScanSeesTheWallsAtTheirDistances) {
  SimConfig cfg;
  const World w = box_world(6, 5);
  Simulator sim(cfg, w, {4.5, 2.5, kPi / 2});  // facing north
  const robot::Scan s = sim.scan();
  ASSERT_EQ(s.ranges.size(), static_cast<std::size_t>(cfg.scan.beams));
  auto at = [&](double bearing) {  // the range along a robot-frame bearing
    const long i = std::lround((bearing - s.angle_min) / s.angle_step);
    return s.ranges[static_cast<std::size_t>((i % cfg.scan.beams + cfg.scan.beams) % cfg.scan.beams)];
  };
  EXPECT_NEAR(at(0), 4.8 - 2.5, 0.01) << "ahead: the north wall";
  EXPECT_NEAR(at(kPi / 2), 4.5 - 0.2, 0.01) << "left: the west wall";
  EXPECT_NEAR(at(-kPi / 2), 5.8 - 4.5, 0.01) << "right: the east wall";
  EXPECT_NEAR(at(kPi), 2.5 - 0.2, 0.01) << "behind: the south wall";
  EXPECT_DOUBLE_EQ(s.stamp, sim.time());
}

// The safety filter on the simulator's scan keeps a robot driven straight at a wall off it.
TEST(Simulator, TheSafetyFilterOnTheScanStopsBeforeTheWall) {
  SimConfig cfg;
  const World w = box_world(6, 5);
  robot::SafetyConfig sc;
  sc.radius_m = cfg.robot.radius + 0.05;
  const robot::SafetyFilter filter(sc);
  const std::pair<Pose2, Command> runs[] = {{{3.0, 2.5, 0}, {0.8, 0, 0}}, {{3.0, 3.0, kPi / 4}, {0.8, 0, 0}}, {{3, 1.5, 0}, {0, -0.3, 0}}};
  for (const auto& [start, cmd] : runs) {
    Simulator sim(cfg, w, start);
    double closest = 1e9;
    for (int i = 0; i < 120; ++i) {  // 6 s at 20 Hz, a scan each tick
      const robot::Scan s = sim.scan();
      const auto v = filter.filter({cmd.vx, cmd.vy, cmd.wz}, &s, sim.time()).velocity;
      sim.step(0.05, {v.vx, v.vy, v.omega});
      closest = std::min(closest, distance_to_obstacles(w, sim.pose().x, sim.pose().y));
    }
    EXPECT_EQ(sim.collisions(), 0);
    EXPECT_GE(closest, cfg.robot.radius + 0.02);
    EXPECT_LE(closest, sc.radius_m + sc.margin_m + 0.1) << "it went most of the way";
  }
}

TEST(Simulator, RandomDrivingInAGeneratedWorldStaysOutOfObstacles) {
  SimConfig cfg;
  cfg.world.family = Family::rooms;
  Simulator sim(cfg, 21);
  engine::Rng rng(3);
  double closest = 1e9;
  for (int i = 0; i < 120; ++i) {  // 30 s of random 0.25 s actions
    sim.step(0.25, {1.0 * rng.uniform_pm1() + 0.4, 0.3 * rng.uniform_pm1(), 1.0 * rng.uniform_pm1()});
    closest = std::min(closest, distance_to_obstacles(sim.world(), sim.pose().x, sim.pose().y));
  }
  EXPECT_GE(closest, cfg.robot.radius - 0.01);
}

// A red panel straight ahead at the camera's height sits in the image centre; yawing left by θ
// moves it right by f·tan θ pixels with f = (W/2) / tan(hfov/2); pitching down moves it up.
TEST(Simulator, CameraFieldOfViewAndOrientation) {
  SimConfig cfg;
  const World w = box_world(8, 6, 3.0, 1.0);
  Simulator sim(cfg, w, {2.0, 3.0, 0});
  const double f = 112 / std::tan(45 * kPi / 180);
  const double cx = 111.5;
  const auto [x0, y0] = red_centroid(sim.render_at({2.0 - cfg.camera.forward, 3.0, 0}));
  ASSERT_GE(x0, 0) << "the panel is not in view";
  EXPECT_NEAR(x0, cx, 1.0);
  EXPECT_NEAR(y0, cx, 1.0);
  for (double th : {0.2, -0.35}) {
    // turn about the camera itself so that only the direction changes
    const Pose2 p = {2.0 - cfg.camera.forward * std::cos(th), 3.0 - cfg.camera.forward * std::sin(th), th};
    const auto [x, y] = red_centroid(sim.render_at(p));
    EXPECT_NEAR(x, cx + f * std::tan(th), 1.5) << "yaw " << th;
  }
  cfg.camera.pitch_deg = 10;
  cfg.camera.width = 320;
  cfg.camera.height_px = 240;
  Simulator tilted(cfg, w, {2.0, 3.0, 0});
  const Frame fr = tilted.render_at({2.0 - cfg.camera.forward, 3.0, 0});
  ASSERT_EQ(fr.width, 320);
  ASSERT_EQ(fr.height, 240);
  const auto [tx, ty] = red_centroid(fr);
  EXPECT_NEAR(tx, 159.5, 1.0);
  const double fy = 160 / std::tan(45 * kPi / 180);  // square pixels: the same focal length
  EXPECT_NEAR(ty, 119.5 - fy * std::tan(10 * kPi / 180), 1.5);
}

TEST(Simulator, ConfigRejectsUnknownKeysAndBadValues) {
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<SimConfig>(config::Json{{"camera", {{"fov", 90}}}}, "sim"), Error,
                              "sim.camera.fov: unknown key");
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<SimConfig>(config::Json{{"timestep", 0.5}}, "sim"), Error,
                              "sim: timestep");
  const auto c = config::from_json<SimConfig>(
      config::Json{{"robot", {{"max_forward_mps", 0.5}}}, {"world", {{"family", "open"}}}}, "sim");
  EXPECT_EQ(c.robot.max_forward_mps, 0.5);
  EXPECT_EQ(c.world.family, Family::open);
}

}  // namespace
}  // namespace relnwm::robot::sim
