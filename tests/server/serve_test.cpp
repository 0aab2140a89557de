// `relnwm serve` end to end: the real binary on an ephemeral loopback port (the embedded
// simulator, a small random encoder and a random world model made by the binary itself: not a
// trained model), driven by real HTTP and WebSocket clients (tests/server/http/test_client.hpp).
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <regex>
#include <set>

#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "tests/server/cli_util.hpp"
#include "tests/server/http/test_client.hpp"
#include "tests/server/http/throttled_proxy.hpp"

namespace relnwm {
namespace {

using test::Headers;
using test::HttpConn;
using test::Json;
using test::poll;
using test::Reply;
using test::WsClient;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

constexpr const char* kToken = "serve-test-token-0123456789";

// The small encoder and the random model, made once for every test.
struct Models {
  test::TempDir dir;
  std::string encoder, model;
  Models() {
    encoder = small_weights(dir, 1);  // id dinov3_vits16_random_seed1, embed 32
    std::ofstream(dir.file("model.json")) << R"({"state_dim": 32, "dim": 32, "heads": 2, "depth": 1,
                                                "encoder_id": "dinov3_vits16_random_seed1"})";
    model = dir.file("model.safetensors");
    const auto r = run("model init --out " + model + " --config " + dir.file("model.json"));
    EXPECT_EQ(r.code, 0) << r.err;
  }
};
const Models& models() {
  static Models m;
  return m;
}

