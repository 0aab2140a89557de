#include "server/replay_link.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "robot/dataset/gnm_dataset.hpp"

namespace relnwm::server {

namespace fs = std::filesystem;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;

void ReplayConfig::validate() const {
  if (recording.empty()) throw Error("replay.recording: the recording folder is required in mode replay");
  if (!(speed > 0 && speed <= 100)) throw Error("replay.speed: must be within (0, 100]");
}

namespace {

// "<name>_<k>": k, for the recorder's trajectory order (names sort "_10" before "_2").
long long trajectory_number(const std::string& t) {
  const auto u = t.rfind('_');
  if (u == std::string::npos || u + 1 >= t.size()) return -1;
  const std::string d = t.substr(u + 1);
  if (!std::all_of(d.begin(), d.end(), [](char c) { return c >= '0' && c <= '9'; }) || d.size() > 12) return -1;
  return std::stoll(d);
}

}  // namespace

ReplayLink::ReplayLink(ReplayConfig config, Clock::time_point epoch) : config_(std::move(config)), epoch_(epoch) {
  config_.validate();
  const auto ds = robot::GnmDataset::open(config_.recording);
  name_ = ds.info().name;
  auto names = ds.trajectories();
  std::stable_sort(names.begin(), names.end(), [](const std::string& a, const std::string& b) {
    return trajectory_number(a) < trajectory_number(b);
  });
  // the recorded times of the frames and the plans, from the log (a torn last line is skipped)
  std::map<std::pair<std::string, int>, double> frame_t;
  std::ifstream log(fs::path(config_.recording) / "relnwm_log.jsonl");
  std::vector<std::pair<double, Json>> plans;
  for (std::string line; std::getline(log, line);) {
    Json j;
    try {
      j = Json::parse(line);
    } catch (const std::exception&) {
      continue;
    }
    if (!j.is_object() || !j.contains("t") || !j["t"].is_number()) continue;
    const std::string kind = j.value("kind", "");
    if (kind == "frame" && j.contains("trajectory") && j["trajectory"].is_string() && j.contains("index") &&
        j["index"].is_number_integer())
      frame_t[{j["trajectory"].get<std::string>(), j["index"].get<int>()}] = j["t"].get<double>();
    else if (kind == "plan")
      plans.emplace_back(j["t"].get<double>(), j);
  }
  const double period = period_ = 1.0 / ds.info().frame_rate_hz;
  double t = 0;
  for (const auto& n : names) {
    const auto tr = ds.trajectory(n);
    for (int i = 0; i < tr.frames; ++i) {
      const auto it = frame_t.find({n, i});
      t = it != frame_t.end() ? it->second : (items_.empty() ? 0.0 : items_.back().t + period);
      items_.push_back({tr.frame_path(i), {tr.poses[i].x, tr.poses[i].y, tr.poses[i].yaw}, t});
    }
  }
  if (items_.empty()) throw Error(config_.recording + ": the recording has no frames");
  const double t0 = items_.front().t;
  for (auto& it : items_) it.t -= t0;
  for (std::size_t i = 1; i < items_.size(); ++i) items_[i].t = std::max(items_[i].t, items_[i - 1].t);  // never backwards
  for (auto& [pt, p] : plans) plans_.emplace_back(pt - t0, std::move(p));
  std::stable_sort(plans_.begin(), plans_.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
}

ReplayLink::~ReplayLink() { stop(); }

void ReplayLink::start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] { loop(); });
}

void ReplayLink::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

std::shared_ptr<const robot::StampedFrame> ReplayLink::latest_frame() const {
  std::lock_guard g(mu_);
  return frame_;
}

std::optional<std::pair<engine::Pose2, double>> ReplayLink::latest_pose() const {
  std::lock_guard g(mu_);
  return pose_;
}

void ReplayLink::drive(const robot::Velocity&, double) {
  throw Error("a replay cannot be driven (mode replay plays back " + name_ + ")");
}

void ReplayLink::prepare_motion() { throw Error("a replay moves nothing (mode replay plays back " + name_ + ")"); }

Json ReplayLink::describe() const {
  std::lock_guard g(mu_);
  return {{"kind", "replay"}, {"recording", name_}, {"path", config_.recording}, {"frame", index_},
          {"frames", items_.size()}, {"lap", laps_}, {"speed", config_.speed}, {"loop", config_.loop},
          {"error", error_.empty() ? Json(nullptr) : Json(error_)}};
}

std::vector<Json> ReplayLink::take_plans() {
  std::lock_guard g(mu_);
  std::vector<Json> due;
  if (index_ < 0) return due;
  if (plan_lap_ != laps_) plan_lap_ = laps_, next_plan_ = 0;
  const double now_t = items_[static_cast<std::size_t>(index_)].t;
  while (next_plan_ < plans_.size() && plans_[next_plan_].first <= now_t) due.push_back(plans_[next_plan_++].second);
  return due;
}

void ReplayLink::loop() {
  const double length = items_.back().t + period_;  // a lap: the last frame shows for one frame period
  const auto begin = Clock::now();
  int shown = -1, lap_shown = -1;
  while (running_.load()) {
    const double elapsed = std::chrono::duration<double>(Clock::now() - begin).count() * config_.speed;
    int lap = static_cast<int>(std::floor(elapsed / length));
    double t = elapsed - lap * length;
    if (!config_.loop && lap > 0) lap = 0, t = length;
    // the last frame recorded at or before t
    const auto it = std::upper_bound(items_.begin(), items_.end(), t, [](double v, const Item& i) { return v < i.t; });
    const int index = std::max(0, static_cast<int>(it - items_.begin()) - 1);
    if (index != shown || lap != lap_shown) {
      auto f = std::make_shared<robot::StampedFrame>();
      std::string error;
      try {
        std::ifstream in(items_[static_cast<std::size_t>(index)].path, std::ios::binary);
        const std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        f->image = robot::decode_image(bytes, items_[static_cast<std::size_t>(index)].path);
        f->rgb8 = robot::to_rgb8(f->image);
      } catch (const Error& e) {
        error = e.what();
        log::warn("replay_frame_failed").kv("error", error);
      }
      const double stamp = robot::seconds_since(epoch_);
      f->stamp = stamp;
      std::lock_guard g(mu_);
      if (error.empty()) frame_ = std::move(f);
      else error_ = error;
      pose_ = {items_[static_cast<std::size_t>(index)].pose, stamp};
      index_ = index;
      laps_ = lap;
      shown = index, lap_shown = lap;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

}  // namespace relnwm::server
