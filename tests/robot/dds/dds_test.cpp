// The DDS robot link on loopback, in several processes: `relnwm sim serve-dds` as the G1, the
// probe (relnwm-dds-probe: a reader built from the IDL with Cyclone's C API alone) as unitree_sdk2
// or a ROS 2 node would read us, and the link itself in this process. Every domain id is derived
// from this process's id, so tests that ctest runs at once do not hear each other.
#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <limits>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "nav_msgs.h"
#include "robot/dds/dds.hpp"
#include "robot/dds/dds_link.hpp"
#include "robot/dds/loco_client.hpp"
#include "robot/image_io.hpp"
#include "sensor_msgs.h"
#include "tests/process.hpp"
#include "tests/test_util.hpp"
#include "unitree_go.h"

namespace relnwm::robot::dds {
namespace {

using namespace std::chrono_literals;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;

const std::string kLoopback = std::string(RELNWM_SOURCE_DIR) + "/config/cyclonedds-loopback.xml";

int test_domain(int k = 0) { return 20 + static_cast<int>((getpid() * 3 + k) % 200); }

template <class F>
bool eventually(F f, std::chrono::duration<double> timeout) {
  const auto end = Clock::now() + timeout;
  while (Clock::now() < end) {
    if (f()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return f();
}

std::vector<Json> samples(test::Process& probe) {
  std::vector<Json> out;
  for (const auto& l : probe.lines())
    if (!l.empty() && l[0] == '{') out.push_back(Json::parse(l));
  return out;
}

std::unique_ptr<test::Process> probe(const test::TempDir& dir, int domain, const std::string& type, const std::string& topic) {
  auto p = std::make_unique<test::Process>(
      std::vector<std::string>{RELNWM_DDS_PROBE, "--domain", std::to_string(domain), "--config", kLoopback, "--type", type,
                               "--topic", topic, "--seconds", "60"},
      dir.file("probe-" + type + ".err"));
  EXPECT_TRUE(p->wait_for_line("ready", 20s)) << "the probe did not start";
  return p;
}

// `relnwm sim serve-dds` on `domain`, the simulated G1 in lock-stand (FSM 4).
struct SimPeer {
  std::string config;
  std::unique_ptr<test::Process> process;
  SimPeer(const test::TempDir& dir, int domain, const std::string& name = "sim") {
    config = dir.file(name + ".json");
    Json c = {{"mode", "sim-dds"},
              {"model", "unused.safetensors"},
              {"sim", {{"seed", 3}, {"camera_hz", 10}}},
              {"dds", {{"domain_id", domain}, {"cyclone_config", kLoopback}}}};
    std::ofstream(config) << c.dump();
    start(dir, name);
  }
  void start(const test::TempDir& dir, const std::string& name = "sim") {
    process = std::make_unique<test::Process>(std::vector<std::string>{RELNWM_BINARY, "sim", "serve-dds", "--config", config},
                                              dir.file(name + ".err"));
    EXPECT_TRUE(process->wait_for_line("sim serve-dds: world seed", 60s)) << "sim serve-dds did not start";
  }
};

std::string le(std::uint64_t v, int bytes) {
  std::string s;
  static const char* d = "0123456789abcdef";
  for (int i = 0; i < bytes; ++i, v >>= 8) s += {d[(v >> 4) & 15], d[v & 15]};
  return s;
}

// XCDR1 little endian of unitree_api Request_ (dds-interop.md §1.2), written out by hand.
std::string request_cdr(std::int64_t id, std::int64_t api_id, const std::string& parameter) {
  std::string s = "00010000";  // CDR_LE, no options
  s += le(static_cast<std::uint64_t>(id), 8) + le(static_cast<std::uint64_t>(api_id), 8) + le(0, 8);  // identity, lease
  s += le(0, 4) + "00" + "000000";  // priority, noreply=false, padding to the string's 4-byte alignment
  s += le(parameter.size() + 1, 4);
  for (unsigned char c : parameter) s += le(c, 1);
  s += "00";
  for (std::size_t n = parameter.size() + 1; n % 4; ++n) s += "00";  // to the sequence length's alignment
  return s + le(0, 4);  // binary: empty
}

TEST(LocoClient, RequestsAreTheBytesUnitreeSdk2Writes) {
  test::TempDir dir;
  const int domain = test_domain();
  auto reader = probe(dir, domain, "request", "rt/api/sport/request");
  Participant p({domain, read_cyclone_config(kLoopback)});
  LocoClient loco(p, {.service = "sport", .timeout_s = 0.3});
  ASSERT_TRUE(eventually([&] { return loco.requests_matched(); }, 20s));
  const std::string vel = LocoClient::velocity_parameter(0.3, -0.1, 0.2, 0.3);
  std::vector<std::future<LocoReply>> calls;
  calls.push_back(loco.call_async(loco_api::set_velocity, vel));
  calls.push_back(loco.call_async(loco_api::set_fsm_id, R"({"data":500})"));
  calls.push_back(loco.call_async(loco_api::get_fsm_id, ""));
  for (auto& f : calls) {  // nobody answers: each call fails on its own timeout, with the SDK's code
    try {
      f.get();
      ADD_FAILURE() << "a call without a server succeeded";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("(3104)"), std::string::npos) << e.what();
    }
  }
  ASSERT_TRUE(eventually([&] { return samples(*reader).size() >= 3; }, 5s));
  const auto s = samples(*reader);
  const std::int64_t api[] = {7105, 7101, 7001};
  const std::string params[] = {vel, R"({"data":500})", ""};
  for (int i = 0; i < 3; ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(s[i]["api_id"], api[i]);
    EXPECT_EQ(s[i]["lease"], 0);
    EXPECT_EQ(s[i]["priority"], 0);
    EXPECT_EQ(s[i]["noreply"], false);
    EXPECT_EQ(s[i]["binary"], 0);
    EXPECT_EQ(s[i]["parameter"], params[i]);
    if (i > 0) {
      EXPECT_GT(s[i]["id"].get<std::int64_t>(), s[i - 1]["id"].get<std::int64_t>());
    }
    EXPECT_EQ(s[i]["cdr"], request_cdr(s[i]["id"], api[i], params[i]));
  }
  const Json v = Json::parse(vel);  // what the SDK's SetVelocity sends
  EXPECT_EQ(v["velocity"], Json::array({0.3, -0.1, 0.2}));
  EXPECT_EQ(v["duration"], 0.3);
  // the ids are CLOCK_MONOTONIC nanoseconds, as the SDK's
  EXPECT_NEAR(static_cast<double>(s[0]["id"].get<std::int64_t>()), static_cast<double>(monotonic_ns()), 30e9);
}

TEST(LocoClient, TalksToTheSimulatedG1) {
  if (!RELNWM_WITH_SIM) GTEST_SKIP() << "this build has no simulator (relnwm sim serve-dds)";
  test::TempDir dir;
  const int domain = test_domain(1);
  SimPeer sim(dir, domain);
  Participant p({domain, read_cyclone_config(kLoopback)});
  LocoClient loco(p, {.service = "sport", .timeout_s = 2.0});
  ASSERT_TRUE(loco.wait_connected(20s));
  EXPECT_EQ(loco.fsm_id(), fsm::lock_stand);
  loco.start();
  EXPECT_EQ(loco.fsm_id(), fsm::walk);
  loco.set_velocity(0.2, 0, 0, 0.5);
  loco.stop_move();
  auto refused = [&](std::int64_t api, const std::string& param) {
    try {
      loco.call(api, param);
      return std::string("accepted");
    } catch (const Error& e) {
      return std::string(e.what());
    }
  };
  EXPECT_EQ(refused(loco_api::set_fsm_id, R"({"data": 12345})"), "loco SetFsmId: invalid fsm id (7302)");
  EXPECT_EQ(refused(loco_api::set_velocity, "{not json"), "loco SetVelocity: bad parameter (3204)");
  EXPECT_EQ(refused(loco_api::set_velocity, R"({"velocity": [1, 2]})"), "loco SetVelocity: bad parameter (3204)");
  EXPECT_EQ(refused(loco_api::set_velocity, std::string(200000, '[')), "loco SetVelocity: bad parameter (3204)");
  EXPECT_EQ(refused(9999, ""), "loco api 9999: API not implemented (3203)");
  loco.damp();
  EXPECT_EQ(loco.fsm_id(), fsm::damp);
  // The peer goes away cleanly: the next call says no server is there.
  sim.process->signal(SIGTERM);
  EXPECT_EQ(sim.process->wait(10s), 0);
  ASSERT_TRUE(eventually([&] { return !loco.connected(); }, 5s));
  const std::string e = refused(loco_api::get_fsm_id, "");
  EXPECT_NE(e.find("(3102)"), std::string::npos) << e;
}

// Plays the robot inside this process: odometry at 50 Hz at `pose`, a camera frame at 10 Hz.
struct FakeRobot {
  Participant& p;
  Writer<unitree_go_msg_dds__SportModeState_> odom;
  Writer<sensor_msgs_msg_dds__CompressedImage_> camera;
  std::mutex mu;
  engine::Pose2 pose;
  enum Stamps { unset, advancing, frozen };
  std::atomic<int> stamps{unset};  // what the odometry's own stamp does
  std::atomic<bool> run{true};
  std::thread thread;
  explicit FakeRobot(Participant& participant)
      : p(participant),
        odom(p, unitree_go_msg_dds__SportModeState__desc, "rt/odommodestate", {.reliable = false}),
        camera(p, sensor_msgs_msg_dds__CompressedImage__desc, "rt/camera/image_raw/compressed", {.reliable = false}) {
    RgbImage img{32, 32, std::vector<float>(32 * 32 * 3, 0.5f)};
    const auto jpeg = encode_jpeg(img);
    thread = std::thread([this, jpeg] {
      int frozen_at = 0;  // the step whose stamp a frozen odometer repeats
      for (int i = 0; run.load(); ++i) {
        unitree_go_msg_dds__SportModeState_ s{};
        {
          std::lock_guard l(mu);
          s.position[0] = static_cast<float>(pose.x);
          s.position[1] = static_cast<float>(pose.y);
          s.imu_state.rpy[2] = static_cast<float>(pose.theta);
        }
        if (stamps.load() == advancing) frozen_at = i;
        if (stamps.load() != unset) s.stamp = {100 + frozen_at / 50, static_cast<std::uint32_t>(frozen_at % 50) * 20000000u};
        odom.write(s);
        if (i % 5 == 0) {
          sensor_msgs_msg_dds__CompressedImage_ m{};
          m.header.frame_id = const_cast<char*>("camera");
          m.format = const_cast<char*>("jpeg");
          m.data = {static_cast<std::uint32_t>(jpeg.size()), static_cast<std::uint32_t>(jpeg.size()),
                    const_cast<std::uint8_t*>(jpeg.data()), false};
          camera.write(m);
        }
        std::this_thread::sleep_for(20ms);
      }
    });
  }
  ~FakeRobot() {
    run = false;
    thread.join();
  }
  /// Walks there in 5 cm steps (the link takes a jump of more than 0.5 m for an odometer reset).
  void move_to(engine::Pose2 p) {
    engine::Pose2 from;
    {
      std::lock_guard l(mu);
      from = pose;
    }
    const int n = static_cast<int>(std::ceil(std::hypot(p.x - from.x, p.y - from.y) / 0.05));
    for (int i = 1; i <= n; ++i) {
      {
        std::lock_guard l(mu);
        pose = {from.x + (p.x - from.x) * i / n, from.y + (p.y - from.y) * i / n, p.theta};
      }
      std::this_thread::sleep_for(25ms);
    }
  }
};

DdsLinkConfig ros_only(int domain) {
  DdsLinkConfig c;
  c.domain_id = domain;
  c.cyclone_config = kLoopback;
  c.loco_velocity = false;
  c.ros.enabled = true;
  c.ros.frame_id = "odom";
  return c;
}

// An odometer that freezes but keeps publishing (the same sample, its stamp unchanged) is as stale
// as a silent one: the link reports it within the timeout, and recovers when the stamp moves on.
TEST(DdsLink, AFrozenOdometerIsStale) {
  const int domain = test_domain(8);
  const auto epoch = Clock::now();
  DdsLink link(ros_only(domain), epoch);
  link.start();
  Participant p({domain, read_cyclone_config(kLoopback)});
  FakeRobot robot(p);
  robot.stamps = FakeRobot::advancing;
  ASSERT_TRUE(eventually([&] { return link.fault().empty(); }, 20s)) << link.fault();
  std::this_thread::sleep_for(300ms);
  EXPECT_TRUE(link.fault().empty()) << link.fault();
  robot.stamps = FakeRobot::frozen;
  const auto t0 = Clock::now();
  ASSERT_TRUE(eventually([&] { return !link.fault().empty(); }, 5s));
  EXPECT_LT(Clock::now() - t0, 1500ms);
  EXPECT_NE(link.fault().find("stamp has not advanced"), std::string::npos) << link.fault();
  EXPECT_GT(link.describe()["odometry"]["repeated"].get<int>(), 5);
  robot.stamps = FakeRobot::advancing;
  ASSERT_TRUE(eventually([&] { return link.fault().empty(); }, 5s)) << link.fault();
  link.stop();
}

TEST(DdsLink, RosOutputsReachARosTypedReader) {
  test::TempDir dir;
  const int domain = test_domain(2);
  auto points = probe(dir, domain, "point", "rt/way_point");
  auto paths = probe(dir, domain, "path", "rt/relnwm/path");
  const auto epoch = Clock::now();
  DdsLink link(ros_only(domain), epoch);
  Participant p({domain, read_cyclone_config(kLoopback)});
  FakeRobot robot(p);
  link.start();
  ASSERT_TRUE(eventually([&] { return link.fault().empty(); }, 20s)) << link.fault();
  // both probes matched before the first plan: the topics are volatile, as ROS's default
  ASSERT_TRUE(eventually([&] {
    const Json r = link.describe()["ros"];
    return r["subscribers"] == 1 && r["path_subscribers"] == 1;
  }, 20s));
  const double t = seconds_since(epoch);
  link.follow({{t + 0.25, {0.3, 0.0, 0.0}}, {t + 0.5, {1.0, 0.0, 0.0}}, {t + 0.75, {1.5, 0.2, 0.3}}});
  // The path: once per plan, every waypoint with its heading as a quaternion about z.
  ASSERT_TRUE(eventually([&] { return samples(*paths).size() == 1; }, 5s));
  const Json path = samples(*paths)[0];
  EXPECT_EQ(path["header"]["frame_id"], "odom");
  ASSERT_EQ(path["poses"].size(), 3u);
  EXPECT_NEAR(path["poses"][2][0].get<double>(), 1.5, 1e-12);
  EXPECT_NEAR(path["poses"][2][2].get<double>(), std::sin(0.15), 1e-12);
  EXPECT_NEAR(path["poses"][2][3].get<double>(), std::cos(0.15), 1e-12);
  // The waypoint: the first one farther than 0.5 m (0.3 m is skipped), re-sent at 5 Hz.
  std::this_thread::sleep_for(1500ms);
  auto at = [&](double x) {
    int n = 0;
    for (const auto& s : samples(*points)) n += std::abs(s["x"].get<double>() - x) < 1e-6;  // odometry is float
    return n;
  };
  EXPECT_EQ(at(0.3), 0);
  EXPECT_GE(at(1.0), 6);
  EXPECT_LE(at(1.0), 10);
  EXPECT_EQ(samples(*points).back()["header"]["frame_id"], "odom");
  link.follow({{t + 2.25, {0.3, 0.0, 0.0}}, {t + 2.5, {1.0, 0.0, 0.0}}, {t + 2.75, {1.5, 0.2, 0.3}}});  // a new plan
  robot.move_to({0.8, 0.0, 0.0});  // within 0.5 m of the current one: the next
  ASSERT_TRUE(eventually([&] { return at(1.5) >= 1; }, 2s));
  EXPECT_NEAR(samples(*points).back()["y"].get<double>(), 0.2, 1e-12);
  link.halt();  // the local planner is told to hold where the robot is
  ASSERT_TRUE(eventually([&] { return at(0.8) >= 1; }, 2s));
  link.stop();
}

TEST(DdsLink, BadSamplesAreDroppedAndTheLinkGoesOn) {
  const int domain = test_domain(3);
  DdsLinkConfig c = ros_only(domain);
  c.camera.max_bytes = 4096;
  const auto epoch = Clock::now();
  DdsLink link(c, epoch);
  link.start();
  Participant p({domain, read_cyclone_config(kLoopback)});
  Writer<sensor_msgs_msg_dds__CompressedImage_> camera(p, sensor_msgs_msg_dds__CompressedImage__desc,
                                                       "rt/camera/image_raw/compressed", {.reliable = true, .depth = 10});
  Writer<unitree_go_msg_dds__SportModeState_> odom(p, unitree_go_msg_dds__SportModeState__desc, "rt/odommodestate",
                                                   {.reliable = true, .depth = 10});
  ASSERT_TRUE(camera.wait_matched(20s));
  ASSERT_TRUE(odom.wait_matched(20s));
  auto send = [&](std::vector<std::uint8_t> bytes) {
    sensor_msgs_msg_dds__CompressedImage_ m{};
    m.header.frame_id = const_cast<char*>("camera");
    m.format = const_cast<char*>("jpeg");
    m.data = {static_cast<std::uint32_t>(bytes.size()), static_cast<std::uint32_t>(bytes.size()), bytes.data(), false};
    camera.write(m);
  };
  send(std::vector<std::uint8_t>(100, 0xab));  // not an image
  ASSERT_TRUE(eventually([&] { return link.describe()["camera"]["dropped"] == 1; }, 5s));
  EXPECT_NE(link.describe()["camera"]["error"].get<std::string>().find("rt/camera/image_raw/compressed"), std::string::npos)
      << link.describe().dump();
  send(std::vector<std::uint8_t>(10000, 0xff));  // over max_bytes
  ASSERT_TRUE(eventually([&] { return link.describe()["camera"]["dropped"] == 2; }, 5s));
  EXPECT_NE(link.describe()["camera"]["error"].get<std::string>().find("exceeds camera.max_bytes (4096)"), std::string::npos);
  // headers that claim too many pixels or too long a side (the JPEG encoder of the streams throws on
  // a 70000-pixel side), refused before anything is decoded
  const auto bytes = [](const std::string& s) { return std::vector<std::uint8_t>(s.begin(), s.end()); };
  send(bytes(test::png_claiming(70000, 4)));
  ASSERT_TRUE(eventually([&] { return link.describe()["camera"]["dropped"] == 3; }, 5s));
  EXPECT_NE(link.describe()["camera"]["error"].get<std::string>().find("70000x4 png image exceeds"), std::string::npos)
      << link.describe().dump();
  send(bytes(test::png_claiming(40000, 40000)));
  ASSERT_TRUE(eventually([&] { return link.describe()["camera"]["dropped"] == 4; }, 5s));
  EXPECT_NE(link.describe()["camera"]["error"].get<std::string>().find("camera.max_pixels (16777216)"), std::string::npos);
  EXPECT_EQ(link.latest_frame(), nullptr);
  unitree_go_msg_dds__SportModeState_ bad{};
  bad.position[0] = std::nanf("");
  odom.write(bad);  // a pose that is not finite
  std::this_thread::sleep_for(200ms);
  EXPECT_FALSE(link.latest_pose());
  EXPECT_NE(link.fault().find("odometry: nothing received"), std::string::npos) << link.fault();
  // and good samples still get through
  send(encode_jpeg(RgbImage{16, 16, std::vector<float>(16 * 16 * 3, 0.25f)}));
  unitree_go_msg_dds__SportModeState_ good{};
  good.position[0] = 1.5f;
  odom.write(good);
  ASSERT_TRUE(eventually([&] { return link.latest_frame() && link.latest_pose(); }, 5s));
  EXPECT_EQ(link.latest_frame()->image.width, 16);
  EXPECT_NEAR(link.latest_pose()->first.x, 1.5, 1e-6);
  link.stop();
}

// The link's config for a test on the loopback interface and its own domain.
DdsLinkConfig loopback_link(int domain) {
  DdsLinkConfig c;
  c.domain_id = domain;
  c.cyclone_config = kLoopback;
  return c;
}

// Starts `link` and brings the simulated G1 into its walk mode once the link is healthy.
void start_walking(DdsLink& link) {
  link.start();
  ASSERT_TRUE(eventually([&] { return link.fault().empty(); }, 30s)) << link.fault();
  link.prepare_motion();  // lock-stand → Start() → walk
}

TEST(DdsLink, DrivesTheSimulatedG1AndStopsItselfWhenThePeerDies) {
  if (!RELNWM_WITH_SIM) GTEST_SKIP() << "this build has no simulator (relnwm sim serve-dds)";
  test::TempDir dir;
  const int domain = test_domain(4);
  SimPeer sim(dir, domain);
  auto requests = probe(dir, domain, "request", "rt/api/sport/request");
  const DdsLinkConfig c = loopback_link(domain);
  const auto epoch = Clock::now();
  DdsLink link(c, epoch);
  start_walking(link);
  if (HasFatalFailure()) return;
  const auto start = link.latest_pose()->first;
  // A target far beyond the limits: whatever the plan says, the commands stay within them.
  for (int i = 0; i < 5; ++i) {
    const double t = seconds_since(epoch);
    link.follow({{t + 0.5, engine::compose(start, {5.0, 2.0, 3.0})}});
    std::this_thread::sleep_for(400ms);
  }
  const auto moved = link.latest_pose()->first;
  EXPECT_GT(std::hypot(moved.x - start.x, moved.y - start.y), 0.3);
  std::vector<Json> velocity;
  for (const auto& s : samples(*requests))
    if (s["api_id"] == 7105) velocity.push_back(Json::parse(s["parameter"].get<std::string>()));
  ASSERT_GE(velocity.size(), 20u);  // 2 s at 20 Hz
  for (const auto& v : velocity) {
    EXPECT_LE(v["velocity"][0].get<double>(), 0.8 + 1e-9);
    EXPECT_LE(std::abs(v["velocity"][1].get<double>()), 0.3 + 1e-9);
    EXPECT_LE(std::abs(v["velocity"][2].get<double>()), 1.0 + 1e-9);
    EXPECT_EQ(v["duration"], 0.3);
  }
  const Json& last = velocity.back()["velocity"];  // at a limit, not below it for lack of trying
  EXPECT_TRUE(last[0].get<double>() > 0.8 - 1e-9 || std::abs(last[1].get<double>()) > 0.3 - 1e-9) << last;
  // The peer dies: the link stops the robot and says why within a second, on its own.
  const double t = seconds_since(epoch);
  link.follow({{t + 1.0, engine::compose(moved, {1.0, 0.0, 0.0})}});
  std::this_thread::sleep_for(200ms);
  sim.process->signal(SIGKILL);
  const auto killed = Clock::now();
  ASSERT_TRUE(eventually([&] { return !link.fault().empty(); }, 2s));
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - killed).count(), 1.0);
  EXPECT_NE(link.fault().find("odometry: none for"), std::string::npos) << link.fault();
  ASSERT_TRUE(eventually([&] {
    const auto s = samples(*requests);
    return !s.empty() && s.back()["parameter"] == LocoClient::velocity_parameter(0, 0, 0, 1.0);
  }, 2s)) << "no StopMove after the peer died";
  // It comes back: the fault clears, and the robot can be made to walk again.
  sim.start(dir, "sim2");
  ASSERT_TRUE(eventually([&] {
    const std::string f = link.fault();
    return f.find("odometry") == std::string::npos && f.find("camera") == std::string::npos;
  }, 30s)) << link.fault();
  // What failed while it was away is still reported, until the operator's next start.
  EXPECT_NE(link.fault().find("(3104)"), std::string::npos) << link.fault();
  link.prepare_motion();
  EXPECT_EQ(link.fault(), "");
  link.stop();
}

// Driving by hand through the loco sink: SetVelocity at the commanded velocity (within the
// limits, reached at the acceleration limit) while renewed, StopMove from the link itself when the
// renewals stop (its own dead-man, no fault), at once on a zero command; nothing while e-stopped;
// refused without the loco sink.
TEST(DdsLink, DrivesByHandWithItsOwnDeadMan) {
  if (!RELNWM_WITH_SIM) GTEST_SKIP() << "this build has no simulator (relnwm sim serve-dds)";
  test::TempDir dir;
  const int domain = test_domain(9);
  SimPeer sim(dir, domain);
  auto requests = probe(dir, domain, "request", "rt/api/sport/request");
  const DdsLinkConfig c = loopback_link(domain);
  const auto epoch = Clock::now();
  DdsLink link(c, epoch);
  start_walking(link);
  if (HasFatalFailure()) return;
  const auto start = link.latest_pose()->first;
  for (int i = 0; i < 10; ++i) {
    link.drive({0.3, 0.0, 5.0}, 0.3);  // ω beyond the limit
    std::this_thread::sleep_for(100ms);
  }
  const auto moved = link.latest_pose()->first;
  EXPECT_GT(std::abs(engine::wrap_angle(moved.theta - start.theta)), 0.3);
  auto velocities = [&] {
    std::vector<Json> v;
    for (const auto& s : samples(*requests))
      if (s["api_id"] == 7105) v.push_back(Json::parse(s["parameter"].get<std::string>()));
    return v;
  };
  ASSERT_GE(velocities().size(), 10u);
  for (const auto& v : velocities()) EXPECT_LE(std::abs(v["velocity"][2].get<double>()), 1.0 + 1e-9) << v;
  EXPECT_NEAR(velocities().back()["velocity"][0].get<double>(), 0.3, 1e-9);
  // no renewal: StopMove within the hold (and a 20 Hz tick), and the link stays healthy
  const auto last = Clock::now();
  ASSERT_TRUE(eventually([&] { return velocities().back() == Json::parse(LocoClient::velocity_parameter(0, 0, 0, 1.0)); }, 2s));
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - last).count(), 0.3 + 0.15);
  const std::size_t after = velocities().size();
  std::this_thread::sleep_for(4s);  // longer than waypoint_timeout_s: an ended drive is no stale plan
  EXPECT_EQ(velocities().size(), after) << "commands after the stop";
  EXPECT_EQ(link.fault(), "");
  // a zero command stops at once
  link.drive({0.2, 0.0, 0.0}, 5.0);
  std::this_thread::sleep_for(300ms);
  link.drive({}, 5.0);
  ASSERT_TRUE(eventually([&] { return velocities().back() == Json::parse(LocoClient::velocity_parameter(0, 0, 0, 1.0)); }, 1s));
  // e-stopped: ignored
  link.estop();
  const std::size_t before = velocities().size();
  link.drive({0.2, 0.0, 0.0}, 0.3);
  std::this_thread::sleep_for(300ms);
  for (std::size_t i = before; i < velocities().size(); ++i) EXPECT_EQ(velocities()[i]["velocity"][0], 0.0);
  link.stop();
  // without the loco sink there is no velocity to command
  DdsLinkConfig ros_only = c;
  ros_only.loco_velocity = false;
  ros_only.ros.enabled = true;
  DdsLink local(ros_only, epoch);
  EXPECT_THROW(local.drive({0.2, 0.0, 0.0}, 0.3), Error);
}