/// The server process: started with a config, stopped with SIGTERM by the destructor.
class Serve {
 public:
  explicit Serve(const Json& overrides = Json::object(), std::vector<std::string> extra_args = {"--token", kToken},
                 std::vector<std::string> env = {}) {
    Json cfg = {{"mode", "sim"},
                {"model", models().model},
                {"encoder_weights", models().encoder},
                {"token_file", dir_.file("token")},
                {"http", {{"static_dir", std::string(RELNWM_SOURCE_DIR) + "/web"}, {"threads", 3}}},
                // plans from the first look-around: the memory's exploration has its own test
                {"navigator", {{"planner", {{"samples", 16}, {"iterations", 1}}}, {"threads", 1}, {"memory", {{"enabled", false}}}}},
                {"plan_threads", 1},
                {"sim", {{"seed", 3}}}};
    cfg.merge_patch(overrides);
    std::ofstream(dir_.file("config.json")) << cfg.dump(2);
    std::vector<std::string> args = {RELNWM_BINARY, "serve", "--config", dir_.file("config.json"), "--port", "0"};
    args.insert(args.end(), extra_args.begin(), extra_args.end());
    int out[2];
    EXPECT_EQ(pipe(out), 0);
    pid_ = fork();
    if (pid_ == 0) {
      dup2(out[1], 1);
      const int err = open(dir_.file("stderr").c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      dup2(err, 2);
      close(out[0]);
      for (const auto& e : env) putenv(const_cast<char*>(e.c_str()));
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(out[1]);
    out_ = out[0];
    // read stdout until the listening line (or the process ends)
    const std::regex listening("listening on http://127\\.0\\.0\\.1:([0-9]+)/");
    const auto end = test::Clock::now() + 60s;
    std::smatch m;
    while (test::Clock::now() < end) {
      pollfd p{out_, POLLIN, 0};
      if (::poll(&p, 1, 200) <= 0) continue;
      char buf[4096];
      const ssize_t n = read(out_, buf, sizeof buf);
      if (n <= 0) break;
      stdout_.append(buf, static_cast<std::size_t>(n));
      if (std::regex_search(stdout_, m, listening)) {
        port_ = std::stoi(m[1]);
        return;
      }
    }
    ADD_FAILURE() << "relnwm serve did not start; stdout:\n" << stdout_ << "\nstderr:\n" << slurp(dir_.file("stderr"));
  }
  ~Serve() { stop(); }

  /// SIGTERM, then the exit code (SIGKILL after 15 s: a failure).
  int stop() {
    if (pid_ > 0) kill(pid_, SIGTERM);
    return wait_exit();
  }
  /// The exit code once the server ends by itself (SIGKILL after 15 s: a failure).
  int wait_exit() {
    if (pid_ <= 0) return code_;
    int status = 0;
    for (int i = 0; i < 1500 && waitpid(pid_, &status, WNOHANG) == 0; ++i) usleep(10000);
    if (waitpid(pid_, &status, WNOHANG) == 0) {
      kill(pid_, SIGKILL);
      waitpid(pid_, &status, 0);
      ADD_FAILURE() << "relnwm serve did not stop within 15 s";
    }
    char buf[4096];
    for (ssize_t n; (n = read(out_, buf, sizeof buf)) > 0;) stdout_.append(buf, static_cast<std::size_t>(n));
    close(out_);
    pid_ = -1;
    code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    return code_;
  }

  int port() const { return port_; }
  pid_t pid() const { return pid_; }
  const std::string& out() const { return stdout_; }
  std::string err() const { return slurp(dir_.file("stderr")); }
  const test::TempDir& dir() const { return dir_; }

  Reply call(const std::string& method, const std::string& target, const std::string& body = "", Headers headers = {},
             bool token = true) {
    HttpConn c(port_);
    if (token) headers.emplace_back("Authorization", std::string("Bearer ") + kToken);
    return c.request(method, target, body, headers);
  }
  Reply get(const std::string& target) { return call("GET", target); }
  Json state() {
    const auto r = get("/api/v1/state");
    EXPECT_EQ(r.status, 200) << r.body;
    return Json::parse(r.body);
  }
  bool healthy() { return test::get(port_, "/healthz").status == 200; }
  /// The newest camera frame (JPEG), polling until there is one.
  std::string camera() {
    Reply r;
    EXPECT_TRUE(poll([&] { return (r = get("/api/v1/camera.jpg")).status == 200; }, 20s)) << r.body;
    return r.body;
  }

 private:
  test::TempDir dir_;
  pid_t pid_ = -1;
  int out_ = -1;
  int port_ = 0;
  int code_ = -1;
  std::string stdout_;
};

// The reply to command `id` among a socket's messages (null while none).
Json ws_reply(const std::vector<WsClient::Msg>& ms, int id) {
  for (const auto& m : ms)
    if (!m.binary) {
      const Json j = Json::parse(m.data);
      if (j.value("type", "") == "reply" && j["id"] == id) return j;
    }
  return nullptr;
}

std::string jpeg_header_ok(const std::string& b) { return b.substr(0, 2) == "\xff\xd8" ? "jpeg" : "not jpeg"; }

std::string multipart(const std::vector<std::tuple<std::string, std::string, std::string>>& parts,
                      const std::string& boundary = "relnwmtestboundary") {
  std::string body;
  for (const auto& [name, type, data] : parts) {
    body += "--" + boundary + "\r\nContent-Disposition: form-data; name=\"" + name + "\"";
    if (!type.empty()) body += "; filename=\"" + name + ".bin\"\r\nContent-Type: " + type;
    body += "\r\n\r\n" + data + "\r\n";
  }
  return body + "--" + boundary + "--\r\n";
}
Headers multipart_headers() { return {{"Content-Type", "multipart/form-data; boundary=relnwmtestboundary"}}; }

TEST(Serve, StartsPrintsTheUrlAndStopsOnSigterm) {
  Serve s;
  ASSERT_GT(s.port(), 0);
  EXPECT_TRUE(s.healthy());
  EXPECT_NE(s.out().find("control token from --token"), std::string::npos) << s.out();
  EXPECT_EQ(s.out().find(kToken), std::string::npos) << "a given token is never printed";
  EXPECT_EQ(s.stop(), 0) << s.err();
  EXPECT_NE(s.out().find("serve: stopped"), std::string::npos) << s.out();
}

// A process-directed signal goes to any thread that does not block it, and the threads a library
// starts at load (OpenBLAS's pool) do not: one that lands there while the main thread is not yet
// waiting must still stop the server cleanly, never take the default action.
TEST(Serve, StopsCleanlyOnASigtermThatReachesALibraryThread) {
  Serve s;
  ASSERT_GT(s.port(), 0);
  pid_t target = 0;
  for (const auto& e : fs::directory_iterator("/proc/" + std::to_string(s.pid()) + "/task")) {
    const pid_t tid = static_cast<pid_t>(std::stol(e.path().filename().string()));
    if (tid == s.pid()) continue;
    std::ifstream status(e.path() / "status");
    for (std::string line; std::getline(status, line);)
      if (line.rfind("SigBlk:", 0) == 0 && (std::stoull(line.substr(7), nullptr, 16) & (1ull << (SIGTERM - 1))) == 0)
        target = tid;
  }
  if (target == 0) GTEST_SKIP() << "every thread of relnwm serve blocks SIGTERM here";
  ASSERT_EQ(syscall(SYS_tgkill, s.pid(), target, SIGTERM), 0);
  EXPECT_EQ(s.wait_exit(), 0) << s.err();
  EXPECT_NE(s.out().find("serve: stopped"), std::string::npos) << s.out();
}

// A generated token is kept (0600) and never written to a log stream: stdout here is a pipe, as under
// journald or docker, so the token is read from its file.
TEST(Serve, GeneratesATokenOnceKeepsItAndNeverLogsIt) {
  std::string token;
  test::TempDir home;
  const std::string xdg = "XDG_STATE_HOME=" + home.path().string(), no_env = "RELNWM_TOKEN=";
  const std::string file = home.path().string() + "/relnwm/token";
  {
    Serve s(Json{{"token_file", ""}}, {}, {xdg, no_env});
    EXPECT_NE(s.out().find("generated a control token, kept in " + file + " (mode 0600; not printed"), std::string::npos)
        << s.out();
    std::ifstream(file) >> token;
    ASSERT_EQ(token.size(), 32u);
    EXPECT_EQ(s.out().find(token), std::string::npos) << "the token reached a log stream:\n" << s.out();
    EXPECT_EQ(s.err().find(token), std::string::npos) << "the token reached a log stream:\n" << s.err();
    EXPECT_NE(s.out().find("#token=<token>"), std::string::npos) << s.out();
    EXPECT_EQ(fs::status(file).permissions() & fs::perms::all, fs::perms::owner_read | fs::perms::owner_write);
    HttpConn c(s.port());
    EXPECT_EQ(c.request("GET", "/api/v1/state", "", {{"Authorization", "Bearer " + token}}).status, 200);
  }
  Serve again(Json{{"token_file", ""}}, {}, {xdg, no_env});
  EXPECT_EQ(again.out().find(token), std::string::npos) << again.out();
  EXPECT_NE(again.out().find("control token from " + file), std::string::npos) << again.out();
  HttpConn c(again.port());
  EXPECT_EQ(c.request("GET", "/api/v1/state", "", {{"Authorization", "Bearer " + token}}).status, 200);
}

TEST(Serve, RefusesAShortOrExposedToken) {
  test::TempDir d;
  const auto short_flag = run("serve --port 0 --token short-token");
  EXPECT_EQ(short_flag.code, 1);
  EXPECT_NE(short_flag.err.find("--token: the control token must be at least 16 characters"), std::string::npos)
      << short_flag.err;
  std::ofstream(d.file("token")) << "0123456789abcdef0123\n";
  fs::permissions(d.file("token"), fs::perms::owner_read | fs::perms::owner_write | fs::perms::others_read,
                  fs::perm_options::replace);
  std::ofstream(d.file("c.json")) << Json{{"model", models().model}, {"encoder_weights", models().encoder},
                                          {"token_file", d.file("token")}}.dump();
  ::unsetenv("RELNWM_TOKEN");
  const auto exposed = run("serve --config " + d.file("c.json") + " --port 0");
  EXPECT_EQ(exposed.code, 1);
  EXPECT_NE(exposed.err.find("open to group or others (mode 0604); refusing it (chmod 600"), std::string::npos)
      << exposed.err;
}

TEST(Serve, RefusesAModelOfAnotherEncoder) {
  test::TempDir d;
  std::ofstream(d.file("c.json")) << Json{{"model", models().model}}.dump();  // default encoder: ViT-S seed 0
  const auto r = run("serve --config " + d.file("c.json") + " --port 0 --token " + kToken);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("dinov3_vits16_random_seed1"), std::string::npos) << r.err;
  std::ofstream(d.file("bad.json")) << R"({"model": "m", "navigatr": {}})";
  const auto u = run("serve --config " + d.file("bad.json") + " --port 0");
  EXPECT_NE(u.code, 0);
  EXPECT_NE(u.err.find("navigatr"), std::string::npos) << u.err;
}

TEST(Serve, GoalsNavigationAndThePlan) {
  Serve s;
  const std::string frame = s.camera();
  EXPECT_EQ(jpeg_header_ok(frame), "jpeg");
  const Json st0 = s.state();
  EXPECT_EQ(st0["mode"], "idle");
  EXPECT_EQ(st0["link"]["kind"], "sim");
  EXPECT_EQ(st0["goal"]["id"], nullptr);
  EXPECT_EQ(s.call("POST", "/api/v1/navigation/start").status, 409) << "no goal yet";

  // a raw PNG body, and a multipart upload stored but not activated
  const std::string room = slurp(kRoom);
  const auto up = s.call("POST", "/api/v1/goal", room, {{"Content-Type", "image/png"}});
  ASSERT_EQ(up.status, 201) << up.body;
  const Json g1 = up.json();
  EXPECT_EQ(g1["format"], "png");
  EXPECT_EQ(g1["width"], 512);  // the 640 x 480 photo is kept shrunk to goals.max_side
  EXPECT_EQ(g1["height"], 384);
  EXPECT_EQ(g1["active"], true);
  const auto up2 = s.call("POST", "/api/v1/goal?activate=false", multipart({{"image", "image/jpeg", frame}}),
                          multipart_headers());
  ASSERT_EQ(up2.status, 201) << up2.body;
  EXPECT_EQ(up2.json()["active"], false);
  const auto list = s.get("/api/v1/goals").json();
  ASSERT_EQ(list["goals"].size(), 2u);
  EXPECT_EQ(list["active"], g1["id"]);
  const auto thumb = s.get(g1["thumbnail_url"]);
  EXPECT_EQ(thumb.status, 200);
  EXPECT_EQ(thumb.headers.at("content-type"), "image/jpeg");
  EXPECT_EQ(s.get(g1["image_url"]).status, 200);
  EXPECT_EQ(s.get("/api/v1/goals/g99/thumbnail.jpg").status, 404);

  const auto start = s.call("POST", "/api/v1/navigation/start");
  ASSERT_EQ(start.status, 200) << start.body;
  Reply plan;
  ASSERT_TRUE(poll([&] { return (plan = s.get("/api/v1/plan")).status == 200; }, 60s)) << plan.body;
  const Json p = plan.json();
  EXPECT_EQ(p["frame"], "odom");
  EXPECT_EQ(p["candidates"].size(), 16u);
  EXPECT_EQ(p["trajectory"].size(), 8u);
  EXPECT_FALSE(p["waypoints"].empty());
  EXPECT_GT(p["timings"]["plan_ms"].get<double>(), 0);
  // the robot moves along its waypoints: the driven path grows
  ASSERT_TRUE(poll([&] { return s.state()["path"].size() >= 2; }, 30s)) << s.state().dump();
  const Json st = s.state();
  EXPECT_EQ(st["mode"], "navigating") << st.dump();
  EXPECT_EQ(st["goal"]["id"], g1["id"]);
  EXPECT_FALSE(st["energy_history"].empty());
  // how plans keep up: in the state, the plan and /metrics
  for (const char* key : {"planning", "plan_interval_s", "plan_latency_s", "frame_age_s", "committed_steps", "planner_behind",
                          "plan_extensions", "navigating_s", "still_ratio"})
    EXPECT_TRUE(st["realtime"].contains(key)) << key << " in " << st.dump();
  EXPECT_GT(p["latency_s"].get<double>(), 0.0);
  EXPECT_TRUE(p.contains("committed_steps"));

  EXPECT_EQ(s.call("POST", "/api/v1/navigation/pause").json()["mode"], "paused");
  EXPECT_EQ(s.call("POST", "/api/v1/navigation/resume").json()["mode"], "navigating");
  // deleting the active goal stops the robot
  const std::string id1 = g1["id"], id2 = up2.json()["id"];
  const auto del = s.call("DELETE", "/api/v1/goals/" + id1);
  EXPECT_EQ(del.status, 204) << del.body;
  const Json after = s.state();
  EXPECT_EQ(after["mode"], "stopped");
  EXPECT_EQ(after["goal"]["id"], nullptr);
  EXPECT_EQ(s.call("DELETE", "/api/v1/goals/" + id1).status, 404);
  // a stored goal from the gallery
  const auto act = s.call("POST", "/api/v1/goals/" + id2 + "/activate");
  ASSERT_EQ(act.status, 200) << act.body;
  EXPECT_EQ(act.json()["active"], true);
  EXPECT_EQ(s.get("/api/v1/goals").json()["active"], id2);
  EXPECT_EQ(s.call("DELETE", "/api/v1/goals/" + id2).status, 204);
  EXPECT_TRUE(s.get("/api/v1/goals").json()["goals"].empty());

  // a view the simulator renders 2-5 m away, with its place
  const auto sample = s.call("POST", "/api/v1/goal/sample");
  ASSERT_EQ(sample.status, 201) << sample.body;
  EXPECT_EQ(sample.json()["source"], "sim");
  const Json place = sample.json()["place"], pose = s.state()["pose"];
  const double d = std::hypot(place["x"].get<double>() - pose["x"].get<double>(), place["y"].get<double>() - pose["y"].get<double>());
  EXPECT_LE(d, 5.01) << sample.body;
  EXPECT_EQ(s.call("POST", "/api/v1/goal/sample?min_m=abc").status, 400);
  EXPECT_EQ(s.call("POST", "/api/v1/goal/sample?min_m=900&max_m=1000").status, 409);

  // from the camera: the current view, so the navigator arrives at once
  const auto cam = s.call("POST", "/api/v1/goal/from-camera");
  ASSERT_EQ(cam.status, 201) << cam.body;
  EXPECT_EQ(cam.json()["source"], "camera");
  const auto metrics = s.get("/metrics");
  EXPECT_NE(metrics.body.find("relnwm_plan_seconds_bucket"), std::string::npos);
  EXPECT_NE(metrics.body.find("relnwm_camera_frames_total"), std::string::npos);
  // every navigator transition is counted and logged
  for (const char* event : {"started", "paused", "resumed", "stopped"})
    EXPECT_NE(metrics.body.find(std::string("relnwm_navigator_events_total{event=\"") + event + "\"} 1"), std::string::npos)
        << event << "\n" << metrics.body;
  for (const char* name : {"relnwm_plan_interval_seconds", "relnwm_plan_latency_seconds", "relnwm_plan_frame_age_seconds",
                           "relnwm_navigating_still_ratio", "relnwm_planner_behind"})
    EXPECT_NE(metrics.body.find(name), std::string::npos) << name;
  EXPECT_EQ(s.stop(), 0) << s.err();
  const std::string log = s.err();
  EXPECT_NE(log.find("event=navigator transition=started"), std::string::npos) << log;
  EXPECT_NE(log.find("event=navigator transition=stopped mode=stopped reason=\"goal cleared"), std::string::npos) << log;
}

TEST(Serve, EstopLatchesForAnyClientAndIsReleasedByTheController) {
  Serve s;
  s.camera();
  ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 201);
  const auto lease = s.call("POST", "/api/v1/control", R"({"name": "alice"})").json()["lease"].get<std::string>();
  ASSERT_EQ(s.call("POST", "/api/v1/navigation/start", "", {{"X-Relnwm-Lease", lease}}).status, 200);
  // bob holds no lease and may still stop the robot
  const auto e = s.call("POST", "/api/v1/estop");
  ASSERT_EQ(e.status, 200) << e.body;
  EXPECT_EQ(e.json()["estop"], true);
  EXPECT_EQ(e.json()["mode"], "stopped");
  const auto refused = s.call("POST", "/api/v1/navigation/start", "", {{"X-Relnwm-Lease", lease}});
  EXPECT_EQ(refused.status, 409);
  EXPECT_NE(refused.json()["detail"].get<std::string>().find("e-stop"), std::string::npos) << refused.body;
  EXPECT_EQ(s.call("POST", "/api/v1/estop/release").status, 409) << "release needs the lock";
  const auto rel = s.call("POST", "/api/v1/estop/release", "", {{"X-Relnwm-Lease", lease}});
  ASSERT_EQ(rel.status, 200) << rel.body;
  EXPECT_EQ(rel.json()["estop"], false);
  EXPECT_EQ(s.call("POST", "/api/v1/navigation/start", "", {{"X-Relnwm-Lease", lease}}).status, 200);
  EXPECT_NE(s.get("/metrics").body.find("relnwm_estops_total 1"), std::string::npos);
}

