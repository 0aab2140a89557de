// `relnwm serve` in mode sim-dds beside `relnwm sim serve-dds`: the whole robot path over DDS on
// loopback in real processes (camera as CompressedImage, odometry as SportModeState_, motion as
// loco SetVelocity), driven through the HTTP API. The world model is the shipped demo model
// (config/demo; trained on simulator data with the random-init encoder, not DINOv3).
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <regex>

#include "robot/dds/dds.hpp"
#include "robot/dds/loco_client.hpp"
#include "sensor_msgs.h"
#include "tests/process.hpp"
#include "tests/server/http/test_client.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

using test::Clock;
using test::Json;
using namespace std::chrono_literals;

constexpr const char* kToken = "serve-dds-test-token-0123456789";
const std::string kLoopback = std::string(RELNWM_SOURCE_DIR) + "/config/cyclonedds-loopback.xml";

double since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

class DdsPair {
 public:
  DdsPair() : domain_(20 + static_cast<int>((getpid() * 3 + 7) % 200)) {
    Json cfg = {{"mode", "sim-dds"},
                {"model", std::string(RELNWM_SOURCE_DIR) + "/config/demo/model.safetensors"},
                {"token_file", dir_.file("token")},
                {"http", {{"static_dir", std::string(RELNWM_SOURCE_DIR) + "/web"}, {"threads", 2}}},
                // a smaller planner than the robot's (120 x 3) keeps plans well inside the watchdogs
                // when ctest runs another test beside this one on two cores
                {"navigator", {{"arrival_energy", 0.05}, {"planner", {{"samples", 60}, {"iterations", 2}}}, {"memory", {{"enabled", false}}}}},
                {"plan_threads", 1},
                {"sim", {{"seed", 7}, {"camera_hz", 8}}},
                {"dds", {{"domain_id", domain_}, {"cyclone_config", kLoopback}}}};
    config_ = dir_.file("config.json");
    std::ofstream(config_) << cfg.dump(2);
    start_sim("sim");
    serve_ = std::make_unique<test::Process>(
        std::vector<std::string>{RELNWM_BINARY, "serve", "--config", config_, "--port", "0", "--token", kToken},
        dir_.file("serve.err"));
    EXPECT_TRUE(serve_->wait_for_line("listening on", 120s)) << slurp(dir_.file("serve.err"));
    for (const auto& l : serve_->lines()) {
      std::smatch m;
      if (std::regex_search(l, m, std::regex("listening on http://127\\.0\\.0\\.1:([0-9]+)/"))) port_ = std::stoi(m[1]);
    }
  }
  void start_sim(const std::string& name) {
    sim_ = std::make_unique<test::Process>(
        std::vector<std::string>{RELNWM_BINARY, "sim", "serve-dds", "--config", config_}, dir_.file(name + ".err"));
    EXPECT_TRUE(sim_->wait_for_line("sim serve-dds: world seed", 60s)) << slurp(dir_.file(name + ".err"));
  }
  static std::string slurp(const std::string& f) {
    std::ifstream in(f);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  }
  test::Reply call(const std::string& method, const std::string& target, test::Headers h = {}) {
    test::HttpConn c(port_);
    h.emplace_back("Authorization", std::string("Bearer ") + kToken);
    if (!lease_.empty()) h.emplace_back("X-Relnwm-Lease", lease_);
    return c.request(method, target, "", h);
  }
  Json state() { return call("GET", "/api/v1/state").json(); }
  void take_control() {
    lease_ = call("POST", "/api/v1/control").json()["lease"].get<std::string>();
  }
  template <class F>
  bool until(F f, std::chrono::duration<double> timeout, std::chrono::milliseconds every = 50ms) {
    const auto end = Clock::now() + timeout;
    while (Clock::now() < end) {
      if (f()) return true;
      std::this_thread::sleep_for(every);
    }
    return f();
  }
  int domain() const { return domain_; }
  int port() const { return port_; }
  test::Process& sim() { return *sim_; }
  test::Process& serve() { return *serve_; }
  std::string serve_err() const { return slurp(dir_.file("serve.err")); }
  const test::TempDir& dir() const { return dir_; }

