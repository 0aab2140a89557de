#include "robot/dds/dds_config.hpp"

#include "engine/core/error.hpp"

namespace relnwm::robot::dds {

void LocoConfig::validate() const {
  if (service.empty() || service.find('/') != std::string::npos)
    throw Error("loco.service: must be a plain name such as \"sport\" (got \"" + service + "\")");
  if (!(timeout_s > 0 && timeout_s <= 60)) throw Error("loco.timeout_s: must be in (0, 60]");
}

void ScanConfig::validate() const {
  if (topic.empty()) throw Error("dds.scan.topic: must not be empty");
  if (!(z_max > z_min)) throw Error("dds.scan.z_max: must be above z_min");
  if (beams < 8 || beams > 4096) throw Error("dds.scan.beams: must be in 8..4096");
  if (!(range_max > 0)) throw Error("dds.scan.range_max: must be > 0");
  if (max_bytes < 1) throw Error("dds.scan.max_bytes: must be >= 1");
}

void DdsLinkConfig::validate() const {
  if (odometry.topic.empty()) throw Error("dds.odometry.topic: must not be empty");
  if (!(odometry.timeout_s > 0)) throw Error("dds.odometry.timeout_s: must be > 0");
  if (camera.source == CameraKind::dds && camera.topic.empty()) throw Error("dds.camera.topic: must not be empty");
  if (camera.max_bytes < 1024) throw Error("dds.camera.max_bytes: must be >= 1024");
  if (camera.max_pixels < 1) throw Error("dds.camera.max_pixels: must be >= 1");
  if (camera.max_side < 16 || camera.max_side > 65500) throw Error("dds.camera.max_side: must be in [16, 65500] (JPEG's limit)");
  if (!(camera.timeout_s > 0)) throw Error("dds.camera.timeout_s: must be > 0");
  if (camera.source == CameraKind::opencv) camera.opencv.validate();
  if (!loco_velocity && !ros.enabled)
    throw Error("dds: no motion sink: enable loco_velocity (the G1 loco API) and/or ros.enabled (/way_point)");
  loco.validate();
  follower.validate();
  scan.validate();
  safety.validate();
  if (!(control_hz >= 10 && control_hz <= 200)) throw Error("dds.control_hz: must be in [10, 200]");
  if (!(command_duration_s >= 1.5 / control_hz && command_duration_s <= 2.0))
    throw Error("dds.command_duration_s: must cover at least 1.5 control periods and be at most 2 s");
  if (!(waypoint_timeout_s > 0)) throw Error("dds.waypoint_timeout_s: must be > 0");
  if (!(odometry_jump_m > 0)) throw Error("dds.odometry_jump_m: must be > 0");
  if (ros.enabled) {
    if (ros.waypoint_topic.empty() || ros.path_topic.empty()) throw Error("dds.ros: topics must not be empty");
    if (!(ros.rate_hz > 0 && ros.rate_hz <= 100)) throw Error("dds.ros.rate_hz: must be in (0, 100]");
    if (!(ros.advance_radius_m > 0)) throw Error("dds.ros.advance_radius_m: must be > 0");
  }
}

void SimPeerConfig::validate() const {
  if (!(odometry_hz >= 50 && odometry_hz <= 1000)) throw Error("sim_peer.odometry_hz: must be in [50, 1000]");
  if (jpeg_quality < 1 || jpeg_quality > 100) throw Error("sim_peer.jpeg_quality: must be in 1..100");
  if (initial_fsm < 0) throw Error("sim_peer.initial_fsm: must be >= 0");
  if (!(scan_hz >= 0 && scan_hz <= 50)) throw Error("sim_peer.scan_hz: must be in [0, 50]");
  if (scan_hz > 0 && scan_topic.empty()) throw Error("sim_peer.scan_topic: must not be empty");
}

}  // namespace relnwm::robot::dds