TEST(DdsLink, ReadsRosOdometryAndAnOpenCvCamera) {
  test::TempDir dir;
  const std::string video = dir.file("camera.avi");
  {
    cv::VideoWriter w(video, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 20, {96, 64});
    ASSERT_TRUE(w.isOpened());
    for (int i = 0; i < 40; ++i) w.write(cv::Mat(64, 96, CV_8UC3, cv::Scalar(200, 100, 50)));
  }
  const int domain = test_domain(5);
  DdsLinkConfig c = ros_only(domain);
  c.odometry.source = OdometryKind::ros_odometry;
  c.odometry.topic = "rt/state_estimation";
  c.camera.source = CameraKind::opencv;
  c.camera.opencv.uri = video;
  c.camera.opencv.output_size = 48;
  DdsLink link(c, Clock::now());
  link.start();
  Participant p({domain, read_cyclone_config(kLoopback)});
  Writer<nav_msgs_msg_dds__Odometry_> odom(p, nav_msgs_msg_dds__Odometry__desc, "rt/state_estimation",
                                          {.reliable = true, .depth = 10});
  ASSERT_TRUE(odom.wait_matched(20s));
  nav_msgs_msg_dds__Odometry_ o{};
  o.header.frame_id = const_cast<char*>("map");
  o.child_frame_id = const_cast<char*>("sensor");
  o.pose.pose.position = {1.0, 2.0, 0.0};
  o.pose.pose.orientation = yaw_quaternion(0.5);
  std::atomic<bool> run{true};
  std::thread feeder([&] {  // a ROS 2 odometry publisher at 50 Hz
    while (run) {
      odom.write(o);
      std::this_thread::sleep_for(20ms);
    }
  });
  ASSERT_TRUE(eventually([&] { return link.fault().empty(); }, 20s)) << link.fault();
  const auto pose = link.latest_pose()->first;
  EXPECT_NEAR(pose.x, 1.0, 1e-12);
  EXPECT_NEAR(pose.y, 2.0, 1e-12);
  EXPECT_NEAR(pose.theta, 0.5, 1e-12);
  const auto frame = link.latest_frame();
  EXPECT_EQ(frame->image.width, 48);
  EXPECT_NEAR(frame->image.data[0], 50 / 255.0, 0.05);  // BGR (200, 100, 50) is RGB (50, 100, 200)
  EXPECT_EQ(link.describe()["camera"]["source"], "opencv");
  run = false;
  feeder.join();
  nav_msgs_msg_dds__Odometry_ bad = o;
  bad.pose.pose.position = {9.0, 9.0, 0.0};
  bad.pose.pose.orientation = {0.0, 0.0, 0.0, 2.0};  // not a rotation
  odom.write(bad);
  std::this_thread::sleep_for(200ms);
  EXPECT_NEAR(link.latest_pose()->first.x, 1.0, 1e-12);
  link.stop();
}

