#include "robot/dds/dds_link.hpp"

#include <cmath>
#include <sstream>

#include "engine/core/config.hpp"
#include "engine/core/fault_barrier.hpp"
#include "engine/core/log.hpp"
#include "robot/image_probe.hpp"
#include "robot/image_io.hpp"

namespace relnwm::robot::dds {

using Clock = std::chrono::steady_clock;

namespace {

std::string fixed(double v, int digits = 2) {
  std::ostringstream s;
  s.setf(std::ios::fixed);
  s.precision(digits);
  s << v;
  return s.str();
}

bool walking(int fsm_id) { return fsm_id == fsm::walk || fsm_id == fsm::walk_waist || fsm_id == fsm::run; }

std::string fsm_name(int id) {
  switch (id) {
    case fsm::zero_torque: return "zero torque";
    case fsm::damp: return "damping";
    case fsm::squat: return "squat";
    case fsm::sit: return "sit";
    case fsm::lock_stand: return "lock standing";
    case fsm::walk: return "walk";
    case fsm::walk_waist: return "walk (3-DoF waist)";
    case fsm::run: return "run";
    case 702: return "lie down / stand up";
    case 706: return "squat / stand";
    default: return "unknown";
  }
}

}  // namespace

DdsLink::DdsLink(DdsLinkConfig config, Clock::time_point epoch)
    : config_((config.validate(), std::move(config))),
      epoch_(epoch),
      follower_(config_.follower),
      sequencer_(config_.ros.advance_radius_m) {
  DomainConfig dc{.domain_id = config_.domain_id, .config_xml = {}};
  if (!config_.cyclone_config.empty()) dc.config_xml = read_cyclone_config(config_.cyclone_config);
  participant_ = std::make_unique<Participant>(dc);
  auto& p = *participant_;
  const Qos sensor{.reliable = false, .depth = 1};  // matches a reliable or a best-effort publisher
  if (config_.odometry.source == OdometryKind::sport_state) {
    odometry_ = std::make_unique<Subscription<unitree_go_msg_dds__SportModeState_>>(
        p, unitree_go_msg_dds__SportModeState__desc, config_.odometry.topic, sensor,
        [this](const unitree_go_msg_dds__SportModeState_& s) {
          on_pose(pose_from_sport_state(s), s.stamp.sec + 1e-9 * s.stamp.nanosec);
        });
  } else {
    odometry_ = std::make_unique<Subscription<nav_msgs_msg_dds__Odometry_>>(
        p, nav_msgs_msg_dds__Odometry__desc, config_.odometry.topic, sensor,
        [this](const nav_msgs_msg_dds__Odometry_& o) {
          on_pose(pose_from_odometry(o), o.header.stamp.sec + 1e-9 * o.header.stamp.nanosec);
        });
  }
  if (config_.camera.source == CameraKind::dds) {
    images_ = std::make_unique<Subscription<sensor_msgs_msg_dds__CompressedImage_>>(
        p, sensor_msgs_msg_dds__CompressedImage__desc, config_.camera.topic, sensor,
        [this](const sensor_msgs_msg_dds__CompressedImage_& m) { on_image(m); });
  } else {
    camera_ = std::make_unique<CameraSource>(config_.camera.opencv, epoch_);
  }
  if (config_.scan.enabled)
    clouds_ = std::make_unique<Subscription<sensor_msgs_msg_dds__PointCloud2_>>(
        p, sensor_msgs_msg_dds__PointCloud2__desc, config_.scan.topic, sensor,
        [this](const sensor_msgs_msg_dds__PointCloud2_& m) { on_cloud(m); });
  if (config_.loco_velocity) loco_ = std::make_unique<LocoClient>(p, config_.loco);
  if (config_.ros.enabled) {
    const Qos ros{.reliable = true, .depth = 5};  // the CMU stack subscribes reliable, depth 5
    waypoint_writer_ = std::make_unique<Writer<geometry_msgs_msg_dds__PointStamped_>>(
        p, geometry_msgs_msg_dds__PointStamped__desc, config_.ros.waypoint_topic, ros);
    path_writer_ = std::make_unique<Writer<nav_msgs_msg_dds__Path_>>(p, nav_msgs_msg_dds__Path__desc,
                                                                    config_.ros.path_topic, ros);
    if (!config_.ros.stop_topic.empty())
      stop_writer_ = std::make_unique<Writer<std_msgs_msg_dds__Int8_>>(p, std_msgs_msg_dds__Int8__desc,
                                                                      config_.ros.stop_topic, ros);
  }
}

DdsLink::~DdsLink() { stop(); }

void DdsLink::start() {
  if (running_.exchange(true)) return;
  if (camera_) camera_->start();
  control_ = std::thread([this] { control_loop(); });
}

void DdsLink::stop() {
  if (!running_.exchange(false)) return;
  if (control_.joinable()) control_.join();
  {
    std::lock_guard lock(motion_mu_);
    follower_.clear();
    bool drove = false;
    {
      std::lock_guard l(mu_);
      drove = velocity_commands_ > 0;
    }
    if (loco_ && drove && loco_->requests_matched()) {  // the last word to the robot: stand still, and hear it was taken
      try {
        const LocoReply r = loco_->call_async(loco_api::set_velocity, LocoClient::velocity_parameter(0, 0, 0, 1.0)).get();
        log::Line(log::Level::info, "dds_stop_move").kv("code", r.code);
      } catch (const std::exception& e) {
        log::Line(log::Level::warn, "dds_stop_move_failed").kv("error", e.what());
      }
      moving_ = false;
    }
    if (config_.ros.enabled && !sequencer_.waypoints().empty()) {  // a local planner holds where the robot is
      hold_position();
      publish_stop(1);
    }
  }
  if (camera_) camera_->stop();
}

std::shared_ptr<const StampedFrame> DdsLink::latest_frame() const {
  if (camera_) return camera_->latest();
  std::lock_guard lock(mu_);
  return frame_;
}

std::optional<std::pair<engine::Pose2, double>> DdsLink::latest_pose() const {
  std::lock_guard lock(mu_);
  return pose_;
}

std::shared_ptr<const Scan> DdsLink::latest_scan() const {
  std::lock_guard lock(mu_);
  return scan_;
}

// A cloud into a range scan at the newest pose (a registered cloud is in the odometry frame); a
// malformed or oversized one is dropped and said once (the link goes on; a stale scan stops the
// filtered translation).
void DdsLink::on_cloud(const sensor_msgs_msg_dds__PointCloud2_& m) {
  const double now = seconds_since(epoch_);
  std::string why;
  std::shared_ptr<Scan> s;
  try {
    if (m.data._length > static_cast<std::uint32_t>(config_.scan.max_bytes))
      throw Error("a cloud of " + std::to_string(m.data._length) + " bytes exceeds scan.max_bytes (" +
                  std::to_string(config_.scan.max_bytes) + ")");
    const auto pose = latest_pose();
    if (config_.scan.registered && !pose) throw Error("a registered cloud before any odometry");
    s = std::make_shared<Scan>(scan_from_cloud(m, pose ? pose->first : engine::Pose2{}, config_.scan));
    s->stamp = now;
  } catch (const Error& e) {
    why = e.what();
  }
  std::lock_guard lock(mu_);
  if (!why.empty()) {
    ++clouds_dropped_;
    if (cloud_error_ != why) log::Line(log::Level::warn, "dds_cloud_dropped").kv("topic", config_.scan.topic).kv("error", why);
    cloud_error_ = why;
    return;
  }
  ++clouds_read_;
  cloud_error_.clear();
  scan_ = std::move(s);
}

void DdsLink::on_pose(const engine::Pose2& pose, double stamp) {
  std::lock_guard lock(mu_);
  if (config_.odometry.check_stamp && stamp != 0 && pose_ && stamp == odometry_stamp_) {  // the same sample again
    ++odometry_repeats_;
    return;
  }
  odometry_stamp_ = stamp;
  odometry_repeats_ = 0;
  if (pose_) {
    const double d = std::hypot(pose.x - pose_->first.x, pose.y - pose_->first.y);
    if (d > config_.odometry_jump_m)
      jump_ = "odometry jumped " + fixed(d) + " m on " + config_.odometry.topic + " (an odometer reset or a restarted robot?)";
  }
  pose_ = {pose, seconds_since(epoch_)};
  ++odometry_samples_;
}

void DdsLink::on_image(const sensor_msgs_msg_dds__CompressedImage_& m) {
  const std::size_t n = m.data._length;
  auto drop = [&](const std::string& why) {
    std::lock_guard lock(mu_);
    ++images_dropped_;
    if (image_error_ != why) log::Line(log::Level::warn, "dds_image_dropped").kv("topic", config_.camera.topic).kv("error", why);
    image_error_ = why;
  };
  if (n > static_cast<std::size_t>(config_.camera.max_bytes))
    return drop("an image of " + std::to_string(n) + " bytes exceeds camera.max_bytes (" +
                std::to_string(config_.camera.max_bytes) + ")");
  if (n == 0 || m.data._buffer == nullptr) return drop("an empty image");
  auto f = std::make_shared<StampedFrame>();
  try {
    // the size from the header before anything is decoded: a small file can claim a gigapixel
    const ImageHeader h = probe_image({m.data._buffer, n}, config_.camera.topic);
    if (static_cast<std::int64_t>(h.width) * h.height > config_.camera.max_pixels ||
        std::max(h.width, h.height) > config_.camera.max_side)
      return drop("a " + std::to_string(h.width) + "x" + std::to_string(h.height) + " " + h.format +
                  " image exceeds camera.max_pixels (" + std::to_string(config_.camera.max_pixels) + ") or camera.max_side (" +
                  std::to_string(config_.camera.max_side) + ")");
    f->image = decode_image({m.data._buffer, n}, config_.camera.topic);
  } catch (const Error& e) {
    return drop(e.what());
  }
  f->rgb8 = to_rgb8(f->image);
  f->stamp = seconds_since(epoch_);
  std::lock_guard lock(mu_);
  frame_ = std::move(f);
  image_error_.clear();
  ++frames_;
}

void DdsLink::follow(std::vector<Waypoint> waypoints) {
  std::lock_guard lock(motion_mu_);
  if (estopped_) return;  // latched until release_estop: a plan that finishes after an e-stop moves nothing
  if (config_.ros.enabled) {
    publish_path(waypoints);
    sequencer_.set(waypoints);
    holding_ = false;
  }
  if (loco_) follower_.set_path(std::move(waypoints));
  last_follow_ = seconds_since(epoch_);
}

void DdsLink::drive(const Velocity& v, double hold_s) {
  if (!loco_)
    throw Error("driving by hand needs the loco API sink (dds.loco_velocity): with only a local planner's /way_point "
                "there is no velocity to command");
  std::lock_guard lock(motion_mu_);
  if (estopped_) return;  // latched until release_estop
  if (config_.ros.enabled && !holding_) hold_position();  // a local planner is told to hold, not to go on
  const double now = seconds_since(epoch_);
  follower_.set_velocity(v, now + hold_s);
  last_follow_ = now;  // the link's "no new waypoints" watchdog: a renewal counts
  if (!follower_.driving()) send_stop("drive stopped");
}

void DdsLink::send_stop(const char* why) {
  follower_.clear();
  follower_.reset_velocity();
  if (loco_) {
    try {
      loco_->call_async(loco_api::set_velocity, LocoClient::velocity_parameter(0, 0, 0, 1.0));  // its outcome: loco_fault()
    } catch (const Error& e) {
      log::Line(log::Level::warn, "dds_stop_move_failed").kv("error", e.what());
    }
    std::lock_guard lock(mu_);
    ++stop_commands_;
  }
  moving_ = false;
  if (config_.ros.enabled) {
    hold_position();
    publish_stop(1);
  }
  log::Line(log::Level::info, "dds_stop").kv("why", why);
}

void DdsLink::halt() {
  std::lock_guard lock(motion_mu_);
  const bool active = follower_.active() || moving_ || (config_.ros.enabled && !holding_ && !sequencer_.waypoints().empty());
  if (active) send_stop("halt");
}

void DdsLink::estop() {
  std::lock_guard lock(motion_mu_);
  estopped_ = true;
  send_stop("e-stop");
  if (loco_ && config_.damp_on_estop) {
    try {
      loco_->call_async(loco_api::set_fsm_id, nlohmann::json{{"data", fsm::damp}}.dump());
    } catch (const Error& e) {
      log::Line(log::Level::warn, "dds_damp_failed").kv("error", e.what());
    }
  }
}

void DdsLink::release_estop() {
  std::lock_guard lock(motion_mu_);
  estopped_ = false;
}

void DdsLink::prepare_motion() {
  {
    // a start never lifts the e-stop: one that races an e-stop (checked before it, preparing while it
    // lands) would otherwise clear the latch the e-stop just set
    std::lock_guard motion(motion_mu_);
    if (estopped_) throw Error("the e-stop is latched at the robot link (release it first)");
  }
  if (loco_ && !loco_->connected())
    throw Error("loco: no G1 loco server on rt/api/" + config_.loco.service + "/request (3102: is the robot on this " +
                "network and domain " + std::to_string(config_.domain_id) + "? firmware before 1.4.0 answers on \"loco\")");
  if (const std::string f = sensor_fault(); !f.empty()) throw Error(f);
  {  // what failed before is the operator's to judge: a start clears it (not the e-stop's latch)
    std::lock_guard motion(motion_mu_);
    std::lock_guard lock(mu_);
    motion_fault_.clear();
    jump_.clear();
    loco_cleared_at_ = Clock::now();
  }
  if (config_.ros.enabled) publish_stop(0);
  if (!loco_) return;
  int id = loco_->fsm_id();
  if (walking(id)) return;
  if (id == fsm::lock_stand && config_.start_walking) {
    loco_->start();
    const auto deadline = Clock::now() + std::chrono::seconds(3);
    while (!walking(id = loco_->fsm_id()) && Clock::now() < deadline) std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (walking(id)) return;
  }
  throw Error("the G1 is in FSM " + std::to_string(id) + " (" + fsm_name(id) + "); it walks only in FSM 500, 501 or 801" +
              (id == fsm::lock_stand ? ": set dds.start_walking, or start the walk mode with the remote"
                                     : ": stand it up and start the walk mode with the remote"));
}

void DdsLink::publish_path(const std::vector<Waypoint>& w) {
  nav_msgs_msg_dds__Path_ path{};
  path.header.stamp = ros_time_now();
  path.header.frame_id = const_cast<char*>(config_.ros.frame_id.c_str());
  std::vector<geometry_msgs_msg_dds__PoseStamped_> poses(w.size());
  for (std::size_t i = 0; i < w.size(); ++i) {
    poses[i].header.stamp = path.header.stamp;
    poses[i].header.frame_id = path.header.frame_id;
    poses[i].pose.position = {w[i].pose.x, w[i].pose.y, 0.0};
    poses[i].pose.orientation = yaw_quaternion(w[i].pose.theta);
  }
  path.poses._length = path.poses._maximum = static_cast<std::uint32_t>(poses.size());
  path.poses._buffer = poses.data();
  path.poses._release = false;
  try {
    path_writer_->write(path);
  } catch (const Error& e) {
    log::Line(log::Level::warn, "dds_path_write_failed").kv("error", e.what());
  }
}

void DdsLink::publish_stop(int value) {
  if (!stop_writer_) return;
  std_msgs_msg_dds__Int8_ m{static_cast<std::int8_t>(value)};
  try {
    stop_writer_->write(m);
  } catch (const Error& e) {
    log::Line(log::Level::warn, "dds_stop_write_failed").kv("error", e.what());
  }
}

void DdsLink::hold_position() {
  const auto p = latest_pose();
  if (!p) return sequencer_.clear();
  sequencer_.set({Waypoint{seconds_since(epoch_), p->first}});
  holding_ = true;
  write_waypoint(p->first.x, p->first.y);  // now, not at the next 5 Hz tick (nor never, from stop())
}

void DdsLink::write_waypoint(double x, double y) {
  geometry_msgs_msg_dds__PointStamped_ m{};
  m.header.stamp = ros_time_now();
  m.header.frame_id = const_cast<char*>(config_.ros.frame_id.c_str());
  m.point = {x, y, 0.0};
  try {
    waypoint_writer_->write(m);
  } catch (const Error& e) {
    log::Line(log::Level::warn, "dds_waypoint_write_failed").kv("error", e.what());
  }
}

std::string DdsLink::sensor_fault() const {
  const double now = seconds_since(epoch_);
  std::lock_guard lock(mu_);
  if (!pose_) return "odometry: nothing received on " + config_.odometry.topic;
  if (std::string f = odometry_stale(now); !f.empty()) return f;
  const std::string camera = camera_ ? "camera " + config_.camera.opencv.uri : "camera on " + config_.camera.topic;
  const auto frame = camera_ ? camera_->latest() : frame_;
  if (!frame) {
    const std::string why = camera_ ? camera_->error() : image_error_;
    return camera + ": no frame yet" + (why.empty() ? "" : " (" + why + ")");
  }
  if (now - frame->stamp > config_.camera.timeout_s) {
    const std::string why = camera_ ? camera_->error() : image_error_;
    return camera + ": no frame for " + fixed(now - frame->stamp) + " s" + (why.empty() ? "" : " (" + why + ")");
  }
  if (loco_ && !loco_->connected())
    return "loco: no G1 loco server on rt/api/" + config_.loco.service + "/request (3102)";
  return {};
}

std::string DdsLink::loco_fault() const {
  if (!loco_) return {};
  const auto o = loco_->outcome();
  std::lock_guard lock(mu_);
  if (o.failure.empty() || o.failure_sent <= std::max(o.success_sent, loco_cleared_at_)) return {};
  return o.failure;
}

std::string DdsLink::fault() const {
  if (std::string f = sensor_fault(); !f.empty()) return f;
  if (std::string f = loco_fault(); !f.empty()) return f;
  std::lock_guard lock(mu_);
  return motion_fault_;
}

std::string DdsLink::odometry_stale(double now) const {
  if (!pose_) return "";
  const double age = now - pose_->second;
  if (age <= config_.odometry.timeout_s) return "";
  if (odometry_repeats_ > 0)
    return "odometry: its stamp has not advanced for " + fixed(age) + " s on " + config_.odometry.topic + " (" +
           std::to_string(odometry_repeats_) + " samples repeat it: a frozen odometer?)";
  return "odometry: none for " + fixed(age) + " s on " + config_.odometry.topic;
}

nlohmann::json DdsLink::describe() const {
  const double now = seconds_since(epoch_);
  std::lock_guard lock(mu_);
  nlohmann::json j{{"kind", "dds"}, {"domain_id", config_.domain_id}};
  j["odometry"] = {{"source", config::enum_name(config_.odometry.source)},
                   {"topic", config_.odometry.topic},
                   {"samples", odometry_samples_},
                   {"repeated", odometry_repeats_},
                   {"age_s", pose_ ? nlohmann::json(now - pose_->second) : nlohmann::json(nullptr)}};
  if (camera_) {
    j["camera"] = {{"source", "opencv"}, {"uri", config_.camera.opencv.uri}, {"error", camera_->error()},
                   {"opens", camera_->opens()}};
  } else {
    j["camera"] = {{"source", "dds"}, {"topic", config_.camera.topic}, {"frames", frames_},
                   {"dropped", images_dropped_}, {"error", image_error_}};
  }
  if (config_.scan.enabled)
    j["scan"] = {{"topic", config_.scan.topic}, {"clouds", clouds_read_}, {"dropped", clouds_dropped_},
                 {"error", cloud_error_.empty() ? nlohmann::json(nullptr) : nlohmann::json(cloud_error_)},
                 {"age_s", scan_ ? nlohmann::json(now - scan_->stamp) : nlohmann::json(nullptr)},
                 {"safety", config_.safety.enabled && config_.loco_velocity}};
  if (loco_)
    j["loco"] = {{"service", config_.loco.service}, {"connected", loco_->connected()},
                 {"velocity_commands", velocity_commands_}, {"stop_commands", stop_commands_},
                 {"error", loco_->outcome().failure}};
  if (config_.ros.enabled)
    j["ros"] = {{"waypoint_topic", config_.ros.waypoint_topic}, {"path_topic", config_.ros.path_topic},
                {"frame_id", config_.ros.frame_id}, {"subscribers", waypoint_writer_->matched()},
                {"path_subscribers", path_writer_->matched()}};
  return j;
}

void DdsLink::control_loop() {
  const double dt = 1.0 / config_.control_hz;
  const auto period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(dt));
  const double ros_period = 1.0 / config_.ros.rate_hz;
  double next_ros = 0;
  auto next = Clock::now();
  while (running_.load()) {
    // the barrier: whatever throws in a control step stops the robot and faults the link (the
    // navigator ends navigation on it); the loop goes on
    guarded("dds_link", [&] {
      const double now = seconds_since(epoch_);
      const auto pose = latest_pose();
      const auto frame = latest_frame();
      std::string jump, stale;
      {
        std::lock_guard l(mu_);
        jump.swap(jump_);
        if (pose_) stale = odometry_stale(now);
      }
      const std::string loco = loco_fault();
      {
        std::lock_guard lock(motion_mu_);
        const bool following = follower_.active() || moving_ ||
                               (config_.ros.enabled && !holding_ && !sequencer_.waypoints().empty());
        std::string why;
        if (following) {  // the link's own watchdogs: they do not wait for the navigator's next step
          if (!pose)
            why = "odometry: nothing received on " + config_.odometry.topic;
          else if (now - pose->second > config_.odometry.timeout_s)
            why = !stale.empty() ? stale : "odometry: none for " + fixed(now - pose->second) + " s on " + config_.odometry.topic;
          else if (!jump.empty())
            why = jump;
          else if (!frame || now - frame->stamp > config_.camera.timeout_s)
            why = "camera: no frame for " + fixed(frame ? now - frame->stamp : now) + " s";
          else if (now - last_follow_ > config_.waypoint_timeout_s)
            why = "no new waypoints for " + fixed(now - last_follow_) + " s";
          else if (!loco.empty())
            why = loco;  // the robot refuses or does not answer: stop asking it to move
        }
        if (!why.empty()) {
          {
            std::lock_guard l(mu_);
            motion_fault_ = why;
          }
          log::Line(log::Level::warn, "dds_watchdog").kv("reason", why);
          send_stop("watchdog");  // a local planner is told to hold where the robot is
        } else if (follower_.active() && loco_) {
          const bool driving = follower_.driving();
          Velocity v = clamp_velocity(follower_.step(pose->first, now, dt), config_.follower.limits);
          // the range-scan safety filter between the follower and SetVelocity (a local planner
          // taking /way_point avoids by itself); without a fresh scan it stops translation
          if (config_.scan.enabled && config_.safety.enabled) v = safety_.filter(v, latest_scan().get(), now).velocity;
          if (driving && !follower_.driving()) {  // driven by hand, not renewed in time: StopMove, now
            send_stop("the drive's dead-man");
          } else {
            try {
              loco_->call_async(loco_api::set_velocity,
                                LocoClient::velocity_parameter(v.vx, v.vy, v.omega, config_.command_duration_s));
              moving_ = true;
              std::lock_guard l(mu_);
              ++velocity_commands_;
            } catch (const Error& e) {  // no loco server matched: sensor_fault() reports it
              log::Line(log::Level::warn, "dds_set_velocity_failed").kv("error", e.what());
            }
          }
        }
        if (config_.ros.enabled && now >= next_ros) {
          next_ros = now + ros_period;
          if (const Waypoint* w = pose ? sequencer_.current(pose->first) : nullptr) write_waypoint(w->pose.x, w->pose.y);
        }
      }
    }, [&](const std::string& what) {
      {
        std::lock_guard l(mu_);
        motion_fault_ = "internal error on the link's control thread: " + what;
      }
      std::lock_guard lock(motion_mu_);
      send_stop("fault");
    });
    next += period;
    if (next < Clock::now()) next = Clock::now();
    std::this_thread::sleep_until(next);
  }
}

}  // namespace relnwm::robot::dds
