#include "server/recorder.hpp"

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <unistd.h>

#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "robot/dataset/gnm_dataset.hpp"

namespace relnwm::server {

namespace fs = std::filesystem;
using Json = nlohmann::json;

namespace {

constexpr const char* kLogName = "relnwm_log.jsonl";
constexpr const char* kPrefix = "rec-";

std::uint64_t folder_bytes(const fs::path& dir) {
  std::uint64_t n = 0;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec))
    if (it->is_regular_file(ec)) n += it->file_size(ec);
  return n;
}

std::string timestamp_name() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char b[32];
  std::strftime(b, sizeof b, "%Y%m%d-%H%M%S", &tm);
  return std::string(kPrefix) + b;
}

}  // namespace

void RecorderConfig::validate() const {
  if (jpeg_quality < 1 || jpeg_quality > 100) throw Error("recorder.jpeg_quality: must be within [1, 100]");
  if (trajectory_frames < 8) throw Error("recorder.trajectory_frames: must be >= 8 (a model's history and horizon)");
  if (!(max_total_mb > 0)) throw Error("recorder.max_total_mb: must be > 0");
  if (split.empty() || split.find('/') != std::string::npos || split == "." || split == "..")
    throw Error("recorder.split: '" + split + "' is not a split name");
}

Recorder::Recorder(RecorderConfig config, RecordingInfo info) : config_(std::move(config)), info_(std::move(info)) {
  config_.validate();
  if (config_.dir.empty()) throw Error("recorder.dir: empty (the server fills in the default)");
  if (!(info_.frame_rate_hz > 0)) throw Error("recorder: the frame rate must be > 0");
}

Recorder::~Recorder() {
  std::lock_guard g(mu_);
  if (status_.active) end_locked("the server stopped");
}

std::string Recorder::start(const std::string& by) {
  std::lock_guard g(mu_);
  if (status_.active) throw Error("already recording '" + status_.name + "' (stop it first)");
  std::error_code ec;
  fs::create_directories(config_.dir, ec);
  if (ec) throw Error("recorder.dir " + config_.dir + ": cannot create: " + ec.message());
  std::string name = timestamp_name();
  for (int k = 2; fs::exists(fs::path(config_.dir) / name, ec); ++k) name = timestamp_name() + "-" + std::to_string(k);
  const fs::path path = fs::path(config_.dir) / name;
  robot::GnmDatasetInfo di;
  di.name = name;
  di.metric_waypoint_spacing = info_.metric_waypoint_spacing;
  di.frame_rate_hz = info_.frame_rate_hz;
  di.source = info_.source;
  writer_ = std::make_unique<robot::GnmDatasetWriter>(path.string(), di);
  log_ = std::fopen((path / kLogName).c_str(), "a");
  if (!log_) {
    writer_.reset();
    throw Error((path / kLogName).string() + ": cannot open: " + std::strerror(errno));
  }
  others_bytes_ = 0;
  for (fs::directory_iterator it(config_.dir, ec), end; !ec && it != end; it.increment(ec))
    if (it->is_directory(ec) && it->path().filename() != name) others_bytes_ += folder_bytes(it->path());
  status_ = {.active = true, .name = name, .path = path.string(), .frames = 0, .trajectories = 0, .bytes = 0, .ended = ""};
  trajectories_.clear();
  traj_.reset();
  {
    std::lock_guard q(queue_mu_);
    queue_.clear();
    accepting_ = true;
  }
  const Json first{{"kind", "recording_started"}, {"by", by}, {"name", name}, {"frame_rate_hz", info_.frame_rate_hz},
                   {"metric_waypoint_spacing", info_.metric_waypoint_spacing}, {"source", info_.source}};
  std::fputs((first.dump() + "\n").c_str(), log_);
  std::fflush(log_);
  publish_locked();
  log::info("recording_started").kv("name", name).kv("by", by).kv("path", path.string());
  return name;
}

bool Recorder::stop(const std::string& why) {
  std::lock_guard g(mu_);
  if (!status_.active) return false;
  end_locked(why);
  return true;
}