TEST(DdsLink, EstopStopsAndDampsWhenConfiguredAndTheFsmIsChecked) {
  if (!RELNWM_WITH_SIM) GTEST_SKIP() << "this build has no simulator (relnwm sim serve-dds)";
  test::TempDir dir;
  const int domain = test_domain(6);
  SimPeer sim(dir, domain);
  auto requests = probe(dir, domain, "request", "rt/api/sport/request");
  DdsLinkConfig c = loopback_link(domain);
  c.damp_on_estop = true;
  const auto epoch = Clock::now();
  DdsLink link(c, epoch);
  start_walking(link);
  if (HasFatalFailure()) return;
  link.follow({{seconds_since(epoch) + 1.0, engine::compose(link.latest_pose()->first, {0.5, 0.0, 0.0})}});
  std::this_thread::sleep_for(300ms);
  ASSERT_TRUE(eventually([&] { return !samples(*requests).empty(); }, 5s));  // the probe hears us
  link.estop();
  ASSERT_TRUE(eventually([&] { return !samples(*requests).empty() && samples(*requests).back()["api_id"] == 7101; }, 3s));
  const auto s = samples(*requests);
  EXPECT_EQ(s.back()["parameter"], R"({"data":1})");  // Damp
  EXPECT_EQ(s[s.size() - 2]["parameter"], LocoClient::velocity_parameter(0, 0, 0, 1.0));  // StopMove first
  // The latch holds at the link: a start (prepare_motion) is refused and a late plan moves nothing,
  // until the operator releases it
  const std::size_t sent = samples(*requests).size();
  try {
    link.prepare_motion();
    ADD_FAILURE() << "a start lifted the e-stop's latch";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("the e-stop is latched at the robot link"), std::string::npos) << e.what();
  }
  link.follow({{seconds_since(epoch) + 1.0, engine::compose(link.latest_pose()->first, {0.5, 0.0, 0.0})}});
  std::this_thread::sleep_for(300ms);
  for (std::size_t i = sent; i < samples(*requests).size(); ++i)
    EXPECT_NE(samples(*requests)[i]["api_id"], 7105) << "a velocity command after the e-stop";
  link.release_estop();
  // A damped G1 is not started again by the link: the operator stands it up.
  try {
    link.prepare_motion();
    ADD_FAILURE() << "a damped robot was made to walk";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("the G1 is in FSM 1 (damping)"), std::string::npos) << e.what();
  }
  link.stop();
}

