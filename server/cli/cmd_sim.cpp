// relnwm sim snapshot: PNG views of a procedural world (the chest camera at sampled free poses and
// a top-down map of the occupancy grid with those poses) for a person to look at.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>

#include "engine/core/config.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

#if RELNWM_WITH_SIM
#include "engine/rng.hpp"
#include "robot/image_io.hpp"
#include "robot/sim/simulator.hpp"
#endif

namespace relnwm::cli {

#if RELNWM_WITH_SIM
namespace {

namespace sim = robot::sim;

constexpr std::uint8_t kPoseColours[][3] = {{220, 40, 40}, {30, 160, 40}, {40, 80, 230}, {240, 150, 0},
                                            {170, 40, 200}, {0, 170, 190}, {120, 80, 30}, {90, 90, 90}};

// The grid, north up, `scale` pixels per cell: free white, occupied dark, outside grey; the poses
// as discs of the robot's radius with a heading line, in kPoseColours order.
std::vector<std::uint8_t> draw_map(const sim::OccupancyGrid& g, const std::vector<sim::Pose2>& poses, double radius,
                                   int scale, int& width, int& height) {
  width = g.width() * scale;
  height = g.height() * scale;
  std::vector<std::uint8_t> img(static_cast<std::size_t>(width) * height * 3);
  auto put = [&](int px, int py, const std::uint8_t* c) {
    if (px < 0 || py < 0 || px >= width || py >= height) return;
    std::uint8_t* p = &img[(static_cast<std::size_t>(py) * width + px) * 3];
    p[0] = c[0], p[1] = c[1], p[2] = c[2];
  };
  const std::uint8_t shades[3][3] = {{250, 250, 250}, {40, 40, 40}, {170, 170, 170}};
  for (int py = 0; py < height; ++py)
    for (int px = 0; px < width; ++px) put(px, py, shades[g.at(px / scale, g.height() - 1 - py / scale)]);
  const double ppm = scale / g.resolution();  // pixels per metre
  auto to_px = [&](double x, double y) {
    return std::pair<double, double>((x - g.x0()) * ppm, height - (y - g.y0()) * ppm);
  };
  for (std::size_t i = 0; i < poses.size(); ++i) {
    const auto* c = kPoseColours[i % std::size(kPoseColours)];
    const auto [cx, cy] = to_px(poses[i].x, poses[i].y);
    const double r = radius * ppm;
    for (int dy = -static_cast<int>(r); dy <= r; ++dy)
      for (int dx = -static_cast<int>(r); dx <= r; ++dx)
        if (dx * dx + dy * dy <= r * r) put(static_cast<int>(cx) + dx, static_cast<int>(cy) + dy, c);
    for (double s = 0; s < 3 * r; s += 0.5)  // heading: image y grows southwards
      for (int w = -1; w <= 1; ++w)
        put(static_cast<int>(cx + s * std::cos(poses[i].yaw)) + w, static_cast<int>(cy - s * std::sin(poses[i].yaw)), c);
  }
  return img;
}

int snapshot(const ParsedArgs& a) {
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const int views = static_cast<int>(a.get_int("views", 1, 8));
  const std::filesystem::path out = a.get("out");
  sim::SimConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<sim::SimConfig>(config::load_file(*path), "");
  if (auto family = a.maybe("family")) {
    config::Json j = *family;
    config::read_value(j, "--family", cfg.world.family);
  }
  std::filesystem::create_directories(out);
  sim::Simulator s(cfg, seed);
  const auto& w = s.world();
  std::printf("world seed %llu: %s, %zu rooms, %zu doors, %zu obstacles, %zu landmarks, %.1f x %.1f m\n",
              static_cast<unsigned long long>(seed), std::string(config::enum_name(w.family)).c_str(), w.rooms.size(),
              w.doors.size(), w.obstacles.size(), w.landmarks.size(), w.bounds.width(), w.bounds.depth());
  engine::Rng rng(seed, engine::Rng::stream_of("snapshot"));
  std::vector<sim::Pose2> poses;
  for (int i = 0; i < views; ++i) {
    const auto p = w.grid.sample_free_pose(rng, cfg.start_clearance);
    poses.push_back(p);
    const auto f = s.render_at(p);
    const auto file = (out / ("view_" + std::to_string(i) + ".png")).string();
    robot::write_png(file, f.width, f.height, f.rgb);
    std::printf("%s: pose x %.2f y %.2f yaw %.2f (map colour %d,%d,%d)\n", file.c_str(), p.x, p.y, p.yaw,
                kPoseColours[i][0], kPoseColours[i][1], kPoseColours[i][2]);
  }
  int mw = 0, mh = 0;
  const auto map = draw_map(w.grid, poses, cfg.robot.radius, 2, mw, mh);
  const auto file = (out / "map.png").string();
  robot::write_png(file, mw, mh, map);
  std::printf("%s: occupancy grid %dx%d cells of %.2f m, north up\n", file.c_str(), w.grid.width(), w.grid.height(),
              w.grid.resolution());
  return 0;
}

}  // namespace
#endif

int cmd_sim(std::span<const std::string> argv) {
  ArgParser p("sim snapshot --seed S [--out DIR] [--family F] [--views N] [--config FILE.json]",
              "Writes PNG views of the procedural world of a seed: the chest camera at N sampled free poses\n"
              "(view_<i>.png) and a top-down map of the occupancy grid with those poses (map.png).");
  p.positionals("snapshot", "the action", 1, 1)
      .option("seed", "S", "world seed", "0")
      .option("out", "DIR", "output directory", "sim-snapshot")
      .option("family", "F", "layout family: rooms | corridor | open | any (overrides the config)")
      .option("views", "N", "camera views (1..8)", "4")
      .option("config", "FILE", "simulator configuration as JSON (world, robot, camera, ...)");
#if RELNWM_WITH_SIM
  p.epilog("simulator fields (--config):\n" + config::describe<robot::sim::SimConfig>(""));
#endif
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  if (a.positionals()[0] != "snapshot") throw UsageError("unknown action '" + a.positionals()[0] + "' (expected snapshot)");
#if RELNWM_WITH_SIM
  return snapshot(a);
#else
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure with -DRELNWM_WITH_SIM=ON)");
#endif
}

}  // namespace relnwm::cli
