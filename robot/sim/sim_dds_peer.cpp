#include "robot/sim/sim_dds_peer.hpp"

#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "engine/core/log.hpp"
#include "engine/se2.hpp"
#include "robot/dds/loco_client.hpp"
#include "robot/dds/ros_topics.hpp"
#include "robot/image_io.hpp"
#include "sensor_msgs.h"
#include "unitree_api.h"
#include "unitree_go.h"

namespace relnwm::robot::sim {

namespace loco_api = dds::loco_api;
namespace fsm = dds::fsm;
using Clock = std::chrono::steady_clock;

namespace {

constexpr std::size_t kMaxParameter = 64 * 1024;  // a loco parameter is a few dozen bytes
const std::set<int> kFsmIds = {0, 1, 2, 3, 4, 500, 501, 702, 706, 801};

bool walking(int id) { return id == fsm::walk || id == fsm::walk_waist || id == fsm::run; }

}  // namespace

struct SimDdsPeer::Impl {
  SimDdsPeerOptions o;
  Simulator sim;
  Pose2 start;
  dds::Participant participant;
  dds::Writer<unitree_api_msg_dds__Response_> responses;
  dds::Writer<unitree_go_msg_dds__SportModeState_> odometry;
  dds::Writer<sensor_msgs_msg_dds__CompressedImage_> camera;
  std::unique_ptr<dds::Writer<sensor_msgs_msg_dds__PointCloud2_>> clouds;  // with peer.scan_hz
  std::unique_ptr<dds::Subscription<unitree_api_msg_dds__Request_>> requests;

  std::mutex mu;  // guards the command state
  int fsm_id;
  Command command;
  double command_until = 0;  // seconds of the peer's clock
  Clock::time_point epoch = Clock::now();

  explicit Impl(SimDdsPeerOptions opts)
      : o(std::move(opts)),
        sim(o.sim, o.seed),
        start(sim.pose()),
        participant(o.domain),
        responses(participant, unitree_api_msg_dds__Response__desc, "rt/api/" + o.loco_service + "/response",
                  {.reliable = true, .depth = 10}),
        odometry(participant, unitree_go_msg_dds__SportModeState__desc, o.odometry_topic, {.reliable = false, .depth = 1}),
        camera(participant, sensor_msgs_msg_dds__CompressedImage__desc, o.camera_topic, {.reliable = false, .depth = 1}),
        fsm_id(o.peer.initial_fsm) {
    if (o.peer.scan_hz > 0)
      clouds = std::make_unique<dds::Writer<sensor_msgs_msg_dds__PointCloud2_>>(
          participant, sensor_msgs_msg_dds__PointCloud2__desc, o.peer.scan_topic, dds::Qos{.reliable = false, .depth = 1});
    requests = std::make_unique<dds::Subscription<unitree_api_msg_dds__Request_>>(
        participant, unitree_api_msg_dds__Request__desc, "rt/api/" + o.loco_service + "/request",
        dds::Qos{.reliable = true, .depth = 10}, [this](const unitree_api_msg_dds__Request_& r) { on_request(r); });
  }

  ~Impl() { requests.reset(); }  // its thread calls on_request, which uses the members above

  double now() const { return std::chrono::duration<double>(Clock::now() - epoch).count(); }