TEST(SimPeer, PublishesOdometryAtAtLeast50Hz) {
  if (!RELNWM_WITH_SIM) GTEST_SKIP() << "this build has no simulator (relnwm sim serve-dds)";
  test::TempDir dir;
  const int domain = test_domain(7);
  SimPeer sim(dir, domain);
  Participant p({domain, read_cyclone_config(kLoopback)});
  std::atomic<int> n{0};
  Subscription<unitree_go_msg_dds__SportModeState_> odom(p, unitree_go_msg_dds__SportModeState__desc, "rt/odommodestate",
                                                         {.reliable = false},
                                                         [&](const unitree_go_msg_dds__SportModeState_&) { ++n; });
  ASSERT_TRUE(eventually([&] { return n > 0; }, 20s));
  const int before = n;
  std::this_thread::sleep_for(1s);
  EXPECT_GE(n - before, 50);  // configured 100 Hz; 50 is the issue's floor
}

// A cloud as the CMU stack's /registered_scan sends it (points in the odometry frame), built here.
struct Cloud {
  std::vector<std::uint8_t> data;
  char x[2] = "x", y[2] = "y", z[2] = "z";
  sensor_msgs_msg_dds__PointField_ fields[3] = {{x, 0, 7, 1}, {y, 4, 7, 1}, {z, 8, 7, 1}};
  sensor_msgs_msg_dds__PointCloud2_ msg{};
  explicit Cloud(const std::vector<std::array<float, 3>>& points) {
    for (const auto& p : points) {
      const auto* b = reinterpret_cast<const std::uint8_t*>(p.data());
      data.insert(data.end(), b, b + 12);
    }
    msg.height = 1;
    msg.width = static_cast<std::uint32_t>(points.size());
    msg.fields = {3, 3, fields, false};
    msg.point_step = 12;
    msg.row_step = 12 * msg.width;
    msg.data = {static_cast<std::uint32_t>(data.size()), static_cast<std::uint32_t>(data.size()), data.data(), false};
  }
};

