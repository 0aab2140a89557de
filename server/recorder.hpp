// The run recorder of `relnwm serve` (issue 18, docs/api.md "Recording runs"): camera frames at the
// model's rate with their odometry poses, written as a GNM-layout dataset that `relnwm dataset
// encode`, `relnwm encoder train`, `relnwm train` and `relnwm eval trajectory` read as it is, plus
// a JSON-lines log of what happened (drive commands, waypoints sent, plans, goal energies, mode
// changes). Crash-safe: every frame is committed (JPEG, then traj_data.pkl, both atomic and
// synced) before the next, and the log is flushed line by line, so a recording cut by SIGKILL or a
// power loss is readable up to its last complete frame. Bounded: a new trajectory every
// `trajectory_frames` frames, and the recordings folder kept under `max_total_mb` by deleting the
// oldest finished recordings (the one being written is never deleted: it stops instead).
//
//   Recorder rec(config, {.frame_rate_hz = 4, .metric_waypoint_spacing = 1, .source = "relnwm serve, mode sim"});
//   rec.start("operator");                           // a new recording folder
//   rec.frame(jpeg, pose, stamp, energy);            // from one thread, at frame_rate_hz
//   rec.log({{"kind", "plan"}, ...});                // from any thread
//   rec.stop("operator");
#pragma once

#include <cstdint>
#include <cstdio>
#include <deque>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "engine/se2.hpp"

namespace relnwm::robot {
class GnmDatasetWriter;
class GnmTrajectoryAppender;
}  // namespace relnwm::robot

namespace relnwm::server {

struct RecorderConfig {
  std::string dir;               // empty: "recordings" beside the token file (~/.local/state/relnwm)
  bool on_start = false;         // record from the server's start
  int jpeg_quality = 90;
  int trajectory_frames = 1200;  // a new trajectory (folder) after this many frames: 5 min at 4 Hz
  double max_total_mb = 4096;    // every recording in `dir` together
  std::string split = "train";   // the split that lists the recording's trajectories
  template <class V>
  void visit(V& v) {
    v("dir", dir, "where recordings go, one folder each (empty: 'recordings' beside the token file)");
    v("on_start", on_start, "record from the server's start");
    v("jpeg_quality", jpeg_quality, "JPEG quality of the recorded frames (1-100)");
    v("trajectory_frames", trajectory_frames, "frames per trajectory folder; a longer recording rotates into the next");
    v("max_total_mb", max_total_mb,
      "all recordings together stay under this: the oldest finished ones are deleted, the current one stops (MB)");
    v("split", split, "the data_splits split that lists each recording's trajectories");
  }
  void validate() const;
};

struct RecordingInfo {
  double frame_rate_hz = 4.0;            // the model's rate: one frame per model step
  double metric_waypoint_spacing = 1.0;  // the model's units
  std::string source;                    // free text for the dataset's sidecar
};

class Recorder {
 public:
  Recorder(RecorderConfig config, RecordingInfo info);
  ~Recorder();
  Recorder(const Recorder&) = delete;
  Recorder& operator=(const Recorder&) = delete;

  /// Starts a new recording (a folder named rec-YYYYMMDD-HHMMSS[-N]); its name. Throws
  /// relnwm::Error when one is being recorded or the folder cannot be made.
  std::string start(const std::string& by);
  /// Ends the recording in progress (false when none).
  bool stop(const std::string& why);
  /// One camera frame (JPEG bytes) with its pose (odometry frame) and stamp; ignored when not
  /// recording. A write that fails (disk full, removed folder) stops the recording and says why in
  /// status(). From one thread.
  void frame(const std::vector<std::uint8_t>& jpeg, const engine::Pose2& pose, double stamp,
             std::optional<double> energy);
  /// A line of the recording's log (relnwm_log.jsonl), stamped by the caller; ignored when not
  /// recording. Any thread; never waits for the disk (the lines are written with the next frame).
  void log(const nlohmann::json& event);

  struct Status {
    bool active = false;
    std::string name;     // the recording in progress, or the last one
    std::string path;     // its folder
    int frames = 0;       // of the recording in progress (or the last one)
    int trajectories = 0;
    std::uint64_t bytes = 0;
    std::string ended;    // why the last recording ended ("" while recording)
  };
  /// A snapshot; never waits for a frame being written (the navigator and the streams ask).
  Status status() const;
  /// The folder that holds the recordings.
  const std::string& dir() const { return config_.dir; }
  double frame_period_s() const { return 1.0 / info_.frame_rate_hz; }

 private:
  void end_locked(const std::string& why);
  void next_trajectory_locked();
  void enforce_quota_locked(std::uint64_t more);
  void drain_log_locked();
  RecorderConfig config_;
  RecordingInfo info_;
  mutable std::mutex mu_;  // the recording: held while a frame is written (disk I/O)
  Status status_;          // under mu_; a copy for status() under status_mu_, which never waits for the disk
  mutable std::mutex status_mu_;
  Status published_;
  void publish_locked();
  std::mutex queue_mu_;    // log lines waiting for the recorder's thread: log() never waits for the disk
  std::deque<nlohmann::json> queue_;
  bool accepting_ = false;  // under queue_mu_: a recording is in progress
  std::unique_ptr<robot::GnmDatasetWriter> writer_;
  std::unique_ptr<robot::GnmTrajectoryAppender> traj_;
  std::vector<std::string> trajectories_;
  std::FILE* log_ = nullptr;
  std::uint64_t others_bytes_ = 0;  // the other recordings in dir, at the last scan
};

}  // namespace relnwm::server
