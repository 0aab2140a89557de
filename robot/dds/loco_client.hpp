// The G1's high-level locomotion API ("LocoClient", dds-interop.md §1) over plain Cyclone DDS:
// requests on rt/api/<service>/request, replies on rt/api/<service>/response matched by
// header.identity.id, as unitree_sdk2 writes them (lease 0, priority 0, JSON parameter, empty
// binary). Calls wait for a matched reader before writing and time out; codes become messages.
//
//   LocoClient loco(participant, {.service = "sport"});
//   loco.start();                              // FSM 500: walk
//   loco.set_velocity(0.3, 0, 0.1, 0.3);       // m/s, m/s, rad/s for 0.3 s
//   loco.stop_move();
#pragma once

#include <condition_variable>
#include <cstdint>
#include <future>
#include <map>
#include <mutex>
#include <string>

#include "robot/dds/dds.hpp"
#include "robot/dds/dds_config.hpp"
#include "unitree_api.h"

namespace relnwm::robot::dds {

namespace loco_api {
constexpr std::int64_t get_fsm_id = 7001, get_fsm_mode = 7002, set_fsm_id = 7101, set_velocity = 7105;
}  // namespace loco_api

namespace fsm {
constexpr int zero_torque = 0, damp = 1, squat = 2, sit = 3, lock_stand = 4, walk = 500, walk_waist = 501, run = 801;
}  // namespace fsm

/// The reason behind a Unitree RPC status code ("3104 timeout", "7302 invalid fsm id", ...).
std::string rpc_code_message(int code);

struct LocoReply {
  std::int32_t code = 0;
  std::string data;  // JSON text
};

class LocoClient {
 public:
  LocoClient(Participant& participant, LocoConfig config);
  ~LocoClient();
  LocoClient(const LocoClient&) = delete;
  LocoClient& operator=(const LocoClient&) = delete;

  /// Sends a request and returns the reply's future without waiting (the follower's SetVelocity at
  /// 20 Hz). The future throws relnwm::Error on timeout ("... no reply in 1 s (3104)"). Throws at
  /// once when no loco server is matched ("... (3102)").
  std::future<LocoReply> call_async(std::int64_t api_id, const std::string& parameter);
  /// Sends and waits; throws relnwm::Error with the API, the code and its meaning unless the
  /// reply's code is 0.
  LocoReply call(std::int64_t api_id, const std::string& parameter);

  void set_fsm_id(int id);
  int fsm_id();
  void start() { set_fsm_id(fsm::walk); }
  void damp() { set_fsm_id(fsm::damp); }
  void set_velocity(double vx, double vy, double omega, double duration_s);
  void stop_move() { set_velocity(0, 0, 0, 1.0); }  // as the SDK's StopMove

  /// A loco server is matched both ways (its request reader and its response writer).
  bool connected() const;
  /// Some reader of our requests is matched (a request would be sent).
  bool requests_matched() const { return requests_.matched() > 0; }

  /// The failure of the newest failed call (a non-zero code, a timeout, a mismatched reply) and when
  /// that call was sent; when the newest successful call was sent. A caller that does not wait for
  /// its replies (the follower) reads these to learn that the robot stopped answering or refuses;
  /// comparing send times, a late timeout of an old call does not outweigh a newer success.
  struct Outcome {
    std::string failure;
    std::chrono::steady_clock::time_point failure_sent{}, success_sent{};
  };
  Outcome outcome() const;
  /// Waits until connected(); false on timeout.
  bool wait_connected(std::chrono::duration<double> timeout) const;
  const LocoConfig& config() const { return config_; }
  /// The JSON parameter of a SetVelocity (exposed for tests and the simulator peer).
  static std::string velocity_parameter(double vx, double vy, double omega, double duration_s);

 private:
  struct Pending {
    std::int64_t api_id;
    std::promise<LocoReply> reply;
    std::chrono::steady_clock::time_point sent, deadline;
  };
  void on_response(const unitree_api_msg_dds__Response_& r);
  void expire();
  LocoConfig config_;
  Writer<unitree_api_msg_dds__Request_> requests_;
  void failed(const std::string& message, std::chrono::steady_clock::time_point sent);  // under mu_
  mutable std::mutex mu_;  // guards the four below
  std::map<std::int64_t, Pending> pending_;
  std::int64_t last_id_ = 0;
  Outcome outcome_;
  std::unique_ptr<Subscription<unitree_api_msg_dds__Response_>> responses_;
  std::atomic<bool> running_{true};
  std::thread sweeper_;  // fails calls whose reply is overdue
  std::condition_variable sweep_cv_;
};

/// The name of a loco API id for messages ("SetVelocity").
std::string loco_api_name(std::int64_t api_id);

}  // namespace relnwm::robot::dds