  LocoAnswer answer(std::int64_t api_id, const std::string& parameter) {
    auto param = [&]() -> nlohmann::json {
      if (parameter.size() > kMaxParameter) throw Error("parameter of " + std::to_string(parameter.size()) + " bytes");
      return nlohmann::json::parse(parameter);
    };
    std::lock_guard lock(mu);
    try {
      switch (api_id) {
        case loco_api::get_fsm_id: return {0, nlohmann::json{{"data", fsm_id}}.dump()};
        case loco_api::get_fsm_mode:
          return {0, nlohmann::json{{"data", (command.vx != 0 || command.vy != 0 || command.wz != 0) ? 1 : 0}}.dump()};
        case loco_api::set_fsm_id: {
          const int id = param().at("data").get<int>();
          if (!kFsmIds.count(id)) return {7302, ""};
          if (id != fsm_id) log::Line(log::Level::info, "sim_fsm").kv("from", fsm_id).kv("to", id);
          fsm_id = id;
          if (!walking(id)) command = {}, command_until = 0;
          return {0, ""};
        }
        case loco_api::set_velocity: {
          const auto j = param();
          const auto& v = j.at("velocity");
          if (!v.is_array() || v.size() != 3) return {3204, ""};
          const double vx = v[0].get<double>(), vy = v[1].get<double>(), wz = v[2].get<double>();
          const double duration = j.contains("duration") ? j.at("duration").get<double>() : 1.0;
          if (!std::isfinite(vx) || !std::isfinite(vy) || !std::isfinite(wz) || !std::isfinite(duration) || duration < 0)
            return {3204, ""};
          if (!walking(fsm_id)) return {0, ""};  // as the G1: accepted, ignored outside the walk FSMs
          command = {vx, vy, wz};  // the base clamps it to its limits, as the G1 crops it
          command_until = now() + duration;
          return {0, ""};
        }
        default: return {3203, ""};
      }
    } catch (const std::exception& e) {  // unparsable JSON, a missing or mistyped field
      log::Line(log::Level::warn, "sim_bad_request").kv("api_id", api_id).kv("error", e.what());
      return {3204, ""};
    }
  }

  void on_request(const unitree_api_msg_dds__Request_& r) {
    const LocoAnswer a = answer(r.header.identity.api_id, r.parameter ? r.parameter : "");
    if (r.header.policy.noreply) return;
    unitree_api_msg_dds__Response_ resp{};
    resp.header.identity = r.header.identity;
    resp.header.status.code = a.code;
    resp.data = const_cast<char*>(a.data.c_str());
    resp.binary = {0, 0, nullptr, false};
    responses.write(resp);
  }

  void publish_odometry() {
    const Pose2 p = sim.pose();
    const engine::Pose2 rel = engine::between({start.x, start.y, start.yaw}, {p.x, p.y, p.yaw});
    const Command v = sim.velocity();  // robot frame
    unitree_go_msg_dds__SportModeState_ s{};
    const std::int64_t ns = dds::monotonic_ns();
    s.stamp = {static_cast<std::int32_t>(ns / 1000000000), static_cast<std::uint32_t>(ns % 1000000000)};
    s.imu_state.quaternion[0] = static_cast<float>(std::cos(rel.theta / 2));
    s.imu_state.quaternion[3] = static_cast<float>(std::sin(rel.theta / 2));
    s.imu_state.rpy[2] = static_cast<float>(rel.theta);
    s.imu_state.gyroscope[2] = static_cast<float>(v.wz);
    s.imu_state.accelerometer[2] = 9.81f;
    {
      std::lock_guard lock(mu);
      s.mode = walking(fsm_id) ? 1 : 0;
    }
    s.position[0] = static_cast<float>(rel.x);
    s.position[1] = static_cast<float>(rel.y);
    s.position[2] = 0.75f;
    s.body_height = 0.75f;
    const double c = std::cos(rel.theta), sn = std::sin(rel.theta);  // world (start) frame, as the G1's odometer
    s.velocity[0] = static_cast<float>(c * v.vx - sn * v.vy);
    s.velocity[1] = static_cast<float>(sn * v.vx + c * v.vy);
    s.yaw_speed = static_cast<float>(v.wz);
    odometry.write(s);
  }