// Driving by hand over HTTP (scripts; the UI drives over the WebSocket, tests/web/e2e.test.mjs):
// the velocity within the limits, the dead-man, the lock, hostile bodies, the e-stop.
TEST(Serve, DrivingByHandOverHttpHoldsForTheDeadManUnderTheLock) {
  Serve s;
  s.camera();
  auto drive = [&](const std::string& body, Headers h = {}) { return s.call("POST", "/api/v1/drive", body, h); };
  const auto r = drive(R"({"omega": 9})");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.json()["drive"]["omega"], 1.0) << "clamped to max_yaw_rate_rps";
  EXPECT_EQ(r.json()["drive"]["hold_s"], 0.3);
  EXPECT_TRUE(s.state()["drive"]["active"]);
  ASSERT_TRUE(poll([&] { return !s.state()["drive"]["active"].get<bool>(); }, 2s));
  EXPECT_NE(s.state()["drive"]["ended"].get<std::string>().find("dead-man"), std::string::npos) << s.state()["drive"];
  // hostile or mistaken bodies: refused, nothing moves
  EXPECT_EQ(drive(R"({"vx": "fast"})").status, 400);
  EXPECT_EQ(drive(R"({"vx": 1e999})").status, 400);
  EXPECT_EQ(drive(R"({"speed": 1})").status, 400);
  EXPECT_EQ(drive("{nope").status, 400);
  EXPECT_EQ(drive("[1, 2]").status, 400);
  EXPECT_FALSE(s.state()["drive"]["active"]);
  // under the lock: alice drives, bob cannot, anyone may stop it
  const auto lease = s.call("POST", "/api/v1/control", R"({"name": "alice"})").json()["lease"].get<std::string>();
  EXPECT_EQ(drive(R"({"vx": 0.2})").status, 409);
  ASSERT_EQ(drive(R"({"vx": 0.2})", {{"X-Relnwm-Lease", lease}}).status, 200);
  EXPECT_EQ(s.state()["drive"]["velocity"]["vx"], 0.2);
  ASSERT_EQ(s.call("POST", "/api/v1/drive/stop").status, 200);
  EXPECT_FALSE(s.state()["drive"]["active"]);
  EXPECT_EQ(s.state()["drive"]["ended"], "stopped by the operator");
  // the e-stop ends driving and refuses it until released
  ASSERT_EQ(drive(R"({"vx": 0.2})", {{"X-Relnwm-Lease", lease}}).status, 200);
  ASSERT_EQ(s.call("POST", "/api/v1/estop").status, 200);
  EXPECT_FALSE(s.state()["drive"]["active"]);
  const auto refused = drive(R"({"vx": 0.2})", {{"X-Relnwm-Lease", lease}});
  EXPECT_EQ(refused.status, 409);
  EXPECT_NE(refused.json()["detail"].get<std::string>().find("e-stop"), std::string::npos) << refused.body;
  EXPECT_NE(s.get("/metrics").body.find("relnwm_drive_commands_total 3"), std::string::npos);
}

// Every frame a reader indexes in a recording's trajectories exists and decodes; the split lists them.
int check_recording(const std::string& path, const std::string& split = "train") {
  const auto ds = robot::GnmDataset::open(path);
  EXPECT_EQ(ds.info().frame_rate_hz, 4.0);
  const auto names = ds.split(split);
  EXPECT_EQ(names, ds.trajectories());
  int frames = 0;
  for (const auto& n : names) {
    const auto t = ds.trajectory(n);
    for (int i = 0; i < t.frames; ++i) {
      const std::string f = slurp(t.frame_path(i));
      EXPECT_NO_THROW(robot::decode_image({reinterpret_cast<const std::uint8_t*>(f.data()), f.size()}, t.frame_path(i)));
    }
    frames += t.frames;
  }
  return frames;
}

