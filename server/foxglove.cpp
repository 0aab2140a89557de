#include "server/foxglove.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <mutex>

#include "server/http/router.hpp"

namespace relnwm::server::foxglove {

using Json = nlohmann::json;

namespace {

// ---- JSON Schemas (the Foxglove schemas' fields that these messages use, exactly as named) ----

Json number() { return {{"type", "number"}}; }
Json integer() { return {{"type", "integer"}}; }
Json string_() { return {{"type", "string"}}; }
Json object(Json props, std::vector<std::string> required = {}) {
  Json o = {{"type", "object"}, {"properties", std::move(props)}};
  if (required.empty())
    for (auto it = o["properties"].begin(); it != o["properties"].end(); ++it) required.push_back(it.key());
  o["required"] = required;
  return o;
}
Json array(Json items) { return {{"type", "array"}, {"items", std::move(items)}}; }
Json time_schema() { return object({{"sec", integer()}, {"nsec", integer()}}); }
Json vector3() { return object({{"x", number()}, {"y", number()}, {"z", number()}}); }
Json quaternion() { return object({{"x", number()}, {"y", number()}, {"z", number()}, {"w", number()}}); }
Json pose_schema() { return object({{"position", vector3()}, {"orientation", quaternion()}}); }
Json color() { return object({{"r", number()}, {"g", number()}, {"b", number()}, {"a", number()}}); }

Json with_title(Json s, const std::string& title) {
  s["title"] = title;
  return s;
}

http::FoxgloveChannel channel(const std::string& topic, const std::string& name, Json schema) {
  return {topic, name, http::dump_json(with_title(std::move(schema), name))};
}

// ---- messages ----

Json stamp(double unix_s) {
  const auto n = ns(unix_s);
  return {{"sec", n / 1000000000u}, {"nsec", n % 1000000000u}};
}
Json position(double x, double y) { return {{"x", x}, {"y", y}, {"z", 0.0}}; }
Json yaw_quaternion(double yaw) { return {{"x", 0.0}, {"y", 0.0}, {"z", std::sin(yaw / 2)}, {"w", std::cos(yaw / 2)}}; }
Json pose(double x, double y, double yaw) { return {{"position", position(x, y)}, {"orientation", yaw_quaternion(yaw)}}; }

// green (low energy) to red (high), as the UI's top-down view
Json energy_color(double e, double lo, double hi, double alpha) {
  const double u = hi > lo ? std::clamp((e - lo) / (hi - lo), 0.0, 1.0) : 0.0;
  return {{"r", u}, {"g", 1.0 - u}, {"b", 0.2}, {"a", alpha}};
}

Json line(const Json& trajectory, const Json& origin, double thickness, Json rgba) {
  Json points = Json::array();
  points.push_back(origin);
  for (const auto& p : trajectory) points.push_back(position(p[0].get<double>(), p[1].get<double>()));
  return {{"type", 0},  // LINE_STRIP
          {"pose", pose(0, 0, 0)},
          {"thickness", thickness},
          {"scale_invariant", false},
          {"points", std::move(points)},
          {"color", std::move(rgba)},
          {"colors", Json::array()},
          {"indices", Json::array()}};
}

class CameraImage final : public http::StreamMessage {
 public:
  CameraImage(std::shared_ptr<const CameraForms> frame, double unix_s) : frame_(std::move(frame)), unix_s_(unix_s) {}
  std::shared_ptr<const std::string> form(int level) const override {
    level = std::clamp(level, 0, http::kLevels - 1);
    std::lock_guard g(mu_);
    if (!forms_[level])
      forms_[level] = std::make_shared<const std::string>(http::dump_json(
          {{"timestamp", stamp(unix_s_)}, {"frame_id", "camera"}, {"format", "jpeg"}, {"data", base64(*frame_->form(level))}}));
    return forms_[level];
  }

