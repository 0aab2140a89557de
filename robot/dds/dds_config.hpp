// The DDS robot link's configuration (the "dds" section of a serve config, docs/robot.md): plain
// structs without Cyclone's headers, so that every build can read and check a config file, with or
// without RELNWM_WITH_DDS.
#pragma once

#include <array>
#include <string>
#include <string_view>
#include <utility>

#include "robot/camera_source.hpp"
#include "robot/safety_filter.hpp"
#include "robot/waypoint_follower.hpp"

namespace relnwm::robot::dds {

struct LocoConfig {
  std::string service = "sport";  // "loco" on G1 firmware before 1.4.0
  double timeout_s = 1.0;         // a call without a reply in this long fails (3104)
  template <class V>
  void visit(V& v) {
    v("service", service, "loco service name: rt/api/<service>/request (\"sport\"; \"loco\" before G1 firmware 1.4.0)");
    v("timeout_s", timeout_s, "a loco call without a reply in this long fails (s)");
  }
  void validate() const;
};

enum class OdometryKind { sport_state, ros_odometry };
constexpr std::array<std::pair<OdometryKind, std::string_view>, 2> enum_table(OdometryKind) {
  return {{{OdometryKind::sport_state, "sport_state"}, {OdometryKind::ros_odometry, "ros_odometry"}}};
}
enum class CameraKind { dds, opencv };
constexpr std::array<std::pair<CameraKind, std::string_view>, 2> enum_table(CameraKind) {
  return {{{CameraKind::dds, "dds"}, {CameraKind::opencv, "opencv"}}};
}

struct OdometryConfig {
  OdometryKind source = OdometryKind::sport_state;
  std::string topic = "rt/odommodestate";
  double timeout_s = 0.5;
  bool check_stamp = true;
  template <class V>
  void visit(V& v) {
    v("source", source, "sport_state (unitree_go SportModeState_, the G1) | ros_odometry (nav_msgs/Odometry)");
    v("topic", topic, "DDS topic (rt/odommodestate, rt/lf/odommodestate, or rt/<ROS topic>)");
    v("timeout_s", timeout_s, "odometry older than this stops the robot (s)");
    v("check_stamp", check_stamp,
      "a sample whose own stamp (SportModeState stamp, Odometry header) repeats the last one's is not new odometry: "
      "a frozen odometer that keeps publishing stops the robot like a silent one (unset stamps, 0, are not checked)");
  }
};

struct CameraConfig {
  CameraKind source = CameraKind::dds;
  std::string topic = "rt/camera/image_raw/compressed";  // source dds
  int max_bytes = 8 << 20;                               // a larger image sample is dropped
  std::int64_t max_pixels = 16'777'216;                  // ... and one whose header claims more pixels
  int max_side = 8192;                                   // ... or a longer side (the streams re-encode it as JPEG)
  double timeout_s = 1.0;
  CameraSourceConfig opencv;                             // source opencv
  template <class V>
  void visit(V& v) {
    v("source", source, "dds (sensor_msgs/CompressedImage) | opencv (V4L2 device, file, RTSP, GStreamer)");
    v("topic", topic, "DDS topic of the CompressedImage (source dds)");
    v("max_bytes", max_bytes, "image samples larger than this are dropped (bytes)");
    v("max_pixels", max_pixels, "image samples whose header claims more pixels are dropped before decoding");
    v("max_side", max_side, "image samples with a longer side are dropped before decoding (pixels)");
    v("timeout_s", timeout_s, "a camera frame older than this stops the robot (s)");
    v("opencv", opencv, "the OpenCV capture (source opencv)");
  }
};

struct RosOutputConfig {
  bool enabled = false;
  std::string waypoint_topic = "rt/way_point";   // ROS /way_point
  std::string path_topic = "rt/relnwm/path";     // ROS /relnwm/path (the local planner's own is /path)
  std::string stop_topic = "rt/stop";            // ROS /stop (std_msgs/Int8): the CMU pathFollower's safety stop
  std::string frame_id = "map";
  double rate_hz = 5;
  double advance_radius_m = 0.5;
  template <class V>
  void visit(V& v) {
    v("enabled", enabled, "publish /way_point (geometry_msgs/PointStamped) and the plan (nav_msgs/Path) for a local planner");
    v("waypoint_topic", waypoint_topic, "DDS topic of the waypoint (rt/way_point = ROS /way_point)");
    v("path_topic", path_topic, "DDS topic of the planned path (rt/relnwm/path = ROS /relnwm/path)");
    v("stop_topic", stop_topic, "DDS topic of the safety stop (std_msgs/Int8: 1 on every stop, 0 when motion is prepared; empty: none)");
    v("frame_id", frame_id, "frame of both (the local planner's odometry frame)");
    v("rate_hz", rate_hz, "the waypoint is re-sent at this rate (Hz)");
    v("advance_radius_m", advance_radius_m, "the next waypoint once the robot is this close to the current one (m)");
  }
};

/// The range scan from a LiDAR point cloud (sensor_msgs/PointCloud2): the points between z_min and
/// z_max reduced to `beams` ranges around the robot (robot::Scan), for the safety filter and the
/// navigator's memory (docs/design/safety-filter.md).
struct ScanConfig {
  bool enabled = false;
  std::string topic = "rt/registered_scan";  // ROS /registered_scan: the CMU stack's registered cloud
  bool registered = true;   // points in the odometry frame (moved into the robot's by its pose); false: in the robot's
  double z_min = 0.1, z_max = 1.6;  // the band kept: above the floor, below the ceiling (m, the cloud's z)
  int beams = 180;
  double range_max = 8.0;
  int max_bytes = 16 << 20;  // a larger cloud sample is dropped
  template <class V>
  void visit(V& v) {
    v("enabled", enabled, "read a point cloud into a range scan (the safety filter on the loco path, the navigator's memory)");
    v("topic", topic, "DDS topic of the sensor_msgs/PointCloud2 (rt/registered_scan = ROS /registered_scan)");
    v("registered", registered,
      "points are in the odometry frame (as /registered_scan): moved into the robot's frame by the odometry pose; false: "
      "already in the robot's frame (x forward, y left)");
    v("z_min", z_min, "points below this height are the floor (m, the cloud's z)");
    v("z_max", z_max, "points above this height are not obstacles to the robot (m)");
    v("beams", beams, "ranges around the robot (360 degrees)");
    v("range_max", range_max, "points farther than this are ignored (m)");
    v("max_bytes", max_bytes, "cloud samples larger than this are dropped (bytes)");
  }
  void validate() const;
};

struct DdsLinkConfig {
  int domain_id = 0;
  std::string cyclone_config;  // a Cyclone XML file; empty: CYCLONEDDS_URI or Cyclone's defaults
  OdometryConfig odometry;
  CameraConfig camera;
  bool loco_velocity = true;   // sink: the follower into SetVelocity
  LocoConfig loco;
  FollowerConfig follower;
  double control_hz = 20;
  double command_duration_s = 0.3;  // each SetVelocity's duration: the robot stops by itself if we die
  double waypoint_timeout_s = 3.0;  // driving without new waypoints this long stops the robot
  double odometry_jump_m = 0.5;     // a pose this far from the previous one (an odometer reset) stops it
  bool start_walking = true;   // prepare_motion: from lock-stand (FSM 4) into walk (500) by Start()
  bool damp_on_estop = false;  // the e-stop also sends Damp (FSM 1): the G1 goes limp
  RosOutputConfig ros;
  ScanConfig scan;
  SafetyConfig safety{.latency_s = 0.25};  // on the loco path when a scan is read (SetVelocity's pipeline: ~0.25 s)
  template <class V>
  void visit(V& v) {
    v("domain_id", domain_id, "DDS domain (the G1's is 0)");
    v("cyclone_config", cyclone_config, "Cyclone DDS XML file (relative to this file's folder); empty: CYCLONEDDS_URI");
    v("odometry", odometry, "where the pose comes from");
    v("camera", camera, "where the camera frames come from");
    v("loco_velocity", loco_velocity, "drive the G1 loco API (SetVelocity) with the waypoint follower");
    v("loco", loco, "the G1 loco API client");
    v("follower", follower, "the waypoint follower (pure pursuit) and the velocity limits");
    v("control_hz", control_hz, "follower rate: SetVelocity commands per second (>= 10)");
    v("command_duration_s", command_duration_s, "duration of each SetVelocity: the robot stops by itself this long after the last (s)");
    v("waypoint_timeout_s", waypoint_timeout_s, "while driving, no new waypoints for this long stops the robot (s)");
    v("odometry_jump_m", odometry_jump_m, "a pose this far from the previous sample (an odometer reset, a restarted robot) stops the robot (m)");
    v("start_walking", start_walking, "before navigating, Start() (FSM 500) a G1 that stands in lock-stand (FSM 4)");
    v("damp_on_estop", damp_on_estop, "the e-stop also sends Damp (FSM 1)");
    v("ros", ros, "ROS 2-compatible outputs for a local planner");
    v("scan", scan, "a LiDAR point cloud read as a range scan (off: no scan)");
    v("safety", safety,
      "the range-scan safety filter on the loco path (SetVelocity), used with scan.enabled; a local planner taking "
      "/way_point does its own avoidance");
  }
  void validate() const;
};

/// What `relnwm sim serve-dds` adds to the simulator section: how it plays the G1 on DDS.
struct SimPeerConfig {
  double odometry_hz = 100;  // rt/odommodestate rate (the G1: 500 Hz, its lf topic 20 Hz)
  int jpeg_quality = 90;     // the camera's CompressedImage
  int initial_fsm = 4;       // the FSM the simulated G1 starts in (4: lock standing; 500: walking)
  double scan_hz = 10;       // its range scan as a registered point cloud (0: none)
  std::string scan_topic = "rt/registered_scan";
  template <class V>
  void visit(V& v) {
    v("odometry_hz", odometry_hz, "odometry samples per second on the odometry topic (>= 50)");
    v("scan_hz", scan_hz,
      "the simulator's range scan as a sensor_msgs/PointCloud2 registered in the odometry frame, clouds per second (0: "
      "none), as the G1's MID-360 through the CMU stack's /registered_scan");
    v("scan_topic", scan_topic, "DDS topic of that cloud");
    v("jpeg_quality", jpeg_quality, "JPEG quality of the camera topic (1-100)");
    v("initial_fsm", initial_fsm, "FSM id the simulated G1 starts in (4 lock standing, 500 walk, 1 damping)");
  }
  void validate() const;
};

}  // namespace relnwm::robot::dds