// Recording (issue 18): on request, camera frames at the model's 4 Hz with their poses as a
// GNM-layout dataset (rotating into a new trajectory every recorder.trajectory_frames), a JSON-lines
// log of the drive commands, plans and frames; `relnwm dataset encode` and `relnwm eval trajectory`
// read it as it is; a server killed with SIGKILL mid-recording leaves it readable.
TEST(Serve, RecordsARunAsADatasetThatSurvivesSigkill) {
  test::TempDir rec;
  Serve s(Json{{"recorder", {{"dir", rec.path().string()}, {"trajectory_frames", 16}}}});
  s.camera();
  EXPECT_EQ(s.state()["recording"]["active"], false);
  const auto r = s.call("POST", "/api/v1/recording/start");
  ASSERT_EQ(r.status, 200) << r.body;
  const std::string path = r.json()["path"];
  EXPECT_EQ(s.call("POST", "/api/v1/recording/start").status, 409) << "one at a time";
  for (int i = 0; i < 30; ++i) {  // 3 s of turning by hand
    s.call("POST", "/api/v1/drive", R"({"omega": 0.5})");
    std::this_thread::sleep_for(100ms);
  }
  ASSERT_TRUE(poll([&] { return s.state()["recording"]["frames"].get<int>() >= 36; }, 30s)) << s.state()["recording"];
  const auto stopped = s.call("POST", "/api/v1/recording/stop");
  ASSERT_EQ(stopped.status, 200);
  EXPECT_EQ(stopped.json()["active"], false);
  const int frames = stopped.json()["frames"];
  EXPECT_EQ(check_recording(path), frames);
  EXPECT_GE(robot::GnmDataset::open(path).trajectories().size(), 3u) << "16 frames per trajectory";
  // the log: every frame, the drive commands, start and end
  std::ifstream log(path + "/relnwm_log.jsonl");
  std::map<std::string, int> kinds;
  for (std::string line; std::getline(log, line);) ++kinds[Json::parse(line)["kind"].get<std::string>()];
  EXPECT_EQ(kinds["frame"], frames);
  EXPECT_GE(kinds["drive"], 20);
  EXPECT_EQ(kinds["recording_started"], 1);
  EXPECT_EQ(kinds["recording_ended"], 1);
  // the training and evaluation commands take it as it is
  const auto enc = run("dataset encode --data " + path + " --weights " + models().encoder + " --out " + rec.file("cache"));
  EXPECT_EQ(enc.code, 0) << enc.err;
  const auto ev = run("eval trajectory --data " + path + " --model " + models().model + " --weights " + models().encoder +
                      " --split train --json " + rec.file("eval.json"));
  ASSERT_EQ(ev.code, 0) << ev.err;
  EXPECT_GE(Json::parse(slurp(rec.file("eval.json")))["samples"].size(), 2u) << "a sample per full 16-frame trajectory";

  // killed mid-recording: readable up to its last complete frame
  const auto again = s.call("POST", "/api/v1/recording/start");
  ASSERT_EQ(again.status, 200) << again.body;
  const std::string path2 = again.json()["path"];
  ASSERT_NE(path2, path);
  ASSERT_TRUE(poll([&] { return s.state()["recording"]["frames"].get<int>() >= 10; }, 30s));
  kill(s.pid(), SIGKILL);
  s.wait_exit();
  EXPECT_GE(check_recording(path2), 10);
  EXPECT_EQ(check_recording(path), frames) << "the first recording is untouched";
}

// `relnwm replay` (mode replay): a recording of a navigated run played back: the link is the
// recording (its poses, its frames as the camera), its plans stream at their recorded times, and
// nothing moves: navigation and driving are refused.
TEST(Serve, ReplaysARecordingWithItsPlansAndMovesNothing) {
  test::TempDir rec;
  std::string path;
  robot::GnmPose first;
  {
    Serve s(Json{{"recorder", {{"dir", rec.path().string()}}}});
    s.camera();
    ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 201);
    const auto r = s.call("POST", "/api/v1/recording/start");
    ASSERT_EQ(r.status, 200) << r.body;
    path = r.json()["path"];
    ASSERT_EQ(s.call("POST", "/api/v1/navigation/start").status, 200);
    ASSERT_TRUE(poll([&] { return s.state()["plans"].get<int>() >= 2 && s.state()["recording"]["frames"].get<int>() >= 12; }, 60s))
        << s.state().dump();
    ASSERT_EQ(s.call("POST", "/api/v1/recording/stop").status, 200);
    const auto t = robot::GnmDataset::open(path).trajectory(robot::GnmDataset::open(path).trajectories()[0]);
    first = t.poses[0];
  }
  std::ifstream log(path + "/relnwm_log.jsonl");
  int plans = 0;
  for (std::string line; std::getline(log, line);) plans += Json::parse(line)["kind"] == "plan";
  ASSERT_GE(plans, 1) << "the recording holds the plans";

  Serve replay(Json{{"mode", "replay"}, {"replay", {{"recording", path}, {"speed", 2.0}}}});
  ASSERT_TRUE(poll([&] { return replay.state()["link"]["kind"] == "replay" && !replay.state()["pose"].is_null(); }, 20s));
  const Json st = replay.state();
  EXPECT_GE(st["link"]["frames"].get<int>(), 12);
  EXPECT_EQ(jpeg_header_ok(replay.camera()), "jpeg");
  ASSERT_TRUE(poll([&] { return replay.get("/api/v1/plan").status == 200; }, 30s)) << "the recorded plans stream";
  EXPECT_EQ(replay.get("/api/v1/plan").json()["replayed"], true);
  // the poses are the recording's: back at its first pose on a new lap
  ASSERT_TRUE(poll([&] {
    const Json p = replay.state()["pose"];
    return std::hypot(p["x"].get<double>() - first.x, p["y"].get<double>() - first.y) < 1e-6;
  }, 30s));
  // nothing moves
  ASSERT_EQ(replay.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 201);
  const auto start = replay.call("POST", "/api/v1/navigation/start");
  EXPECT_EQ(start.status, 409);
  EXPECT_NE(start.json()["detail"].get<std::string>().find("a replay moves nothing"), std::string::npos) << start.body;
  const auto drive = replay.call("POST", "/api/v1/drive", R"({"vx": 0.2})");
  EXPECT_EQ(drive.status, 409);
  EXPECT_NE(drive.json()["detail"].get<std::string>().find("a replay cannot be driven"), std::string::npos) << drive.body;
  EXPECT_EQ(replay.stop(), 0);
}

// The holder letting go of the lock while the robot navigates stops it (no dead-man is left).
TEST(Serve, ReleasingTheLockWhileNavigatingStopsTheRobot) {
  Serve s;
  s.camera();
  const auto lease = s.call("POST", "/api/v1/control", R"({"name": "alice"})").json()["lease"].get<std::string>();
  ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}, {"X-Relnwm-Lease", lease}}).status,
            201);
  ASSERT_EQ(s.call("POST", "/api/v1/navigation/start", "", {{"X-Relnwm-Lease", lease}}).status, 200);
  EXPECT_EQ(s.state()["mode"], "navigating");
  ASSERT_EQ(s.call("DELETE", "/api/v1/control", "", {{"X-Relnwm-Lease", lease}}).status, 204);
  const Json st = s.state();
  EXPECT_EQ(st["mode"], "stopped") << st.dump();
  EXPECT_NE(st["reason"].get<std::string>().find("control released"), std::string::npos) << st["reason"];
  EXPECT_FALSE(st["control"]["held"]);
}