 private:
  std::shared_ptr<const CameraForms> frame_;
  double unix_s_;
  mutable std::mutex mu_;
  mutable std::array<std::shared_ptr<const std::string>, http::kLevels> forms_;
};

}  // namespace

std::vector<http::FoxgloveChannel> channels() {
  const Json line_primitive = object({{"type", integer()},
                                      {"pose", pose_schema()},
                                      {"thickness", number()},
                                      {"scale_invariant", {{"type", "boolean"}}},
                                      {"points", array(vector3())},
                                      {"color", color()},
                                      {"colors", array(color())},
                                      {"indices", array(integer())}});
  const Json entity = object({{"timestamp", time_schema()},
                              {"frame_id", string_()},
                              {"id", string_()},
                              {"lifetime", time_schema()},
                              {"frame_locked", {{"type", "boolean"}}},
                              {"metadata", array(object({{"key", string_()}, {"value", string_()}}))},
                              {"lines", array(line_primitive)}},
                             {"timestamp", "frame_id", "id", "lines"});
  Json image = object({{"timestamp", time_schema()}, {"frame_id", string_()}, {"data", string_()}, {"format", string_()}});
  image["properties"]["data"]["contentEncoding"] = "base64";
  return {
      channel("/camera", "foxglove.CompressedImage", image),
      channel("/odom", "foxglove.PoseInFrame", object({{"timestamp", time_schema()}, {"frame_id", string_()}, {"pose", pose_schema()}})),
      channel("/plan/trajectory", "foxglove.PosesInFrame",
              object({{"timestamp", time_schema()}, {"frame_id", string_()}, {"poses", array(pose_schema())}})),
      channel("/plan/candidates", "foxglove.SceneUpdate",
              object({{"deletions", array(object({{"timestamp", time_schema()}, {"type", integer()}, {"id", string_()}}))},
                      {"entities", array(entity)}})),
      channel("/navigator/energy", "relnwm.GoalEnergy",
              object({{"timestamp", time_schema()}, {"energy", number()}})),
      channel("/navigator/state", "relnwm.NavigatorState",
              object({{"timestamp", time_schema()},
                      {"mode", string_()},
                      {"phase", string_()},
                      {"reason", string_()},
                      {"goal", string_()},
                      {"plans", integer()},
                      {"estop", {{"type", "boolean"}}},
                      {"driving", {{"type", "boolean"}}},
                      {"recording", {{"type", "boolean"}}},
                      {"link_ok", {{"type", "boolean"}}},
                      {"link_fault", string_()}})),
  };
}

std::uint64_t ns(double unix_s) { return static_cast<std::uint64_t>(std::llround(std::max(0.0, unix_s) * 1e9)); }

std::string base64(std::string_view in) {
  static constexpr char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((in.size() + 2) / 3 * 4);
  std::size_t i = 0;
  for (; i + 2 < in.size(); i += 3) {
    const std::uint32_t v = static_cast<std::uint8_t>(in[i]) << 16 | static_cast<std::uint8_t>(in[i + 1]) << 8 | static_cast<std::uint8_t>(in[i + 2]);
    for (int k = 3; k >= 0; --k) out.push_back(kAlphabet[(v >> (6 * k)) & 63]);
  }
  if (const std::size_t rest = in.size() - i; rest > 0) {
    std::uint32_t v = static_cast<std::uint8_t>(in[i]) << 16;
    if (rest == 2) v |= static_cast<std::uint8_t>(in[i + 1]) << 8;
    out.push_back(kAlphabet[(v >> 18) & 63]);
    out.push_back(kAlphabet[(v >> 12) & 63]);
    out.push_back(rest == 2 ? kAlphabet[(v >> 6) & 63] : '=');
    out.push_back('=');
  }
  return out;
}

std::shared_ptr<const http::StreamMessage> camera_message(std::shared_ptr<const CameraForms> frame, double unix_s) {
  return std::make_shared<const CameraImage>(std::move(frame), unix_s);
}

std::string odom_message(const engine::Pose2& p, double unix_s) {
  return http::dump_json({{"timestamp", stamp(unix_s)}, {"frame_id", "odom"}, {"pose", pose(p.x, p.y, p.theta)}});
}

std::string trajectory_message(const Json& plan, double unix_s) {
  Json poses = Json::array();
  for (const auto& p : plan.at("trajectory")) poses.push_back(pose(p[0].get<double>(), p[1].get<double>(), p[2].get<double>()));
  return http::dump_json({{"timestamp", stamp(unix_s)}, {"frame_id", "odom"}, {"poses", std::move(poses)}});
}

std::shared_ptr<const http::StreamMessage> candidates_message(const Json& plan, double unix_s) {
  const Json& o = plan.at("origin");
  const Json origin = position(o.at("x").get<double>(), o.at("y").get<double>());
  auto scene = [&](bool with_candidates) {
    Json lines = Json::array();
    if (with_candidates && plan.contains("candidates")) {
      double lo = 1e300, hi = -1e300;
      for (const auto& c : plan["candidates"]) {
        lo = std::min(lo, c["energy"].get<double>());
        hi = std::max(hi, c["energy"].get<double>());
      }
      for (const auto& c : plan["candidates"])
        lines.push_back(line(c["trajectory"], origin, 0.01, energy_color(c["energy"].get<double>(), lo, hi, 0.5)));
    }
    lines.push_back(line(plan.at("trajectory"), origin, 0.04, {{"r", 0.2}, {"g", 0.6}, {"b", 1.0}, {"a", 1.0}}));
    const Json t = stamp(unix_s);
    Json entity = {{"timestamp", t},
                   {"frame_id", "odom"},
                   {"id", "plan"},
                   {"lifetime", {{"sec", 0}, {"nsec", 0}}},  // until replaced
                   {"frame_locked", false},
                   {"metadata", Json::array({{{"key", "energy"}, {"value", std::to_string(plan.at("energy").get<double>())}}})},
                   {"lines", std::move(lines)}};
    return std::make_shared<const std::string>(
        http::dump_json({{"deletions", Json::array()}, {"entities", Json::array({std::move(entity)})}}));
  };
  return std::make_shared<const http::FixedForms>(std::vector<std::shared_ptr<const std::string>>{scene(true), scene(false)});
}

std::string energy_message(double energy, double unix_s) {
  return http::dump_json({{"timestamp", stamp(unix_s)}, {"energy", energy}});
}

std::string state_message(const Json& s, double unix_s) {
  auto text = [](const Json& v) { return v.is_string() ? v.get<std::string>() : std::string(); };
  const Json& link = s.at("link");
  return http::dump_json({{"timestamp", stamp(unix_s)},
                          {"mode", text(s.at("mode"))},
                          {"phase", text(s.value("phase", Json()))},
                          {"reason", text(s.value("reason", Json()))},
                          {"goal", s.contains("goal") && s["goal"].is_object() ? text(s["goal"].value("id", Json())) : ""},
                          {"plans", s.value("plans", 0)},
                          {"estop", s.value("estop", false)},
                          {"driving", s.contains("drive") && s["drive"].value("active", false)},
                          {"recording", s.contains("recording") && s["recording"].value("active", false)},
                          {"link_ok", link.value("ok", false)},
                          {"link_fault", text(link.value("fault", Json()))}});
}

}  // namespace relnwm::server::foxglove
