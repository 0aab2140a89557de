// The simulator wearing the G1's DDS face (`relnwm sim serve-dds`, issue 6 §6): it answers the loco
// API on rt/api/<service>/request (SetVelocity held for its duration, StopMove, Damp, Start and the
// other FSM ids, GetFsmId), publishes odometry as unitree_go SportModeState_ (in the frame of its
// start pose, as the G1's odometer) and the chest camera as sensor_msgs/CompressedImage. The
// server's DDS link cannot tell it from a robot.
//
//   SimDdsPeer peer(options);
//   peer.run(stop_flag);   // steps, renders and publishes until stop_flag is set (renders make
//                          // the OpenGL context current on the calling thread)
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "robot/dds/dds.hpp"
#include "robot/dds/dds_config.hpp"
#include "robot/sim/simulator.hpp"

namespace relnwm::robot::sim {

struct SimDdsPeerOptions {
  SimConfig sim;
  std::uint64_t seed = 7;
  double camera_hz = 10;
  double physics_hz = 50;
  dds::SimPeerConfig peer;
  dds::DomainConfig domain;
  std::string loco_service = "sport";
  std::string odometry_topic = "rt/odommodestate";
  std::string camera_topic = "rt/camera/image_raw/compressed";
};

/// The loco server's answer to one request: status code and reply JSON. Pure, for tests.
struct LocoAnswer {
  int code = 0;
  std::string data;
};

class SimDdsPeer {
 public:
  explicit SimDdsPeer(SimDdsPeerOptions options);
  ~SimDdsPeer();
  SimDdsPeer(const SimDdsPeer&) = delete;
  SimDdsPeer& operator=(const SimDdsPeer&) = delete;
  /// Steps physics in real time, publishes, answers; returns when `stop` becomes true.
  void run(const std::atomic<bool>& stop);
  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace relnwm::robot::sim
