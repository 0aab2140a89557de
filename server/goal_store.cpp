#include "server/goal_store.hpp"

#include <algorithm>

#include "robot/image_probe.hpp"

namespace relnwm::server {

std::shared_ptr<const Goal> GoalStore::add(std::span<const std::uint8_t> bytes, double now) {
  if (bytes.size() > config_.max_body_bytes)
    throw GoalRejected(413, "the image is " + std::to_string(bytes.size()) + " bytes, more than the limit of " +
                                std::to_string(config_.max_body_bytes));
  robot::ImageHeader h;
  try {
    h = robot::probe_image(bytes, "goal image");
  } catch (const Error& e) {
    throw GoalRejected(400, e.what());
  }
  const std::int64_t pixels = static_cast<std::int64_t>(h.width) * h.height;
  if (pixels > config_.max_pixels)
    throw GoalRejected(400, "goal image: " + std::to_string(h.width) + "x" + std::to_string(h.height) + " " + h.format +
                                " is more than the limit of " + std::to_string(config_.max_pixels) + " pixels");
  if (!h.complete) throw GoalRejected(400, "goal image: the " + h.format + " file is truncated");
  Goal g;
  try {
    g.image = robot::decode_image(bytes, "goal image");
  } catch (const Error& e) {
    throw GoalRejected(400, e.what());  // truncated or corrupt after a valid header
  }
  g.source = "upload";
  g.format = h.format;
  g.created = now;
  return keep(std::move(g));
}

std::shared_ptr<const Goal> GoalStore::add_frame(const robot::RgbImage& frame, double now) {
  Goal g;
  g.image = frame;
  g.source = "camera";
  g.format = "camera";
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
