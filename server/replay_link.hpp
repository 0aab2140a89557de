// A recording played back as the robot (`relnwm replay`, mode "replay"; docs/api.md "Replaying a
// recording"): the recording's camera frames and odometry poses appear on the link at the pace they
// were recorded (times `speed`, looping), and its plans are handed to the server to stream at their
// recorded times, so the UI shows the run as it happened. Nothing moves: navigation and driving are
// refused (prepare_motion and drive throw), follow() and halt() do nothing.
//
//   ReplayLink link("~/.local/state/relnwm/recordings/rec-20261220-231500", {.speed = 1, .loop = true}, epoch);
//   link.start();  ...  auto plans = link.take_plans();  // the plan lines now due, oldest first
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "robot/robot_link.hpp"

namespace relnwm::server {

struct ReplayConfig {
  std::string recording;  // a recording folder (a GNM-layout dataset with relnwm_log.jsonl)
  double speed = 1.0;     // 2: twice as fast
  bool loop = true;       // from the start again after the last frame
  template <class V>
  void visit(V& v) {
    v("recording", recording, "mode replay: the recording folder to play back");
    v("speed", speed, "mode replay: playback speed (1: as recorded)");
    v("loop", loop, "mode replay: start over after the last frame");
  }
  void validate() const;
};

class ReplayLink final : public robot::RobotLink {
 public:
  /// Reads the recording's trajectories and log now (throws relnwm::Error naming what is wrong);
  /// frames are decoded as they are played.
  ReplayLink(ReplayConfig config, std::chrono::steady_clock::time_point epoch);
  ~ReplayLink() override;
  void start() override;
  void stop() override;
  std::shared_ptr<const robot::StampedFrame> latest_frame() const override;
  std::optional<std::pair<engine::Pose2, double>> latest_pose() const override;
  void follow(std::vector<robot::Waypoint>) override {}
  void halt() override {}
  void drive(const robot::Velocity&, double) override;
  void prepare_motion() override;
  nlohmann::json describe() const override;
  /// The recorded plan lines whose time has come since the last call (plan objects, odometry frame).
  std::vector<nlohmann::json> take_plans();
  int frames() const { return static_cast<int>(items_.size()); }

 private:
  struct Item {
    std::string path;  // the JPEG
    engine::Pose2 pose;
    double t = 0;      // seconds from the recording's first frame
  };
  void loop();
  ReplayConfig config_;
  std::chrono::steady_clock::time_point epoch_;
  std::string name_;
  double period_ = 0.25;  // one frame of the recording's rate
  std::vector<Item> items_;
  std::vector<std::pair<double, nlohmann::json>> plans_;  // (time from the first frame, plan)
  std::thread thread_;
  std::atomic<bool> running_{false};
  mutable std::mutex mu_;
  std::shared_ptr<const robot::StampedFrame> frame_;
  std::optional<std::pair<engine::Pose2, double>> pose_;
  int index_ = -1, laps_ = 0;
  std::size_t next_plan_ = 0;
  int plan_lap_ = 0;
  std::string error_;  // a frame that could not be read (the replay goes on)
};

}  // namespace relnwm::server
