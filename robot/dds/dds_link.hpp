// The robot link over Cyclone DDS (runtime modes g1 and sim-dds, ARCHITECTURE.md): odometry from
// the G1's rt/odommodestate (or a ROS 2 nav_msgs/Odometry), the camera from a DDS
// sensor_msgs/CompressedImage (or OpenCV), and one or both motion sinks: the waypoint follower into
// the loco API's SetVelocity at 20 Hz, and ROS 2 /way_point + path for a local planner (the CMU FALCO
// pattern, dds-interop.md §4). Its own watchdogs stop the robot without waiting for the navigator.
//
//   DdsLink link(config, epoch);     // joins the domain; nothing moves yet
//   link.start();  link.prepare_motion();  link.follow(waypoints);  link.halt();  link.stop();
#pragma once

#include <atomic>
#include <chrono>
#include <future>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "robot/camera_source.hpp"
#include "robot/dds/dds_config.hpp"
#include "robot/dds/dds.hpp"
#include "robot/dds/loco_client.hpp"
#include "robot/dds/ros_topics.hpp"
#include "robot/robot_link.hpp"
#include "robot/waypoint_follower.hpp"
#include "sensor_msgs.h"

namespace relnwm::robot::dds {

class DdsLink final : public RobotLink {
 public:
  /// Joins the domain and creates every endpoint; throws relnwm::Error naming what failed.
  DdsLink(DdsLinkConfig config, std::chrono::steady_clock::time_point epoch);
  ~DdsLink() override;

  void start() override;
  void stop() override;
  std::shared_ptr<const StampedFrame> latest_frame() const override;
  std::optional<std::pair<engine::Pose2, double>> latest_pose() const override;
  std::shared_ptr<const Scan> latest_scan() const override;
  void follow(std::vector<Waypoint> waypoints) override;
  void halt() override;
  void drive(const Velocity& v, double hold_s) override;
  void estop() override;
  void release_estop() override;
  void prepare_motion() override;
  std::string fault() const override;
  nlohmann::json describe() const override;

 private:
  void control_loop();
  std::string sensor_fault() const;  // stale odometry or camera, no loco server: "" when fresh
  std::string loco_fault() const;    // a loco failure since the last success and the last prepare_motion
  /// `stamp`: the sample's own time (s; 0 when the publisher leaves it unset). A sample whose stamp
  /// repeats the last one's is not new odometry (a frozen odometer that keeps publishing).
  void on_pose(const engine::Pose2& pose, double stamp);
  std::string odometry_stale(double now) const;  // under mu_; "" while fresh
  void write_waypoint(double x, double y);  // /way_point now, in the configured frame
  void on_image(const sensor_msgs_msg_dds__CompressedImage_& m);
  void on_cloud(const sensor_msgs_msg_dds__PointCloud2_& m);
  void send_stop(const char* why);   // under motion_mu_
  void publish_path(const std::vector<Waypoint>& w);
  void publish_stop(int value);      // ROS /stop
  void hold_position();              // ROS: the waypoint becomes where the robot is, sent now

  DdsLinkConfig config_;
  SafetyFilter safety_{config_.safety};
  std::chrono::steady_clock::time_point epoch_;
  std::unique_ptr<Participant> participant_;  // outlives every endpoint below

  mutable std::mutex mu_;  // guards the sensor values, faults and counters below
  std::shared_ptr<const StampedFrame> frame_;
  std::optional<std::pair<engine::Pose2, double>> pose_;
  std::string image_error_, jump_;  // jump_: an odometry jump the control loop has not acted on
  std::chrono::steady_clock::time_point loco_cleared_at_{};  // loco failures before this are forgiven
  std::string motion_fault_;  // why the link itself stopped the robot (until prepare_motion)
  long long frames_ = 0, images_dropped_ = 0, odometry_samples_ = 0;
  std::shared_ptr<const Scan> scan_;  // from the newest cloud (dds.scan)
  long long clouds_read_ = 0, clouds_dropped_ = 0;
  std::string cloud_error_;
  long long odometry_repeats_ = 0;  // samples dropped since the last new one: their stamp did not advance
  double odometry_stamp_ = 0;       // the last accepted sample's own stamp
  long long velocity_commands_ = 0, stop_commands_ = 0;

  std::mutex motion_mu_;  // orders every motion command: a stop is never overtaken by a velocity
  WaypointFollower follower_;
  WaypointSequencer sequencer_;
  bool moving_ = false;    // velocities were sent since the last stop
  bool holding_ = false;   // ROS: the waypoint is the robot's own position (after a stop)
  bool estopped_ = false;  // follow() is ignored from an e-stop until release_estop(); prepare_motion() refuses
  double last_follow_ = 0;

  std::atomic<bool> running_{false};
  std::thread control_;

  // Endpoints last: destroyed first, so no callback runs into the state above once it is gone.
  std::unique_ptr<LocoClient> loco_;
  std::unique_ptr<Writer<geometry_msgs_msg_dds__PointStamped_>> waypoint_writer_;
  std::unique_ptr<Writer<nav_msgs_msg_dds__Path_>> path_writer_;
  std::unique_ptr<Writer<std_msgs_msg_dds__Int8_>> stop_writer_;
  std::unique_ptr<CameraSource> camera_;
  std::unique_ptr<SubscriptionBase> odometry_, images_, clouds_;
};

}  // namespace relnwm::robot::dds