TEST(Serve, OneControllerAtATimeAndALapsedLeaseStopsTheRobot) {
  Serve s(Json{{"control_lease_s", 2.0}});
  s.camera();
  const auto a = s.call("POST", "/api/v1/control", R"({"name": "alice"})");
  ASSERT_EQ(a.status, 200) << a.body;
  const std::string lease = a.json()["lease"];
  EXPECT_EQ(s.state()["control"]["holder"], "alice");
  const auto b = s.call("POST", "/api/v1/control", R"({"name": "bob"})");
  EXPECT_EQ(b.status, 409);
  EXPECT_NE(b.json()["detail"].get<std::string>().find("alice"), std::string::npos) << b.body;
  EXPECT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 409);
  EXPECT_EQ(s.call("POST", "/api/v1/control", R"({"name": "bob", "colour": 1})").status, 400);
  EXPECT_EQ(s.call("POST", "/api/v1/control", "{nope").status, 400);
  // hostile bodies: nesting far beyond the limit, a name whose 64-byte cut falls inside a character
  EXPECT_EQ(s.call("POST", "/api/v1/control", "{\"name\": " + std::string(100000, '[') + "}").status, 400);
  ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}, {"X-Relnwm-Lease", lease}}).status,
            201);
  ASSERT_EQ(s.call("POST", "/api/v1/navigation/start", "", {{"X-Relnwm-Lease", lease}}).status, 200);
  // alice's link goes away: no renewal, and the robot stops
  ASSERT_TRUE(poll([&] { return s.state()["mode"] == "stopped"; }, 20s)) << s.state().dump();
  EXPECT_NE(s.state()["reason"].get<std::string>().find("lease"), std::string::npos) << s.state()["reason"];
  EXPECT_FALSE(s.state()["control"]["held"]);
  // bob takes over by force while carol holds it; carol's name is cut at 64 bytes between characters
  const auto carol = s.call("POST", "/api/v1/control", "{\"name\": \"" + std::string(63, 'c') + "\xc3\xa9\"}");
  ASSERT_EQ(carol.status, 200) << carol.body;
  EXPECT_EQ(carol.json()["holder"], std::string(63, 'c'));
  EXPECT_EQ(s.state()["control"]["holder"], std::string(63, 'c'));  // the state dump stays printable
  const auto c = carol.json()["lease"].get<std::string>();
  const auto f = s.call("POST", "/api/v1/control", R"({"name": "bob", "force": true})");
  ASSERT_EQ(f.status, 200);
  EXPECT_EQ(s.call("POST", "/api/v1/navigation/stop", "", {{"X-Relnwm-Lease", c}}).status, 409);
  EXPECT_EQ(s.call("DELETE", "/api/v1/control", "", {{"X-Relnwm-Lease", c}}).status, 409);
  EXPECT_EQ(s.call("DELETE", "/api/v1/control", "", {{"X-Relnwm-Lease", f.json()["lease"]}}).status, 204);
  EXPECT_FALSE(s.state()["control"]["held"]);
}

TEST(Serve, BadInputIsRefusedAndTheServerKeepsServing) {
  Serve s;
  const std::string frame = s.camera();
  struct Case {
    std::string what, method, target, body;
    Headers headers;
    int status;
    bool token = true;
  };
  const std::vector<Case> cases = {
      {"truncated JPEG", "POST", "/api/v1/goal", frame.substr(0, frame.size() / 2), {{"Content-Type", "image/jpeg"}}, 400},
      {"0 bytes", "POST", "/api/v1/goal", "", {{"Content-Type", "image/jpeg"}}, 400},
      {"text sent as an image", "POST", "/api/v1/goal", "hello, I am not a picture", {{"Content-Type", "image/jpeg"}}, 400},
      {"text/plain body", "POST", "/api/v1/goal", "hello", {{"Content-Type", "text/plain"}}, 400},
      {"20000x20000 PNG", "POST", "/api/v1/goal", test::png_claiming(20000, 20000), {{"Content-Type", "image/png"}}, 400},
      {"multipart without a file", "POST", "/api/v1/goal", multipart({{"note", "", "hi"}}), multipart_headers(), 400},
      {"broken multipart", "POST", "/api/v1/goal", "--relnwmtestboundary\r\nnonsense", multipart_headers(), 400},
      {"malformed JSON", "POST", "/api/v1/control", "{\"name\": ", {{"Content-Type", "application/json"}}, 400},
      {"missing token", "GET", "/api/v1/state", "", {}, 401, false},
      {"wrong token", "GET", "/api/v1/state", "", {{"Authorization", "Bearer wrong-token-0123456789"}}, 401, false},
      {"missing token on a command", "POST", "/api/v1/navigation/start", "", {}, 401, false},
      {"traversal", "GET", "/../CMakeLists.txt", "", {}, 400, false},
      {"encoded traversal", "GET", "/%2e%2e/%2e%2e/etc/passwd", "", {}, 400, false},
      {"unknown route", "GET", "/api/v1/nothing", "", {}, 404},
      {"unknown static file", "GET", "/nothing.html", "", {}, 404, false},
      {"wrong method", "DELETE", "/api/v1/state", "", {}, 405},
      {"unknown goal", "POST", "/api/v1/goals/g42/activate", "", {}, 404},
      {"plan without multipart", "POST", "/api/v1/plan", "{}", {{"Content-Type", "application/json"}}, 400},
  };
  for (const auto& c : cases) {
    const Reply r = s.call(c.method, c.target, c.body, c.headers, c.token);
    EXPECT_EQ(r.status, c.status) << c.what << ": " << r.body;
    if (r.status >= 400 && c.status != 405 && r.headers.count("content-type") &&
        r.headers.at("content-type") == "application/json") {
      const Json j = Json::parse(r.body);
      EXPECT_TRUE(j.contains("error") && j.contains("detail")) << c.what << ": " << r.body;
    }
    EXPECT_TRUE(s.healthy()) << "after " << c.what;
  }
  {  // an oversized body: refused from its Content-Length, before it is sent
    HttpConn c(s.port());
    c.write_raw(std::string("POST /api/v1/goal HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer ") + kToken +
                "\r\nContent-Type: image/jpeg\r\nContent-Length: " + std::to_string(11 << 20) + "\r\n\r\n");
    EXPECT_EQ(c.read().status, 413);
    EXPECT_TRUE(s.healthy());
  }
  EXPECT_TRUE(s.get("/api/v1/goals").json()["goals"].empty()) << "no bad upload was kept";
  const auto bomb = s.call("POST", "/api/v1/goal", test::png_claiming(20000, 20000), {{"Content-Type", "image/png"}});
  EXPECT_NE(bomb.json()["detail"].get<std::string>().find("20000x20000"), std::string::npos) << bomb.body;
  EXPECT_EQ(s.stop(), 0);
}

