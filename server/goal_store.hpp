// Goal photos the operator uploaded (issue 5 §2): each with an id, its image, a thumbnail and
// where it came from. Uploads are checked before they are decoded (size of the body, pixels the
// header claims) and decoded before they are kept, so a bad upload costs nothing and changes
// nothing. Thread-safe: the HTTP threads add and list, the navigator reads.
//
//   GoalStore goals({.max_goals = 32});
//   const Goal& g = goals.add(body, "upload");   // throws GoalRejected (status 400/413) naming the problem
//   goals.get(g.id)->image                       // RgbImage for Navigator::set_goal
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "engine/core/error.hpp"
#include "robot/image_io.hpp"

namespace relnwm::server {

struct GoalStoreConfig {
  std::size_t max_body_bytes = 10u << 20;   // 10 MB → 413
  std::int64_t max_pixels = 40'000'000;    // 40 MP → 400, checked from the header
  std::int64_t max_request_pixels = 80'000'000;  // all images of one request together (POST /api/v1/plan)
  int max_side = 512;                       // goals are kept with their longer side at most this (float RGB)
  int max_goals = 64;                       // the oldest is dropped beyond this
  int thumbnail_side = 160;

  template <class V>
  void visit(V& v) {
    v("max_body_bytes", max_body_bytes, "largest goal upload (bytes); larger is refused with 413");
    v("max_pixels", max_pixels, "largest image (width x height, read from its header before decoding)");
    v("max_request_pixels", max_request_pixels, "all images of one request together (POST /api/v1/plan), from their headers");
    v("max_side", max_side,
      "goals are kept shrunk to this longer side (float RGB: at most 3.1 MB a goal at 512; the encoder sees 112-224)");
    v("max_goals", max_goals, "goals kept; the oldest is dropped beyond this");
    v("thumbnail_side", thumbnail_side, "longer side of the goal thumbnails (pixels)");
  }
};

/// A refused upload, with the HTTP status it maps to (400 or 413).
class GoalRejected : public Error {
 public:
  GoalRejected(int status, const std::string& what) : Error(what), status_(status) {}
  int status() const { return status_; }

 private:
  int status_;
};

/// An uploaded image checked against the limits (body bytes: 413; header pixels, truncation,
/// not an image: 400, all as GoalRejected naming `what`) before and while it is decoded.
struct CheckedImage {
  robot::RgbImage image;
  std::string format;  // jpeg, png, webp
};
CheckedImage decode_upload(std::span<const std::uint8_t> bytes, const GoalStoreConfig& limits, const std::string& what);

struct Goal {
  std::string id;      // "g1", "g2", ...: never reused
  std::string source;  // "upload", "camera" or "sim" (a view the simulator rendered)
  std::string format;  // jpeg, png, webp, or "camera"
  double created = 0;  // the caller's clock (seconds)
  robot::RgbImage image;
  std::vector<std::uint8_t> thumbnail;  // JPEG
  std::optional<std::array<double, 3>> place;  // where it was taken (x, y, yaw; odometry frame) when known
};

class GoalStore {
 public:
  /// Throws relnwm::Error for limits out of range.
  explicit GoalStore(GoalStoreConfig config = {});
  /// Checks, decodes and keeps an uploaded image (JPEG, PNG or WebP).
  std::shared_ptr<const Goal> add(std::span<const std::uint8_t> bytes, double now);
  /// Keeps a camera frame (source "camera") or a rendered view ("sim", with its place) as a goal.
  std::shared_ptr<const Goal> add_frame(const robot::RgbImage& frame, double now, const std::string& source = "camera",
                                        std::optional<std::array<double, 3>> place = std::nullopt);
  std::shared_ptr<const Goal> get(const std::string& id) const;
  /// Oldest first.
  std::vector<std::shared_ptr<const Goal>> list() const;
  bool remove(const std::string& id);

 private:
  std::shared_ptr<const Goal> keep(Goal g);
  GoalStoreConfig config_;
  mutable std::mutex mu_;
  std::vector<std::shared_ptr<const Goal>> goals_;
  std::uint64_t next_id_ = 1;
};

}  // namespace relnwm::server