void Recorder::end_locked(const std::string& why) {
  {
    std::lock_guard q(queue_mu_);
    accepting_ = false;
  }
  if (log_) {
    drain_log_locked();
    std::fputs((Json{{"kind", "recording_ended"}, {"why", why}, {"frames", status_.frames}}.dump() + "\n").c_str(), log_);
    std::fflush(log_);
    ::fsync(::fileno(log_));
    std::fclose(log_);
    log_ = nullptr;
  }
  traj_.reset();
  writer_.reset();
  status_.active = false;
  status_.ended = why;
  publish_locked();
  log::info("recording_ended").kv("name", status_.name).kv("why", why).kv("frames", status_.frames);
}

void Recorder::log(const Json& event) {
  std::lock_guard q(queue_mu_);
  if (!accepting_) return;
  if (queue_.size() >= 10000) queue_.pop_front();  // bounded even if the disk stalls
  queue_.push_back(event);
}

void Recorder::drain_log_locked() {
  std::deque<Json> lines;
  {
    std::lock_guard q(queue_mu_);
    lines.swap(queue_);
  }
  for (const auto& l : lines) std::fputs((l.dump() + "\n").c_str(), log_);
}

void Recorder::next_trajectory_locked() {
  const std::string name = status_.name + "_" + std::to_string(trajectories_.size());
  traj_ = std::make_unique<robot::GnmTrajectoryAppender>(*writer_, name);
}

void Recorder::enforce_quota_locked(std::uint64_t more) {
  const double limit = config_.max_total_mb * 1e6;
  if (static_cast<double>(others_bytes_ + status_.bytes + more) <= limit) return;
  // the oldest finished recordings first (names sort by time), never the one being written
  std::vector<fs::path> old;
  std::error_code ec;
  for (fs::directory_iterator it(config_.dir, ec), end; !ec && it != end; it.increment(ec))
    if (it->is_directory(ec) && it->path().filename() != status_.name &&
        it->path().filename().string().rfind(kPrefix, 0) == 0)
      old.push_back(it->path());
  std::sort(old.begin(), old.end());
  for (const auto& p : old) {
    if (static_cast<double>(others_bytes_ + status_.bytes + more) <= limit) break;
    const std::uint64_t b = folder_bytes(p);
    fs::remove_all(p, ec);
    if (ec) continue;
    others_bytes_ = others_bytes_ > b ? others_bytes_ - b : 0;
    log::warn("recording_deleted").kv("name", p.filename().string()).kv("why", "recorder.max_total_mb");
    std::fputs((Json{{"kind", "recording_deleted"}, {"name", p.filename().string()}, {"why", "quota"}}.dump() + "\n").c_str(),
               log_);
  }
  if (static_cast<double>(others_bytes_ + status_.bytes + more) > limit)
    throw Error("the recordings reached recorder.max_total_mb (" + std::to_string(config_.max_total_mb) +
                " MB) with nothing older left to delete");
}

void Recorder::frame(const std::vector<std::uint8_t>& jpeg, const engine::Pose2& pose, double stamp,
                     std::optional<double> energy) {
  std::lock_guard g(mu_);
  if (!status_.active) return;
  try {
    enforce_quota_locked(jpeg.size() + 64);
    const bool first = !traj_;
    if (first || traj_->frames() >= config_.trajectory_frames) {
      next_trajectory_locked();
      ++status_.trajectories;
    }
    const std::uint64_t before = traj_->bytes();
    traj_->append(jpeg, {pose.x, pose.y, pose.theta});
    status_.bytes += traj_->bytes() - before;
    if (traj_->frames() == 1) {  // a new trajectory: listed in the split once its first frame is on disk
      trajectories_.push_back(traj_->name());
      writer_->write_splits({{config_.split, trajectories_}});
    }
    drain_log_locked();
    Json line{{"kind", "frame"},   {"t", stamp},     {"trajectory", traj_->name()}, {"index", traj_->frames() - 1},
              {"x", pose.x},       {"y", pose.y},    {"yaw", pose.theta},
              {"energy", energy ? Json(*energy) : Json(nullptr)}};
    std::fputs((line.dump() + "\n").c_str(), log_);
    std::fflush(log_);
    ::fsync(::fileno(log_));
    ++status_.frames;
    publish_locked();
  } catch (const Error& e) {
    log::warn("recording_failed").kv("name", status_.name).kv("error", e.what());
    end_locked(std::string("failed: ") + e.what());
  }
}

void Recorder::publish_locked() {
  std::lock_guard p(status_mu_);
  published_ = status_;
}

Recorder::Status Recorder::status() const {
  std::lock_guard p(status_mu_);
  return published_;
}

}  // namespace relnwm::server
