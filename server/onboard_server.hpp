// The onboard server (`relnwm serve`, issue 5): the robot link, the navigator service, the goal
// gallery, the control lock, the HTTP API v1 and the live streams on one HttpServer
// (docs/api.md). Threads: the HTTP I/O threads (routes: short; navigator commands wait for the
// navigator's next step), the navigator thread (plans; its listener publishes plans), the
// streams thread (camera JPEG and state at fixed rates, the driven path, the energy history), the
// command worker (WebSocket commands, the lease watchdog), the robot's own thread.
//
//   OnboardServer server(config, encoder, model);
//   server.start();  ...  server.stop();
#pragma once
#include <cstdint>
#include <memory>
#include <string>

#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "robot/dds/dds_config.hpp"
#include "robot/safety_filter.hpp"
#include "robot/sim/simulator.hpp"
#include "server/goal_store.hpp"
#include "server/http/config.hpp"
#include "server/navigator.hpp"
#include "server/recorder.hpp"
#include "server/replay_link.hpp"

namespace relnwm::server {

struct StreamsConfig {
  double camera_hz = 10;     // camera frames to viewers per second (and the JPEG for camera.jpg)
  int jpeg_quality = 80;
  double state_hz = 5;       // state messages per second (and on every change)
  double history_hz = 1;     // state messages per second that carry the path and energy history
  int energy_history = 300;  // (time, energy) points kept
  int path_points = 2000;    // driven poses kept
  double path_step_m = 0.05; // a new path point after this much motion
  template <class V>
  void visit(V& v) {
    v("camera_hz", camera_hz, "camera frames streamed to each viewer per second");
    v("jpeg_quality", jpeg_quality, "JPEG quality of the camera stream (1-100)");
    v("state_hz", state_hz, "state messages per second (besides one on every change)");
    v("history_hz", history_hz, "state messages per second that also carry the path and the energy history");
    v("energy_history", energy_history, "points of the energy history in the state");
    v("path_points", path_points, "points of the driven path in the state");
    v("path_step_m", path_step_m, "a new path point after this much motion (m)");
  }
  void validate() const;
};

/// Driving by hand from the UI or the API (docs/api.md, "Driving by hand").
struct TeleopConfig {
  double deadman_s = 0.3;  // a drive command holds this long; none newer: the robot stops
  template <class V>
  void visit(V& v) {
    v("deadman_s", deadman_s, "a drive command moves the robot for at most this long unless renewed (s)");
  }
  void validate() const;
};

/// The simulator (mode "sim": embedded; mode "sim-dds": what `relnwm sim serve-dds` runs).
struct SimLinkConfig {
  std::uint64_t seed = 7;  // the world
  double camera_hz = 10;   // rendered frames per second
  double physics_hz = 50;
  robot::FollowerConfig follower;  // the motion layer (the DDS link's, on a G1)
  robot::SafetyConfig safety;      // the scan-based filter after it (robot/safety_filter.hpp)
  robot::sim::SimConfig sim;
  template <class V>
  void visit(V& v) {
    v("seed", seed, "procedural world seed");
    v("camera_hz", camera_hz, "camera frames rendered per second");
    v("physics_hz", physics_hz, "control updates per second");
    v("follower", follower, "the waypoint follower that drives the simulated base (the G1 link's motion layer)");
    v("safety", safety, "the range-scan safety filter between the follower and the base (keeps the robot off walls)");
    sim.visit(v);
  }
};

struct ServeConfig {
  std::string mode = "sim";
  std::string model = "demo/model.safetensors";  // relative paths: to the config file's folder
  std::string encoder_weights;                   // empty: the deterministic random ViT-S/16 of seed 0
  std::string recognition_weights;               // empty: the goal energy on the model's states
  std::string token_file;                        // empty: ~/.local/state/relnwm/token
  double control_lease_s = 15;
  int plan_threads = 0;                          // POST /api/v1/plan (0: every core)
  http::HttpConfig http;
  NavigatorConfig navigator;
  GoalStoreConfig goals;
  StreamsConfig streams;
  TeleopConfig teleop;
  RecorderConfig recorder;
  ReplayConfig replay;
  SimLinkConfig sim;
  robot::dds::DdsLinkConfig dds;
  robot::dds::SimPeerConfig sim_peer;
  template <class V>
  void visit(V& v) {
    v("mode", mode, "robot link: sim (the embedded simulator) | sim-dds (`relnwm sim serve-dds` over DDS) | g1 (a Unitree G1 over DDS) "
      "| replay (a recording played back: `relnwm replay`)");
    v("model", model, "world model (.safetensors); relative to this file's folder");
    v("encoder_weights", encoder_weights,
      "encoder weights (.safetensors); empty: the deterministic random ViT-S/16 of seed 0 (the demo's, not DINOv3)");
    v("recognition_weights", recognition_weights,
      "a second encoder (.safetensors) that decides what looks like the goal: arrival, the look-arounds (navigator.arrival_* "
      "are on its energy; docs/design/recognition.md); empty: the goal energy on the world model's states");
    v("token_file", token_file, "where a generated control token is kept (empty: ~/.local/state/relnwm/token)");
    v("control_lease_s", control_lease_s, "the control lock's lease; a lapsed lease stops the robot (s)");
    v("plan_threads", plan_threads, "threads of POST /api/v1/plan (0: every core)");
    v("http", http, "HTTP and WebSocket server");
    v("navigator", navigator, "navigator and planner");
    v("goals", goals, "goal uploads");
    v("streams", streams, "live streams");
    v("teleop", teleop, "driving by hand");
    v("recorder", recorder, "recording runs as GNM-layout datasets");
    v("replay", replay, "mode replay: a recording played back (`relnwm replay`)");
    v("sim", sim, "the simulator (mode sim; and `relnwm sim serve-dds` for mode sim-dds)");
    v("dds", dds, "the DDS robot link (modes g1 and sim-dds)");
    v("sim_peer", sim_peer, "how `relnwm sim serve-dds` plays the G1 (mode sim-dds)");
  }
  void validate() const;
};

class OnboardServer {
 public:
  /// `encoder` and `model` (and the recognizer's encoder) must outlive the server. Throws
  /// relnwm::Error when they do not fit.
  OnboardServer(ServeConfig config, const engine::VitEncoder& encoder, const engine::WorldModel& model,
                std::optional<Recognizer> recognizer = std::nullopt);
  ~OnboardServer();
  OnboardServer(const OnboardServer&) = delete;
  OnboardServer& operator=(const OnboardServer&) = delete;
  /// Starts the robot link, the navigator, the streams, then listens (throws naming the address).
  void start();
  /// Stops listening, halts the robot, stops every thread. Not from a handler.
  void stop();
  int port() const;
  const std::string& token() const;
  /// Seconds since the server was made: the clock of every time in the API.
  double now() const;
  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace relnwm::server
