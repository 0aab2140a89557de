#include "server/stream_forms.hpp"

#include <algorithm>

#include "robot/image_io.hpp"
#include "server/http/router.hpp"

namespace relnwm::server {

int CameraForms::quality_of(int level, int quality) {
  static constexpr int cap[http::kLevels] = {100, 50, 30, 30};
  return std::min(quality, cap[std::clamp(level, 0, http::kLevels - 1)]);
}

int CameraForms::max_side_of(int level, int width, int height) {
  return level >= 3 ? std::max(1, std::max(width, height) / 2) : 0;
}

CameraForms::CameraForms(std::shared_ptr<const robot::StampedFrame> frame, std::uint64_t seq, int quality)
    : frame_(std::move(frame)), seq_(seq), quality_(quality) {
  forms_[0] = encode(0);
}

std::shared_ptr<const std::string> CameraForms::encode(int level) const {
  const auto& f = *frame_;
  const int w = f.image.width, h = f.image.height, side = max_side_of(level, w, h);
  const double s = side > 0 ? static_cast<double>(side) / std::max(w, h) : 1.0;
  const int q = quality_of(level, quality_);
  const nlohmann::json meta = {{"seq", seq_},
                               {"t", f.stamp},
                               {"quality", q},
                               {"width", side > 0 ? std::max(1, static_cast<int>(w * s + 0.5)) : w},
                               {"height", side > 0 ? std::max(1, static_cast<int>(h * s + 0.5)) : h},
                               {"level", level}};
  const auto jpeg = robot::encode_jpeg_rgb8(w, h, f.rgb8, q, side, http::dump_json(meta));
  return std::make_shared<const std::string>(jpeg.begin(), jpeg.end());
}

std::shared_ptr<const std::string> CameraForms::form(int level) const {
  level = std::clamp(level, 0, http::kLevels - 1);
  std::lock_guard g(mu_);  // held while a form is made: viewers at one level share it
  if (!forms_[level]) forms_[level] = encode(level);
  return forms_[level];
}

std::shared_ptr<const http::StreamMessage> plan_forms(const nlohmann::json& plan) {
  nlohmann::json lean = plan;
  lean.erase("candidates");
  return std::make_shared<const http::FixedForms>(std::vector<std::shared_ptr<const std::string>>{
      std::make_shared<const std::string>(http::dump_json(plan)), std::make_shared<const std::string>(http::dump_json(lean))});
}

}  // namespace relnwm::server