TEST(RosTopics, ARegisteredCloudBecomesARangeScanAroundTheRobot) {
  ScanConfig cfg;
  cfg.beams = 36;  // 10 degrees a beam
  // the robot at (1, 2) facing +y; a wall point 2 m ahead of it (odometry (1, 4)), one 1 m to its
  // right (odometry (2, 2)), the floor (z 0.02) and a ceiling lamp (z 2.4) ahead at 0.5 m
  const engine::Pose2 robot{1.0, 2.0, M_PI / 2};
  Cloud c({{1.0f, 4.0f, 0.5f}, {1.0f, 4.1f, 1.0f}, {2.0f, 2.0f, 0.3f}, {1.0f, 2.5f, 0.02f}, {1.0f, 2.5f, 2.4f}});
  const Scan s = scan_from_cloud(c.msg, robot, cfg);
  ASSERT_EQ(s.ranges.size(), 36u);
  auto beam = [&](double angle) { return s.ranges[static_cast<std::size_t>(std::floor((angle + M_PI) / s.angle_step))]; };
  EXPECT_NEAR(beam(0.01), 2.0, 1e-5) << "ahead: the nearer of the two wall points";
  EXPECT_NEAR(beam(-M_PI / 2 + 0.01), 1.0, 1e-5) << "right";
  int finite = 0;
  for (float r : s.ranges) finite += std::isfinite(r);
  EXPECT_EQ(finite, 2) << "the floor and the lamp are not obstacles";
  // the same points already in the robot's frame
  cfg.registered = false;
  Cloud local({{2.0f, 0.0f, 0.5f}});
  EXPECT_NEAR(scan_from_cloud(local.msg, {}, cfg).ranges[18], 2.0, 1e-5);
  // malformed clouds say what is wrong
  Cloud bad({{1.0f, 1.0f, 1.0f}});
  bad.msg.data._length = 8;
  RELNWM_EXPECT_THROW_MESSAGE(scan_from_cloud(bad.msg, robot, cfg), Error, "8 data bytes, the header needs 12");
  Cloud no_z({{1.0f, 1.0f, 1.0f}});
  no_z.msg.fields._length = 2;
  RELNWM_EXPECT_THROW_MESSAGE(scan_from_cloud(no_z.msg, robot, cfg), Error, "no field z");
  Cloud ints({{1.0f, 1.0f, 1.0f}});
  ints.fields[1].datatype = 5;
  RELNWM_EXPECT_THROW_MESSAGE(scan_from_cloud(ints.msg, robot, cfg), Error, "field y has datatype 5");
  Cloud beyond({{1.0f, 1.0f, 1.0f}});
  beyond.fields[2].offset = 10;
  RELNWM_EXPECT_THROW_MESSAGE(scan_from_cloud(beyond.msg, robot, cfg), Error, "field z lies beyond point_step 12");
  // and back: a scan's returns as a registered cloud, read again, give the same ranges
  const auto xyz = cloud_points(s, robot, true, {0.5});
  std::vector<std::array<float, 3>> pts;
  for (std::size_t i = 0; i < xyz.size(); i += 3) pts.push_back({xyz[i], xyz[i + 1], xyz[i + 2]});
  cfg.registered = true;
  const Scan again = scan_from_cloud(Cloud(pts).msg, robot, cfg);
  for (std::size_t i = 0; i < s.ranges.size(); ++i) {
    if (std::isfinite(s.ranges[i])) {
      EXPECT_NEAR(again.ranges[i], s.ranges[i], 1e-4) << i;
    }
  }
}