TEST(Serve, PlanFromImagesMovesNothing) {
  Serve s;
  const std::string frame = s.camera();
  const std::string room = slurp(kRoom);
  const Json before = s.state();
  const auto r = s.call("POST", "/api/v1/plan",
                        multipart({{"context", "image/jpeg", frame}, {"context", "image/jpeg", frame},
                                   {"context", "image/jpeg", frame}, {"context", "image/jpeg", frame},
                                   {"goal", "image/png", room}, {"config", "", R"({"samples": 8, "elites": 4, "seed": 5})"}}),
                        multipart_headers());
  ASSERT_EQ(r.status, 200) << r.body;
  const Json p = r.json();
  EXPECT_EQ(p["frame"], "robot");
  EXPECT_EQ(p["candidates"].size(), 8u);
  EXPECT_EQ(p["trajectory"].size(), 8u);
  EXPECT_GT(p["timings"]["encode_ms"].get<double>(), 0);
  EXPECT_EQ(s.state()["mode"], "idle");
  for (const char* k : {"x", "y", "yaw"})
    EXPECT_NEAR(s.state()["pose"][k].get<double>(), before["pose"][k].get<double>(), 1e-3) << "the robot did not move";
  // the same request again gives the same plan (seeded)
  const auto again = s.call("POST", "/api/v1/plan",
                            multipart({{"context", "image/jpeg", frame}, {"context", "image/jpeg", frame},
                                       {"context", "image/jpeg", frame}, {"context", "image/jpeg", frame},
                                       {"goal", "image/png", room}, {"config", "", R"({"samples": 8, "elites": 4, "seed": 5})"}}),
                            multipart_headers());
  EXPECT_EQ(again.json()["trajectory"], p["trajectory"]);
  const auto three = s.call("POST", "/api/v1/plan",
                            multipart({{"context", "image/jpeg", frame}, {"context", "image/jpeg", frame},
                                       {"context", "image/jpeg", frame}, {"goal", "image/png", room}}),
                            multipart_headers());
  EXPECT_EQ(three.status, 400);
  EXPECT_NE(three.body.find("T = 4"), std::string::npos) << three.body;
  EXPECT_EQ(s.call("POST", "/api/v1/plan", multipart({{"context", "image/jpeg", frame}}), multipart_headers()).status, 400);
  const auto badcfg = s.call("POST", "/api/v1/plan",
                             multipart({{"goal", "image/png", room}, {"config", "", R"({"samples": "many"})"}}),
                             multipart_headers());
  EXPECT_EQ(badcfg.status, 400) << badcfg.body;
  // bounded before any image is decoded: the planner's work, the parts, the pixels of the request
  const auto expect_refused = [&](const std::vector<std::tuple<std::string, std::string, std::string>>& parts, int status,
                                  const std::string& says) {
    const auto r = s.call("POST", "/api/v1/plan", multipart(parts), multipart_headers());
    EXPECT_EQ(r.status, status) << r.body;
    EXPECT_NE(r.body.find(says), std::string::npos) << r.body;
  };
  expect_refused({{"goal", "image/png", room}, {"config", "", R"({"samples": 100000, "elites": 4})"}}, 400, "samples <= 1024");
  expect_refused({{"goal", "image/png", room}, {"config", "", R"({"horizon": 1000})"}}, 400, "horizon <= 32");
  std::vector<std::tuple<std::string, std::string, std::string>> five(5, {"context", "image/jpeg", frame});
  five.push_back({"goal", "image/png", room});
  expect_refused(five, 400, "more than 4 context parts");
  expect_refused(std::vector<std::tuple<std::string, std::string, std::string>>(20, {"config", "", "{}"}), 400,
                 "more than 6 parts");
  const std::string big = test::png_claiming(5000, 5000);  // 25 MP each, under goals.max_pixels; 125 MP together
  expect_refused({{"context", "image/png", big}, {"context", "image/png", big}, {"context", "image/png", big},
                  {"context", "image/png", big}, {"goal", "image/png", big}},
                 413, "goals.max_request_pixels");
  EXPECT_TRUE(s.healthy());
}

// Every route in docs/api.md's table is served (OpenAPI is generated from the router), and back.
TEST(Serve, OpenApiMatchesTheDocumentedRoutes) {
  Serve s;
  const Json doc = s.get("/api/v1/openapi.json").json();
  std::set<std::string> served, documented;
  for (const auto& [path, ops] : doc["paths"].items())
    for (const auto& [method, op] : ops.items()) {
      std::string m = method;
      for (auto& ch : m) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
      served.insert(m + " " + path);
    }
  std::ifstream md(std::string(RELNWM_SOURCE_DIR) + "/docs/api.md");
  const std::regex row(R"(^\| (GET|POST|DELETE|PUT) \| `([^`]+)` \|)");
  for (std::string line; std::getline(md, line);) {
    std::smatch m;
    if (std::regex_search(line, m, row)) documented.insert(m[1].str() + " " + m[2].str());
  }
  EXPECT_GT(documented.size(), 20u);
  for (const auto& r : documented) EXPECT_TRUE(served.count(r)) << "documented, not served: " << r;
  for (const auto& r : served) EXPECT_TRUE(documented.count(r)) << "served, not in docs/api.md: " << r;
}

long rss_kb(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  for (std::string line; std::getline(in, line);)
    if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
  return -1;
}

// Remote watching (issue 18): a view token reads the state and the streams and may stop the robot,
// but cannot move it, drive it, unlatch it, change its goal or take the lock (403; over the socket a
// refused reply); the control token still does everything.
// A viewer behind a 1 Mbit/s link (a throttling proxy, tests/server/http/throttled_proxy.hpp)
// while the camera stream needs more (JPEG quality 100: about 20 kB a frame at 10 Hz): its frames
// stay live (at most 1 s old, on the server's clock) in a smaller form, while the two viewers on
// the loopback keep every frame at full quality. Each frame's COM segment says what it is.
TEST(Serve, ASlowViewerKeepsALiveCameraWhileTheOthersKeepTheirs) {
  Serve s(Json{{"streams", {{"jpeg_quality", 100}}}});
  s.camera();
  test::ThrottledProxy link(s.port(), 125000);
  WsClient fast(s.port()), fast2(s.port()), slow(link.port());
  for (WsClient* c : {&fast, &fast2, &slow}) {
    ASSERT_EQ(c->authenticate(kToken)["ok"], true);
    c->start_reader();
  }
  const auto t0 = test::Clock::now();
  constexpr double kWarmUp = 4, kEnd = 14;
  std::this_thread::sleep_for(std::chrono::duration<double>(kEnd));
  auto local = [&](test::Clock::time_point t) { return std::chrono::duration<double>(t - t0).count(); };
  // the server's clock on ours: the state messages reach the loopback viewer at once
  double offset = 1e9;
  for (const auto& m : fast.messages())
    if (!m.binary) {
      const Json j = Json::parse(m.data);
      if (j.value("type", "") == "state") offset = std::min(offset, local(m.at) - j["time"].get<double>());
    }
  ASSERT_LT(offset, 1e8) << "no state on the loopback viewer";
  struct Figures {
    int frames = 0, full = 0;
    double worst_age = 0, bytes = 0;
    std::set<int> qualities;
  };
  auto figures = [&](WsClient& c) {
    Figures f;
    for (const auto& m : c.messages()) {
      if (!m.binary || local(m.at) < kWarmUp) continue;
      const std::string com = robot::jpeg_comment(std::span(reinterpret_cast<const std::uint8_t*>(m.data.data()), m.data.size()));
      EXPECT_FALSE(com.empty()) << "a camera frame without its COM segment";
      if (com.empty()) continue;
      const Json meta = Json::parse(com);
      ++f.frames;
      f.bytes += static_cast<double>(m.data.size());
      f.qualities.insert(meta["quality"].get<int>());
      if (meta["quality"] == 100) ++f.full;
      f.worst_age = std::max(f.worst_age, local(m.at) - offset - meta["t"].get<double>());
    }
    return f;
  };
  const double window = kEnd - kWarmUp;
  const Figures a = figures(fast), b = figures(fast2), c = figures(slow);
  auto line = [&](const char* who, const Figures& f) {
    std::string q;
    for (int x : f.qualities) q += " " + std::to_string(x);
    std::printf("%s: %.1f frames/s, %.0f kB/s, worst age %.2f s, qualities%s\n", who, f.frames / window, f.bytes / window / 1000,
                f.worst_age, q.c_str());
    return std::string(who);
  };
  line("loopback viewer 1", a);
  line("loopback viewer 2", b);
  line("1 Mbit/s viewer", c);
  for (const Figures* f : {&a, &b}) {
    EXPECT_GE(f->frames, 9 * window);
    EXPECT_EQ(f->full, f->frames) << "a loopback viewer got a reduced frame";
    EXPECT_LT(f->worst_age, 0.5);
  }
  EXPECT_GE(c.frames, 2 * window) << "the slow viewer's camera nearly stopped";
  EXPECT_LE(c.worst_age, 1.0) << "the slow viewer's camera fell behind";
  EXPECT_LT(c.full, c.frames / 2) << "the slow viewer was mostly sent the full form";
  EXPECT_LE(c.bytes / window, 125000) << "more than the link carries";
}

// What a JSON Schema (the subset the Foxglove channels use: type, properties, required, items)
// finds wrong with `v`; "" when nothing.
std::string schema_violation(const Json& schema, const Json& v, const std::string& at = "$") {
  const std::string type = schema.value("type", "");
  const bool ok = type == "object"    ? v.is_object()
                  : type == "array"   ? v.is_array()
                  : type == "integer" ? v.is_number_integer()
                  : type == "number"  ? v.is_number()
                  : type == "string"  ? v.is_string()
                  : type == "boolean" ? v.is_boolean()
                                      : true;
  if (!ok) return at + " is not " + type + ": " + v.dump().substr(0, 80);
  if (type == "object") {
    const Json required = schema.value("required", Json::array());
    for (const auto& r : required)
      if (!v.contains(r.get<std::string>())) return at + " lacks " + r.get<std::string>();
    const Json props = schema.value("properties", Json::object());
    for (const auto& [k, sub] : props.items())
      if (v.contains(k))
        if (auto e = schema_violation(sub, v[k], at + "." + k); !e.empty()) return e;
  }
  if (type == "array" && schema.contains("items"))
    for (std::size_t i = 0; i < v.size(); ++i)
      if (auto e = schema_violation(schema["items"], v[i], at + "[" + std::to_string(i) + "]"); !e.empty()) return e;
  return "";
}

