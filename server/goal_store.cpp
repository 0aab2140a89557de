#include "server/goal_store.hpp"

#include <algorithm>

#include "robot/image_probe.hpp"

namespace relnwm::server {

CheckedImage decode_upload(std::span<const std::uint8_t> bytes, const GoalStoreConfig& limits, const std::string& what) {
  if (bytes.size() > limits.max_body_bytes)
    throw GoalRejected(413, what + ": " + std::to_string(bytes.size()) + " bytes, more than the limit of " +
                                std::to_string(limits.max_body_bytes));
  robot::ImageHeader h;
  try {
    h = robot::probe_image(bytes, what);
  } catch (const Error& e) {
    throw GoalRejected(400, e.what());
  }
  const std::int64_t pixels = static_cast<std::int64_t>(h.width) * h.height;
  if (pixels > limits.max_pixels)
    throw GoalRejected(400, what + ": " + std::to_string(h.width) + "x" + std::to_string(h.height) + " " + h.format +
                                " is more than the limit of " + std::to_string(limits.max_pixels) + " pixels");
  if (!h.complete) throw GoalRejected(400, what + ": the " + h.format + " file is truncated");
  CheckedImage out;
  out.format = h.format;
  try {
    out.image = robot::decode_image(bytes, what);
  } catch (const Error& e) {
    throw GoalRejected(400, e.what());  // truncated or corrupt after a valid header
  }
  return out;
}

GoalStore::GoalStore(GoalStoreConfig config) : config_(config) {
  if (config_.max_pixels < 1) throw Error("goals.max_pixels: must be >= 1");
  if (config_.max_request_pixels < config_.max_pixels) throw Error("goals.max_request_pixels: must be >= max_pixels");
  if (config_.max_side < 64 || config_.max_side > 8192) throw Error("goals.max_side: must be in [64, 8192]");
  if (config_.max_goals < 1 || config_.max_goals > 4096) throw Error("goals.max_goals: must be in [1, 4096]");
  if (config_.thumbnail_side < 16 || config_.thumbnail_side > 1024) throw Error("goals.thumbnail_side: must be in [16, 1024]");
}

std::shared_ptr<const Goal> GoalStore::add(std::span<const std::uint8_t> bytes, double now) {
  auto [image, format] = decode_upload(bytes, config_, "goal image");
  Goal g;
  g.image = robot::shrink_to(image, config_.max_side);
  g.source = "upload";
  g.format = format;
  g.created = now;
  return keep(std::move(g));
}

std::shared_ptr<const Goal> GoalStore::add_frame(const robot::RgbImage& frame, double now, const std::string& source,
                                                 std::optional<std::array<double, 3>> place) {
  Goal g;
  g.image = robot::shrink_to(frame, config_.max_side);
  g.source = source;
  g.format = source;
  g.place = place;
  g.created = now;
  return keep(std::move(g));
}

std::shared_ptr<const Goal> GoalStore::keep(Goal g) {
  g.thumbnail = robot::thumbnail_jpeg(g.image, config_.thumbnail_side);
  std::lock_guard lock(mu_);
  g.id = "g" + std::to_string(next_id_++);
  auto p = std::make_shared<const Goal>(std::move(g));
  goals_.push_back(p);
  if (static_cast<int>(goals_.size()) > config_.max_goals) goals_.erase(goals_.begin());
  return p;
}

std::shared_ptr<const Goal> GoalStore::get(const std::string& id) const {
  std::lock_guard lock(mu_);
  for (const auto& g : goals_)
    if (g->id == id) return g;
  return nullptr;
}

std::vector<std::shared_ptr<const Goal>> GoalStore::list() const {
  std::lock_guard lock(mu_);
  return goals_;
}

bool GoalStore::remove(const std::string& id) {
  std::lock_guard lock(mu_);
  const auto it = std::find_if(goals_.begin(), goals_.end(), [&](const auto& g) { return g->id == id; });
  if (it == goals_.end()) return false;
  goals_.erase(it);
  return true;
}

}  // namespace relnwm::server