// The simulated G1's cloud (sim_peer.scan_hz) read as the link's scan; driven by hand at a wall
// through the loco sink, the safety filter stops the robot short of it; without the filter it
// walks into it.
TEST(DdsLink, ReadsTheSimulatedG1sCloudAndItsSafetyFilterStopsShortOfAWall) {
  if (!RELNWM_WITH_SIM) GTEST_SKIP() << "this build has no simulator (relnwm sim serve-dds)";
  for (const bool filtered : {true, false}) {
    test::TempDir dir;
    const int domain = test_domain(filtered ? 10 : 11);
    SimPeer sim(dir, domain);
    DdsLinkConfig c = loopback_link(domain);
    c.scan.enabled = true;
    c.safety.enabled = filtered;
    const auto epoch = Clock::now();
    DdsLink link(c, epoch);
    start_walking(link);
    if (HasFatalFailure()) return;
    ASSERT_TRUE(eventually([&] { return link.latest_scan() != nullptr; }, 10s)) << link.describe().dump();
    EXPECT_GT(link.describe()["scan"]["clouds"].get<int>(), 0);
    auto ahead = [&](double cone) {  // the nearest return within `cone` of straight ahead
      const auto s = link.latest_scan();
      float r = std::numeric_limits<float>::infinity();
      for (std::size_t i = 0; i < s->ranges.size(); ++i)
        if (std::abs(s->angle_min + i * s->angle_step) < cone) r = std::min(r, s->ranges[i]);
      return r;
    };
    ASSERT_LT(ahead(0.35), 8.0f) << "the simulated G1 should start facing something within the scan's range";
    for (int i = 0; i < 120; ++i) {  // 12 s forward by hand: long enough to reach anything within 8 m
      link.drive({0.8, 0.0, 0.0}, 0.3);
      std::this_thread::sleep_for(100ms);
    }
    const float left = ahead(4);  // the nearest return anywhere
    if (filtered) {  // (measured: 0.32 m; without the latency term the robot reached the wall at 0.26 m)
      EXPECT_GT(left, 0.3f) << "the filter keeps every return outside the 0.3 m footprint";
    } else {
      EXPECT_LT(left, 0.27f) << "without the filter the robot's 0.25 m collider is against the wall";
    }
    link.stop();
  }
}

}  // namespace
}  // namespace relnwm::robot::dds
