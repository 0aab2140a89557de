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
#include "robot/sim/map_image.hpp"
#include "robot/sim/simulator.hpp"
#endif

namespace relnwm::cli {

#if RELNWM_WITH_SIM
namespace {

namespace sim = robot::sim;

constexpr sim::Rgb kPoseColours[] = {{220, 40, 40}, {30, 160, 40}, {40, 80, 230}, {240, 150, 0},
                                            {170, 40, 200}, {0, 170, 190}, {120, 80, 30}, {90, 90, 90}};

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
  sim::MapImage map(w.grid, 2);
  for (std::size_t i = 0; i < poses.size(); ++i) map.pose(poses[i], cfg.robot.radius, kPoseColours[i % std::size(kPoseColours)]);
  const auto file = (out / "map.png").string();
  robot::write_png(file, map.width(), map.height(), map.rgb());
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