 private:
  test::TempDir dir_;
  int domain_;
  std::string config_, lease_;
  int port_ = 0;
  std::unique_ptr<test::Process> sim_, serve_;
};

TEST(ServeDds, ReachesAGoalOverDds) {
  DdsPair p;
  ASSERT_TRUE(p.until([&] { return p.state()["link"]["ok"] == true; }, 60s)) << p.state()["link"].dump();
  EXPECT_EQ(p.state()["link"]["kind"], "dds");
  p.take_control();
  const auto g = p.call("POST", "/api/v1/goal/sample?ahead_m=2.5");  // rendered by the server, same world
  ASSERT_EQ(g.status, 201) << g.body;
  const Json place = g.json()["place"];
  EXPECT_NEAR(place["x"].get<double>(), 2.5, 0.01);  // in the peer's odometry frame (its start pose)
  ASSERT_EQ(p.call("POST", "/api/v1/navigation/start").status, 200);
  Json s;
  ASSERT_TRUE(p.until([&] {
    p.call("POST", "/api/v1/control");  // renew the lease
    s = p.state();
    return s["mode"] != "navigating";
  }, 180s, 500ms)) << s.dump();
  EXPECT_EQ(s["mode"], "arrived") << s["reason"];
  const double d = std::hypot(s["pose"]["x"].get<double>() - place["x"].get<double>(),
                              s["pose"]["y"].get<double>() - place["y"].get<double>());
  EXPECT_LE(d, 1.0) << s["pose"].dump();  // the success radius of `relnwm eval navigate`
  EXPECT_GT(s["link"]["loco"]["velocity_commands"].get<int>(), 20);
  EXPECT_GT(s["plans"].get<int>(), 0);
}