std::string unbase64(const std::string& in) {
  std::string out;
  int bits = 0;
  std::uint32_t acc = 0;
  for (char c : in) {
    const char* a = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    const char* p = c ? std::strchr(a, c) : nullptr;
    if (!p) continue;  // '=' and anything else
    acc = acc << 6 | static_cast<std::uint32_t>(p - a);
    if ((bits += 6) >= 8) out.push_back(static_cast<char>((acc >> (bits -= 8)) & 0xFF));
  }
  return out;
}

// A client of the Foxglove WebSocket protocol (written from its specification): connects to
// /foxglove with the view token in the URL, as the Foxglove app would, reads serverInfo and
// advertise, subscribes to every channel and decodes at least one message of each against the
// schema the channel advertised (the camera's JPEG decoded too). The layout file in config/
// names only advertised topics.
TEST(Serve, FoxgloveClientsGetEveryChannelInItsSchema) {
  constexpr const char* kView = "serve-test-view-token-0123";
  Serve s(Json::object(), {"--token", kToken, "--view-token", kView});
  s.camera();
  ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 201);
  ASSERT_EQ(s.call("POST", "/api/v1/navigation/start").status, 200);
  WsClient fox(s.port(), {{"Sec-WebSocket-Protocol", "foxglove.websocket.v1"}}, std::string("/foxglove?token=") + kView);
  EXPECT_EQ(fox.response()[test::beast::http::field::sec_websocket_protocol], "foxglove.websocket.v1");
  const Json info = Json::parse(fox.read().data);
  ASSERT_EQ(info["op"], "serverInfo") << info.dump();
  EXPECT_EQ(info["metadata"]["scope"], "view");
  const Json adv = Json::parse(fox.read().data);
  ASSERT_EQ(adv["op"], "advertise");
  std::map<std::uint32_t, Json> by_sub;  // subscription id -> channel
  Json subs = Json::array();
  for (const auto& ch : adv["channels"]) {
    const std::uint32_t sub = 100 + ch["id"].get<std::uint32_t>();
    by_sub[sub] = ch;
    subs.push_back({{"id", sub}, {"channelId", ch["id"]}});
  }
  std::set<std::string> topics;
  for (const auto& [sub, ch] : by_sub) topics.insert(ch["topic"].get<std::string>());
  EXPECT_EQ(topics, (std::set<std::string>{"/camera", "/odom", "/plan/trajectory", "/plan/candidates", "/navigator/energy",
                                           "/navigator/state"}));
  fox.start_reader();
  fox.send(Json{{"op", "subscribe"}, {"subscriptions", subs}}.dump());
  const double wall_now = std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  std::map<std::uint32_t, int> decoded;
  std::size_t seen = 0;
  auto decode_new = [&](const std::vector<WsClient::Msg>& ms) {
    for (; seen < ms.size(); ++seen) {
      const auto& m = ms[seen];
      if (!m.binary) {
        ADD_FAILURE() << "unexpected text: " << m.data;
        continue;
      }
      ASSERT_GE(m.data.size(), 13u);
      ASSERT_EQ(static_cast<std::uint8_t>(m.data[0]), 0x01) << "MessageData";
      std::uint32_t sub = 0;
      std::uint64_t ns = 0;
      for (int b = 3; b >= 0; --b) sub = sub << 8 | static_cast<std::uint8_t>(m.data[1 + b]);
      for (int b = 7; b >= 0; --b) ns = ns << 8 | static_cast<std::uint8_t>(m.data[5 + b]);
      ASSERT_TRUE(by_sub.count(sub)) << "subscription " << sub;
      EXPECT_NEAR(static_cast<double>(ns) * 1e-9, wall_now, 120) << "log time is Unix time";
      const Json& ch = by_sub[sub];
      const Json payload = Json::parse(m.data.substr(13));
      try {
        EXPECT_EQ(schema_violation(Json::parse(ch["schema"].get<std::string>()), payload), "") << ch["topic"];
      } catch (const std::exception& e) {
        ADD_FAILURE() << ch["topic"] << ": " << e.what() << "\nschema " << ch["schema"] << "\npayload " << payload.dump().substr(0, 400);
      }
      if (ch["topic"] == "/camera" && !decoded[sub]) {
        EXPECT_EQ(payload["format"], "jpeg");
        const std::string jpeg = unbase64(payload["data"].get<std::string>());
        const auto img = robot::decode_image(std::span(reinterpret_cast<const std::uint8_t*>(jpeg.data()), jpeg.size()), "camera");
        EXPECT_EQ(img.width, 224);
      }
      if (ch["topic"] == "/plan/candidates" && !decoded[sub]) {
        ASSERT_EQ(payload["entities"].size(), 1u);
        EXPECT_EQ(payload["entities"][0]["frame_id"], "odom");
        EXPECT_EQ(payload["entities"][0]["lines"].size(), 16u + 1) << "the candidates (16 samples here) and the chosen one";
      }
      ++decoded[sub];
    }
  };
  const bool all = fox.wait_for(
      [&](const auto& ms) {
        decode_new(ms);
        return decoded.size() == by_sub.size();
      },
      90s);
  for (const auto& [sub, ch] : by_sub) EXPECT_GT(decoded[sub], 0) << "nothing on " << ch["topic"];
  ASSERT_TRUE(all);
  // the layout names only advertised topics
  const Json layout = Json::parse(slurp(std::string(RELNWM_SOURCE_DIR) + "/config/foxglove-layout.json"));
  const std::string text = layout.dump();
  const std::regex topic_re("\"(/[a-z/]+)(\\.[a-z_]+)?\"");
  int named = 0;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), topic_re); it != std::sregex_iterator(); ++it, ++named)
    EXPECT_TRUE(topics.count((*it)[1].str())) << "the layout names " << (*it)[1] << ", which is not advertised";
  EXPECT_GE(named, 4);
}

// The simulator's safety filter (sim.safety, on by default): an operator who holds "forward" for
// 12 s (9.6 m at full speed: through any room of the world) is stopped short of the wall; with the
// filter off the same drive hits it.
TEST(Serve, TheSafetyFilterStopsAHandDriveShortOfTheWall) {
  for (const bool enabled : {true, false}) {
    Serve s(Json{{"sim", {{"safety", {{"enabled", enabled}}}}}});
    s.camera();
    for (int i = 0; i < 120; ++i) {
      s.call("POST", "/api/v1/drive", R"({"vx": 0.8})");
      std::this_thread::sleep_for(100ms);
    }
    const Json link = s.state()["link"];
    if (enabled) {
      EXPECT_EQ(link["collisions"], 0) << link.dump();
    } else {
      EXPECT_GE(link["collisions"].get<int>(), 1) << "without the filter the drive should have hit something: " << link.dump();
    }
  }
}

// The memory (issue 19): a goal never recognised (recognise_energy 0) sends the robot exploring; the
// state shows its places with their views and the simulator scan's free ranges, the edges, and the
// frontier it walks to.
TEST(Serve, TheMemoryExploresAndShowsItsPlacesInTheState) {
  Serve s(Json{{"navigator", {{"memory", {{"enabled", true}, {"recognise_energy", 0}}}}}});
  s.camera();
  ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 201);
  ASSERT_EQ(s.call("POST", "/api/v1/navigation/start").status, 200);
  bool explored = false;
  Json st;
  ASSERT_TRUE(poll([&] {
    st = s.state();
    explored = explored || st["phase"] == "explore";
    return explored && st["memory"].is_object() && st["memory"]["nodes"].size() >= 2;
  }, 90s)) << st.dump();
  EXPECT_EQ(st["mode"], "navigating") << st["reason"];
  const Json m = st["memory"];
  EXPECT_EQ(m["headings"], 4);
  EXPECT_GE(m["edges"].size(), 1u);
  const Json first = m["nodes"][0];
  int looked = 0, scanned = 0;
  for (int b = 0; b < 4; ++b) looked += !first["energy"][b].is_null(), scanned += !first["free_m"][b].is_null();
  EXPECT_GE(looked, 2) << "the look-around at the first place: " << first.dump();
  EXPECT_EQ(scanned, 4) << "the simulator's scan reaches the memory: " << first.dump();
  EXPECT_EQ(st["plans"], 0) << "never recognised: no plan toward the goal";
  EXPECT_EQ(st["link"]["collisions"], 0);
}

