// relnwm sim snapshot: PNG views of a procedural world (the chest camera at sampled free poses and
// a top-down map of the occupancy grid with those poses) for a person to look at.
// relnwm sim serve-dds: the simulator as a G1 on DDS (robot/sim/sim_dds_peer.hpp) until SIGINT or
// SIGTERM, configured by the same file `relnwm serve` reads in mode sim-dds.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>

#include "engine/core/config.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/stop_signals.hpp"

#if RELNWM_WITH_SIM
#include <pthread.h>

#include <csignal>
#include <exception>
#include <thread>

#include "engine/core/log.hpp"
#include "engine/rng.hpp"
#include "server/onboard_server.hpp"
#endif
#if RELNWM_WITH_SIM && RELNWM_WITH_DDS
#include "robot/sim/sim_dds_peer.hpp"
#endif
#if RELNWM_WITH_SIM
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

int serve_dds(const ParsedArgs& a) {
#if !RELNWM_WITH_DDS
  (void)a;
  throw Error("this build has no DDS (install cyclonedds-dev cyclonedds-tools and reconfigure)");
#else
  if (!a.has("config")) throw UsageError("sim serve-dds needs --config FILE (a serve config of mode sim-dds, e.g. config/sim-dds.json)");
  const std::string path = a.get("config");
  const auto cfg = config::from_json<server::ServeConfig>(config::load_file(path), "");
  if (cfg.mode != "sim-dds")
    throw Error(path + ": mode is '" + cfg.mode + "'; sim serve-dds plays the robot of a mode sim-dds config only");
  cfg.validate();
  sim::SimDdsPeerOptions o;
  o.sim = cfg.sim.sim;
  o.seed = cfg.sim.seed;
  o.camera_hz = cfg.sim.camera_hz;
  o.physics_hz = cfg.sim.physics_hz;
  o.peer = cfg.sim_peer;
  o.domain.domain_id = cfg.dds.domain_id;
  if (!cfg.dds.cyclone_config.empty()) {
    const std::filesystem::path c = cfg.dds.cyclone_config;
    o.domain.config_xml = robot::dds::read_cyclone_config(
        c.is_absolute() ? c.string() : (std::filesystem::absolute(path).parent_path() / c).lexically_normal().string());
  }
  o.loco_service = cfg.dds.loco.service;
  o.odometry_topic = cfg.dds.odometry.topic;
  o.camera_topic = cfg.dds.camera.topic;
  if (cfg.dds.odometry.source != robot::dds::OdometryKind::sport_state || cfg.dds.camera.source != robot::dds::CameraKind::dds)
    throw Error(path + ": sim serve-dds publishes SportModeState_ odometry and a DDS camera: dds.odometry.source must be "
                       "sport_state and dds.camera.source dds");
  StopSignals signals;  // before any thread of ours starts: SIGINT/SIGTERM go to signals.wait() below
  sim::SimDdsPeer peer(o);
  std::atomic<bool> stop{false};
  std::exception_ptr failure;
  // The peer runs on a thread of its own and this (the main) thread waits for the signal
  // (StopSignals sends one that reaches a library's thread back here).
  const pthread_t main_thread = pthread_self();
  std::thread runner([&] {
    try {
      peer.run(stop);
    } catch (...) {
      failure = std::current_exception();
    }
    // Wakes the wait below when the peer ended by itself; aimed at this thread only (blocked
    // there, it stays pending: never the default action through another thread).
    pthread_kill(main_thread, SIGTERM);
  });
  std::printf("sim serve-dds: world seed %llu on DDS domain %d (loco rt/api/%s, odometry %s, camera %s)\n",
              static_cast<unsigned long long>(o.seed), o.domain.domain_id, o.loco_service.c_str(), o.odometry_topic.c_str(),
              o.camera_topic.c_str());
  std::fflush(stdout);
  const int sig = signals.wait();
  log::info("sim_dds_stopping").kv("signal", sig == SIGINT ? "SIGINT" : "SIGTERM");
  stop.store(true);
  runner.join();
  if (failure) std::rethrow_exception(failure);
  std::printf("sim serve-dds: stopped\n");
  return 0;
#endif
}

}  // namespace
#endif

int cmd_sim(std::span<const std::string> argv) {
  ArgParser p("sim snapshot --seed S [--out DIR] [--family F] [--views N] [--config FILE.json]\n"
              "       relnwm sim serve-dds --config FILE.json",
              "snapshot: writes PNG views of the procedural world of a seed: the chest camera at N sampled free\n"
              "poses (view_<i>.png) and a top-down map of the occupancy grid with those poses (map.png).\n"
              "serve-dds: runs the simulator as a Unitree G1 on DDS (the loco API, rt/odommodestate, the camera as\n"
              "CompressedImage) until SIGINT/SIGTERM, from a serve config of mode sim-dds (its sim, sim_peer and dds\n"
              "sections): `relnwm serve` with the same file then drives it over DDS.");
  p.positionals("snapshot|serve-dds", "the action", 1, 1)
      .option("seed", "S", "world seed", "0")
      .option("out", "DIR", "output directory", "sim-snapshot")
      .option("family", "F", "layout family: rooms | corridor | open | any (overrides the config)")
      .option("views", "N", "camera views (1..8)", "4")
      .option("config", "FILE", "snapshot: simulator configuration as JSON (world, robot, camera, ...); serve-dds: a serve config");
#if RELNWM_WITH_SIM
  p.epilog("simulator fields (--config):\n" + config::describe<robot::sim::SimConfig>(""));
#endif
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  const std::string action = a.positionals()[0];
  if (action != "snapshot" && action != "serve-dds")
    throw UsageError("unknown action '" + action + "' (expected snapshot or serve-dds)");
#if RELNWM_WITH_SIM
  return action == "snapshot" ? snapshot(a) : serve_dds(a);
#else
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure with -DRELNWM_WITH_SIM=ON)");
#endif
}

}  // namespace relnwm::cli
