// `relnwm serve` in mode g1 with no G1 on the DDS domain, in every build with DDS — also one without
// the simulator, as on the robot's computer (the aarch64 build): the server comes up, serves the UI
// and its state, refuses to drive a robot it has never heard from, and stops on SIGTERM.
#include <gtest/gtest.h>
#include <unistd.h>

#include <csignal>
#include <fstream>
#include <regex>
#include <sstream>

#include "tests/process.hpp"
#include "tests/server/http/test_client.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

using test::Json;
using namespace std::chrono_literals;

constexpr const char* kToken = "serve-g1-test-token-0123456789";

std::string slurp(const std::string& f) {
  std::ifstream in(f);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST(ServeG1, RunsWithoutAPeerAndStopsOnSigterm) {
  test::TempDir dir;
  const int domain = 20 + static_cast<int>((getpid() * 7 + 3) % 200);
  const Json cfg = {{"mode", "g1"},
                    {"model", std::string(RELNWM_SOURCE_DIR) + "/config/demo/model.safetensors"},
                    {"token_file", dir.file("token")},
                    {"http", {{"static_dir", std::string(RELNWM_SOURCE_DIR) + "/web"}, {"threads", 2}}},
                    {"dds", {{"domain_id", domain},
                             {"cyclone_config", std::string(RELNWM_SOURCE_DIR) + "/config/cyclonedds-loopback.xml"},
                             {"camera", {{"source", "dds"}}}}}};
  const std::string config = dir.file("g1.json");
  std::ofstream(config) << cfg.dump(2);
  test::Process serve({RELNWM_BINARY, "serve", "--config", config, "--port", "0", "--token", kToken}, dir.file("serve.err"));
  ASSERT_TRUE(serve.wait_for_line("listening on", 120s)) << slurp(dir.file("serve.err"));
  int port = 0;
  for (const auto& l : serve.lines()) {
    std::smatch m;
    if (std::regex_search(l, m, std::regex("listening on http://127\\.0\\.0\\.1:([0-9]+)/"))) port = std::stoi(m[1]);
  }
  ASSERT_GT(port, 0);
  const auto page = test::get(port, "/");
  EXPECT_EQ(page.status, 200);
  EXPECT_NE(page.body.find("<html"), std::string::npos);
  const auto state = test::get(port, "/api/v1/state", kToken);
  ASSERT_EQ(state.status, 200) << state.body;
  const Json s = state.json();
  EXPECT_EQ(s["mode"], "idle") << s.dump();
  EXPECT_EQ(test::get(port, "/api/v1/state").status, 401);
  serve.signal(SIGTERM);
  EXPECT_EQ(serve.wait(10s), 0) << slurp(dir.file("serve.err"));
}

}  // namespace
}  // namespace relnwm