  // The scan's returns at two heights, registered in the odometry frame (the start's, as the
  // odometry): what the CMU stack publishes as /registered_scan from the MID-360.
  void publish_cloud() {
    const Pose2 p = sim.pose();
    const engine::Pose2 rel = engine::between({start.x, start.y, start.yaw}, {p.x, p.y, p.yaw});
    std::vector<float> xyz = dds::cloud_points(sim.scan(), rel, true, {0.3, 0.9});
    char x[] = "x", y[] = "y", z[] = "z";
    sensor_msgs_msg_dds__PointField_ fields[3] = {{x, 0, 7, 1}, {y, 4, 7, 1}, {z, 8, 7, 1}};
    sensor_msgs_msg_dds__PointCloud2_ m{};
    m.header.stamp = dds::ros_time_now();
    m.header.frame_id = const_cast<char*>("map");
    m.height = 1;
    m.width = static_cast<std::uint32_t>(xyz.size() / 3);
    m.fields = {3, 3, fields, false};
    m.point_step = 12;
    m.row_step = 12 * m.width;
    const auto bytes = static_cast<std::uint32_t>(xyz.size() * sizeof(float));
    m.data = {bytes, bytes, reinterpret_cast<std::uint8_t*>(xyz.data()), false};
    m.is_dense = true;
    clouds->write(m);
  }

  void publish_frame() {
    const Frame f = sim.render();
    std::vector<std::uint8_t> jpeg = encode_jpeg_rgb8(f.width, f.height, f.rgb, o.peer.jpeg_quality);
    sensor_msgs_msg_dds__CompressedImage_ m{};
    m.header.stamp = dds::ros_time_now();
    m.header.frame_id = const_cast<char*>("camera");
    m.format = const_cast<char*>("jpeg");
    m.data = {static_cast<std::uint32_t>(jpeg.size()), static_cast<std::uint32_t>(jpeg.size()), jpeg.data(), false};
    camera.write(m);
  }
};

SimDdsPeer::SimDdsPeer(SimDdsPeerOptions options) {
  options.peer.validate();
  if (!(options.camera_hz > 0 && options.physics_hz >= options.camera_hz && options.physics_hz <= 1000))
    throw Error("sim: need camera_hz > 0 and camera_hz <= physics_hz <= 1000");
  impl_ = std::make_unique<Impl>(std::move(options));
}

SimDdsPeer::~SimDdsPeer() = default;

void SimDdsPeer::run(const std::atomic<bool>& stop) {
  Impl& m = *impl_;
  const double dt = 1.0 / m.o.physics_hz, frame_period = 1.0 / m.o.camera_hz, odom_period = 1.0 / m.o.peer.odometry_hz;
  double next_frame = m.now(), next_odom = m.now(), last = m.now();
  const double scan_period = m.o.peer.scan_hz > 0 ? 1.0 / m.o.peer.scan_hz : 0.0;
  double next_scan = m.clouds ? m.now() : std::numeric_limits<double>::infinity();
  log::Line(log::Level::info, "sim_dds_ready")
      .kv("seed", m.o.seed)
      .kv("domain", m.o.domain.domain_id)
      .kv("loco", "rt/api/" + m.o.loco_service + "/request")
      .kv("odometry", m.o.odometry_topic)
      .kv("camera", m.o.camera_topic)
      .kv("fsm", m.fsm_id);
  while (!stop.load()) {
    const double t = m.now();
    Command c;
    {
      std::lock_guard lock(m.mu);
      if (t >= m.command_until) m.command = {};  // SetVelocity's duration is over: stand
      c = m.command;
    }
    // Physics in real time; the camera and odometry at their rates, from the loop's own thread.
    const double step = std::min(t - last, 0.1);
    if (step > 0) m.sim.step(step, c);
    last = t;
    try {
      if (t >= next_odom) {
        m.publish_odometry();
        next_odom = std::max(next_odom + odom_period, t);
      }
      if (t >= next_frame) {
        m.publish_frame();
        next_frame = std::max(next_frame + frame_period, t);
      }
      if (m.clouds && t >= next_scan) {
        m.publish_cloud();
        next_scan = std::max(next_scan + scan_period, t);
      }
    } catch (const Error& e) {
      log::Line(log::Level::warn, "sim_publish_failed").kv("error", e.what());
    }
    const double wake = std::min({next_odom, next_frame, next_scan, t + dt});
    std::this_thread::sleep_for(std::chrono::duration<double>(std::max(0.0, wake - m.now())));
  }
}

}  // namespace relnwm::robot::sim