TEST(Serve, AViewTokenWatchesButNeverControls) {
  constexpr const char* kView = "serve-test-view-token-0123";
  Serve s(Json::object(), {"--token", kToken, "--view-token", kView});
  s.camera();
  auto as_viewer = [&](const std::string& method, const std::string& target, const std::string& body = "",
                       Headers h = {}) {
    h.emplace_back("Authorization", std::string("Bearer ") + kView);
    return s.call(method, target, body, h, false);
  };
  EXPECT_EQ(as_viewer("GET", "/api/v1/state").status, 200);
  EXPECT_EQ(as_viewer("GET", "/api/v1/camera.jpg").status, 200);
  for (const auto& [method, target] : std::vector<std::pair<std::string, std::string>>{
           {"POST", "/api/v1/control"}, {"POST", "/api/v1/navigation/start"}, {"POST", "/api/v1/drive"},
           {"POST", "/api/v1/goal/from-camera"}, {"POST", "/api/v1/estop/release"}, {"POST", "/api/v1/recording/start"},
           {"DELETE", "/api/v1/control"}}) {
    const auto r = as_viewer(method, target, "{}");
    EXPECT_EQ(r.status, 403) << method << " " << target << ": " << r.body;
    EXPECT_NE(r.body.find("view token"), std::string::npos) << r.body;
  }
  EXPECT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}, {"Authorization", "Bearer wrong-token-0123456789"}},
                   false).status, 401);
  // over the socket: watch, stop, nothing else
  WsClient viewer(s.port());
  const Json auth = viewer.authenticate(kView);
  EXPECT_EQ(auth["scope"], "view") << auth.dump();
  viewer.start_reader();
  viewer.send(R"({"type": "command", "id": 1, "op": "start"})");
  viewer.send(R"({"type": "command", "id": 2, "op": "drive", "vx": 0.3})");
  viewer.send(R"({"type": "command", "id": 3, "op": "estop"})");
  auto reply = [&](int id) { return ws_reply(viewer.messages(), id); };
  ASSERT_TRUE(viewer.wait_for([&](const auto& ms) { return !ws_reply(ms, 3).is_null(); }, 20s));
  EXPECT_EQ(reply(1)["error"], "forbidden") << reply(1).dump();
  EXPECT_EQ(reply(2)["error"], "forbidden") << reply(2).dump();
  EXPECT_EQ(reply(3)["ok"], true);
  ASSERT_TRUE(viewer.wait_for([&](const auto& ms) {
    for (const auto& m : ms)
      if (!m.binary && Json::parse(m.data).value("type", "") == "state" && Json::parse(m.data)["estop"] == true) return true;
    return false;
  }, 20s)) << "the viewer's e-stop latched, and the viewer sees it";
  EXPECT_FALSE(s.state()["drive"]["active"]);
  // the control token unlatches
  EXPECT_EQ(s.call("POST", "/api/v1/estop/release").status, 200);
}

TEST(Serve, WebSocketStreamsCommandsAndAPausedClient) {
  Serve s(Json{{"streams", {{"camera_hz", 10}}}});
  s.camera();
  WsClient paused(s.port());
  ASSERT_EQ(paused.authenticate(kToken)["type"], "auth");  // and never reads again
  WsClient live(s.port());
  ASSERT_EQ(live.authenticate(kToken)["type"], "auth");
  live.start_reader();
  auto count = [](const std::vector<WsClient::Msg>& ms, const std::string& type) {
    int n = 0;
    for (const auto& m : ms)
      if (type == "camera" ? m.binary : !m.binary && Json::parse(m.data).value("type", "") == type) ++n;
    return n;
  };
  ASSERT_TRUE(live.wait_for([&](const auto& ms) { return count(ms, "camera") >= 3 && count(ms, "state") >= 2; }, 20s));
  for (const auto& m : live.messages())
    if (m.binary) {
      EXPECT_EQ(jpeg_header_ok(m.data), "jpeg");
    }

  // commands over the socket: the replies are lossless and in order
  ASSERT_EQ(s.call("POST", "/api/v1/goal", slurp(kRoom), {{"Content-Type", "image/png"}}).status, 201);
  live.send(R"({"type": "command", "id": 1, "op": "start"})");
  live.send(R"({"type": "command", "id": 2, "op": "ping"})");
  live.send(R"({"type": "command", "id": 3, "op": "fly"})");
  auto reply = [&](int id) { return ws_reply(live.messages(), id); };
  ASSERT_TRUE(live.wait_for([&](const auto& ms) { return !ws_reply(ms, 1).is_null() && !ws_reply(ms, 3).is_null(); }, 30s));
  EXPECT_EQ(reply(1)["ok"], true) << reply(1).dump();
  EXPECT_EQ(reply(2)["ok"], true);
  EXPECT_EQ(reply(3)["ok"], false);
  ASSERT_TRUE(live.wait_for([&](const auto& ms) { return count(ms, "plan") >= 1; }, 60s));

  // the paused client neither slows the live one nor grows the server
  const long rss0 = rss_kb(s.pid());
  const int frames0 = count(live.messages(), "camera");
  const auto t0 = test::Clock::now();
  std::this_thread::sleep_for(3s);  // a measurement window, not a wait for an event
  const double secs = test::seconds_since(t0);
  const int frames = count(live.messages(), "camera") - frames0;
  EXPECT_GE(frames, static_cast<int>(0.6 * 10 * secs)) << "the live client got " << frames << " frames in " << secs << " s";
  const long rss1 = rss_kb(s.pid());
  EXPECT_LT(rss1 - rss0, 20 * 1024) << "RSS " << rss0 << " -> " << rss1 << " kB";
  const auto metrics = s.get("/metrics").body;
  EXPECT_NE(metrics.find("relnwm_ws_dropped_messages_total{channel=\"camera\"}"), std::string::npos);

  live.send(R"({"type": "command", "id": 4, "op": "estop"})");
  ASSERT_TRUE(live.wait_for([&](const auto& ms) { return !ws_reply(ms, 4).is_null(); }, 10s));
  EXPECT_EQ(reply(4)["ok"], true);
  ASSERT_TRUE(poll([&] { return s.state()["estop"] == true; }, 10s));
  EXPECT_EQ(s.state()["mode"], "stopped");
}

// 300 unauthenticated clients each pushing the start of a 10 MB body: refused from their headers,
// their bodies never buffered (issue 16: +1 GB before), and the server serves on.
TEST(Serve, UnauthenticatedLargeBodiesCostNoMemory) {
  Serve s;
  ASSERT_TRUE(s.healthy());
  const long before = rss_kb(s.pid());
  const std::string header = "POST /api/v1/goal HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: image/png\r\nContent-Length: 10000000\r\n\r\n";
  const std::string chunk(1 << 20, 'x');
  std::vector<int> fds;
  std::size_t pushed = 0;
  for (int i = 0; i < 300; ++i) {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    ASSERT_GE(fd, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<unsigned short>(s.port()));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    ::fcntl(fd, F_SETFL, O_NONBLOCK);
    ::send(fd, header.data(), header.size(), MSG_NOSIGNAL);
    const ssize_t n = ::send(fd, chunk.data(), chunk.size(), MSG_NOSIGNAL);
    if (n > 0) pushed += static_cast<std::size_t>(n);
    fds.push_back(fd);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  const long after = rss_kb(s.pid());
  EXPECT_TRUE(s.healthy());
  for (int fd : fds) ::close(fd);
  EXPECT_GT(pushed, std::size_t{100} << 20) << "the clients pushed less than the bound they test";
  EXPECT_LT(after - before, 100 * 1024) << "RSS " << before << " kB -> " << after << " kB with " << (pushed >> 20)
                                        << " MB of bodies pushed";
  EXPECT_TRUE(s.healthy());
}

}  // namespace
}  // namespace relnwm
