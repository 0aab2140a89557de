// What the /foxglove endpoint publishes (docs/api.md, "Foxglove"): the channels, their JSON
// Schemas, and the messages made from the server's camera frames, poses, plans and state. The
// protocol itself (serverInfo, advertise, subscribe, framing) is the HTTP server's
// (server/http/server.cpp); this file knows the robot. Everything is in the odometry frame
// "odom" (so the 3D panel needs no transforms); times are Unix time.
#pragma once

#include <cstdint>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "engine/se2.hpp"
#include "server/http/server.hpp"
#include "server/stream_forms.hpp"

namespace relnwm::server::foxglove {

/// Channel ids (the order of channels()).
enum Topic : int { camera = 1, odom, trajectory, candidates, energy, state };

/// The advertised channels: /camera (foxglove.CompressedImage), /odom (foxglove.PoseInFrame),
/// /plan/trajectory (foxglove.PosesInFrame), /plan/candidates (foxglove.SceneUpdate),
/// /navigator/energy (relnwm.GoalEnergy), /navigator/state (relnwm.NavigatorState).
std::vector<http::FoxgloveChannel> channels();

/// Nanoseconds since the Unix epoch of `unix_s`.
std::uint64_t ns(double unix_s);
std::string base64(std::string_view bytes);

/// A camera frame as CompressedImage, in the frame's forms (each made from that form's JPEG).
std::shared_ptr<const http::StreamMessage> camera_message(std::shared_ptr<const CameraForms> frame, double unix_s);
std::string odom_message(const engine::Pose2& pose, double unix_s);
/// From a plan message (docs/api.md, odometry frame): its trajectory; its candidates and chosen
/// trajectory as lines coloured by energy (green low, red high; smaller forms: the chosen one only).
std::string trajectory_message(const nlohmann::json& plan, double unix_s);
std::shared_ptr<const http::StreamMessage> candidates_message(const nlohmann::json& plan, double unix_s);
std::string energy_message(double energy, double unix_s);
/// From the state object (docs/api.md): the navigator's mode, phase, reason, goal, plans, e-stop,
/// driving, recording and the link's health.
std::string state_message(const nlohmann::json& state, double unix_s);

}  // namespace relnwm::server::foxglove