TEST(ServeDds, AKilledPeerStopsTheRobotAndAnOperatorRecovers) {
  DdsPair p;
  ASSERT_TRUE(p.until([&] { return p.state()["link"]["ok"] == true; }, 60s)) << p.state()["link"].dump();
  p.take_control();
  ASSERT_EQ(p.call("POST", "/api/v1/goal/sample?min_m=3&max_m=6").status, 201);
  ASSERT_EQ(p.call("POST", "/api/v1/navigation/start").status, 200);
  ASSERT_TRUE(p.until([&] { return p.state()["link"]["loco"]["velocity_commands"].get<int>() > 10; }, 60s));

  // Bad samples on the camera topic change nothing.
  {
    robot::dds::Participant pp({p.domain(), robot::dds::read_cyclone_config(kLoopback)});
    robot::dds::Writer<sensor_msgs_msg_dds__CompressedImage_> w(pp, sensor_msgs_msg_dds__CompressedImage__desc,
                                                                "rt/camera/image_raw/compressed", {.reliable = true});
    ASSERT_TRUE(w.wait_matched(20s));
    // not an image (a few times: the reader keeps only the newest sample, a camera frame may replace
    // one before it is taken); over camera.max_bytes (8 MB)
    for (std::size_t n : {std::size_t{64}, std::size_t{64}, std::size_t{64}, std::size_t{64}, std::size_t{9u << 20}}) {
      std::this_thread::sleep_for(30ms);
      std::vector<std::uint8_t> junk(n, 0x5a);
      sensor_msgs_msg_dds__CompressedImage_ m{};
      m.header.frame_id = const_cast<char*>("camera");
      m.format = const_cast<char*>("jpeg");
      m.data = {static_cast<std::uint32_t>(n), static_cast<std::uint32_t>(n), junk.data(), false};
      w.write(m);
    }
    // The junk is dropped and counted (the 9 MB one may not even arrive: the camera reader is
    // best-effort, as for any sensor stream); frames go on.
    ASSERT_TRUE(p.until([&] { return p.state()["link"]["camera"]["dropped"].get<int>() >= 1; }, 10s))
        << p.state()["link"].dump() << "\n" << p.serve_err();
    const int frames = p.state()["link"]["camera"]["frames"].get<int>();
    ASSERT_TRUE(p.until([&] { return p.state()["link"]["camera"]["frames"].get<int>() > frames + 5; }, 10s));
    EXPECT_EQ(p.call("GET", "/healthz").status, 200);
    EXPECT_EQ(p.state()["mode"], "navigating");
  }

  // The peer dies: within a second the server says so; the navigator is in fault soon after.
  p.sim().signal(SIGKILL);
  const auto killed = Clock::now();
  ASSERT_TRUE(p.until([&] { return !p.state()["link"]["fault"].is_null(); }, 3s));
  EXPECT_LT(since(killed), 1.0);
  EXPECT_NE(p.state()["link"]["fault"].get<std::string>().find("odometry: none for"), std::string::npos);
  ASSERT_TRUE(p.until([&] { return p.state()["mode"] == "fault"; }, 3s)) << p.state().dump();
  EXPECT_NE(p.state()["reason"].get<std::string>().find("robot link: "), std::string::npos) << p.state()["reason"];
  const auto refused = p.call("POST", "/api/v1/navigation/start");
  EXPECT_EQ(refused.status, 409) << refused.body;
  EXPECT_NE(refused.body.find("odometry"), std::string::npos) << refused.body;

  // It comes back; nothing moves until the operator says so.
  p.start_sim("sim2");
  ASSERT_TRUE(p.until([&] {
    const Json f = p.state()["link"]["fault"];
    return f.is_null() || f.get<std::string>().find("odometry") == std::string::npos;
  }, 60s)) << p.state()["link"].dump();
  EXPECT_EQ(p.state()["mode"], "fault");
  const int before = p.state()["link"]["loco"]["velocity_commands"].get<int>();
  std::this_thread::sleep_for(500ms);
  EXPECT_EQ(p.state()["link"]["loco"]["velocity_commands"].get<int>(), before);
  const auto resumed = p.call("POST", "/api/v1/navigation/start");
  ASSERT_EQ(resumed.status, 200) << resumed.body;
  EXPECT_TRUE(p.state()["link"]["fault"].is_null()) << p.state()["link"].dump() << "\n" << p.serve_err();
  ASSERT_TRUE(p.until([&] { return p.state()["link"]["loco"]["velocity_commands"].get<int>() > before + 10; }, 60s))
      << p.state()["mode"] << " " << p.state()["reason"] << " " << p.state()["link"].dump() << "\n" << p.serve_err();

  // SIGTERM while driving: the robot is stopped first (StopMove within 0.2 s: before the HTTP server
  // begins its graceful stop), the process ends within 5 s, and the last word to the robot is StopMove.
  robot::dds::Participant pp({p.domain(), robot::dds::read_cyclone_config(kLoopback)});
  std::mutex mu;
  std::vector<std::pair<test::Clock::time_point, std::string>> seen;
  robot::dds::Subscription<unitree_api_msg_dds__Request_> requests(
      pp, unitree_api_msg_dds__Request__desc, "rt/api/sport/request", {.reliable = true, .depth = 100},
      [&](const unitree_api_msg_dds__Request_& r) {
        std::lock_guard l(mu);
        seen.emplace_back(test::Clock::now(), r.parameter);
      });
  ASSERT_TRUE(p.until([&] {
    std::lock_guard l(mu);
    return seen.size() > 5;
  }, 20s));
  // a viewer that never reads: the HTTP server's graceful stop waits for it (shutdown_timeout_s),
  // which must not delay the robot's stop
  test::WsClient viewer(p.port());
  viewer.send(Json{{"token", kToken}}.dump());
  std::this_thread::sleep_for(500ms);
  const std::string stop = robot::dds::LocoClient::velocity_parameter(0, 0, 0, 1.0);
  const auto sent = test::Clock::now();
  p.serve().signal(SIGTERM);
  EXPECT_EQ(p.serve().wait(20s), 0) << p.serve_err();
  EXPECT_LT(test::seconds_since(sent), 5.0) << "exit after SIGTERM";
  std::this_thread::sleep_for(300ms);
  std::lock_guard l(mu);
  EXPECT_EQ(seen.back().second, stop);
  const auto first_stop = std::find_if(seen.begin(), seen.end(), [&](const auto& e) { return e.first >= sent && e.second == stop; });
  ASSERT_NE(first_stop, seen.end());
  EXPECT_LT(std::chrono::duration<double>(first_stop->first - sent).count(), 0.2) << "StopMove after SIGTERM";
}

}  // namespace
}  // namespace relnwm
