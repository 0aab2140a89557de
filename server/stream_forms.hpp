// The live streams' messages in their forms for slow viewers (http::StreamMessage; the pacing is
// server/http/pacer.hpp): camera frames as JPEGs of falling quality and size, each made when a
// viewer first needs it; plans with and without their candidates. docs/api.md, "Slow links".
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>

#include "robot/frame.hpp"
#include "server/http/server.hpp"

namespace relnwm::server {

/// A camera frame for the /ws camera channel. Form 0 is JPEG at `quality`, 1 at most 50, 2 at most
/// 30, 3 at most 30 and half the size. Every form carries a COM segment with
/// {"seq", "t" (the frame's stamp, the API clock), "quality", "width", "height", "level"}.
class CameraForms final : public http::StreamMessage {
 public:
  /// Encodes form 0 now (throws relnwm::Error when the frame cannot be encoded).
  CameraForms(std::shared_ptr<const robot::StampedFrame> frame, std::uint64_t seq, int quality);
  std::shared_ptr<const std::string> form(int level) const override;
  /// JPEG quality and longest side (0: as captured) of each form.
  static int quality_of(int level, int quality);
  static int max_side_of(int level, int width, int height);

 private:
  std::shared_ptr<const std::string> encode(int level) const;
  std::shared_ptr<const robot::StampedFrame> frame_;
  std::uint64_t seq_;
  int quality_;
  mutable std::mutex mu_;
  mutable std::array<std::shared_ptr<const std::string>, http::kLevels> forms_;
};

/// A plan message (docs/api.md) in its forms: whole, then without its candidates.
std::shared_ptr<const http::StreamMessage> plan_forms(const nlohmann::json& plan);

}  // namespace relnwm::server
