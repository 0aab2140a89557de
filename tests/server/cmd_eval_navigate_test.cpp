// relnwm eval navigate as a real process: a small random encoder and world model (no skill), two
// short episodes; the outputs, their fields, and the refusals.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "robot/image_io.hpp"
#include "tests/server/cli_util.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

TEST(CliEvalNavigate, WritesSummaryRecordsAndPictures) {
#if !RELNWM_WITH_SIM
  GTEST_SKIP() << "this build has no simulator";
#endif
  test::TempDir dir;
  const std::string weights = small_weights(dir), model = dir.file("model.safetensors");
  std::ofstream(dir.file("model.json"))
      << R"({"state_dim": 32, "dim": 32, "tokens": 4, "depth": 1, "heads": 2, "frequencies": 4, "action_dim": 12,
            "tl_hidden": 16, "metric_waypoint_spacing": 0.2, "encoder_id": "dinov3_vits16_random_seed1"})";
  ASSERT_EQ(run("model init --seed 3 --out " + model + " --config " + dir.file("model.json")).code, 0);
  std::ofstream(dir.file("eval.json")) << R"({"max_steps": 8, "navigator": {"arrival_energy": 0, "scan_on_start": false,
      "planner": {"samples": 12, "iterations": 1, "elites": 3}}})";
  const std::string out = dir.file("res/nav.json");
  auto r = run("eval navigate --seed 5 --episodes 2 --json " + out + " --model " + model + " --weights " + weights +
               " --config " + dir.file("eval.json") + " --threads 1 --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(slurp(out));
  EXPECT_EQ(j["episodes"], 2);
  for (const char* key : {"success_rate", "spl", "collisions", "mean_plan_ms"}) EXPECT_TRUE(j[key].is_number()) << key;
  ASSERT_EQ(j["records"].size(), 2u);
  EXPECT_EQ(j["records"][1]["steps"], 8);
  EXPECT_EQ(j["records"][1]["end_reason"], "step limit");
  EXPECT_GE(j["records"][0]["shortest_path_m"].get<double>(), 2.0);
  EXPECT_GT(j["mean_plan_ms"].get<double>(), 0.0);
  EXPECT_NE(slurp(dir.file("res/nav.md")).find("success rate"), std::string::npos);
  EXPECT_GT(robot::load_image(dir.file("res/nav_episode_1.png")).width, 50);
  EXPECT_NE(r.out.find("| 2 | 0.0 % |"), std::string::npos) << r.out;
  // interrupted or extended: the journal keeps finished episodes, a longer run starts after them
  const std::string args = " --json " + out + " --model " + model + " --weights " + weights + " --config " +
                           dir.file("eval.json") + " --threads 1 --no-progress";
  r = run("eval navigate --seed 5 --episodes 3" + args);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("resuming after 2 finished episodes"), std::string::npos) << r.out;
  const auto j3 = nlohmann::json::parse(slurp(out));
  ASSERT_EQ(j3["records"].size(), 3u);
  EXPECT_EQ(j3["records"][0], j["records"][0]);
  EXPECT_EQ(j3["records"][2]["index"], 2);
  {  // a record that is JSON but not an episode (an older relnwm's, or edited): named with its line
    std::istringstream lines(slurp(dir.file("res/nav.episodes.jsonl")));
    std::string first;
    std::getline(lines, first);
    std::ofstream(dir.file("res/nav.episodes.jsonl")) << first << "\n" << R"({"index": 0})" << "\n";
  }
  r = run("eval navigate --seed 5 --episodes 3" + args);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("nav.episodes.jsonl:2: not an episode record"), std::string::npos) << r.err;
  r = run("eval navigate --seed 6 --episodes 3" + args);  // another run's journal is not mixed in
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("a journal of another run"), std::string::npos) << r.err;
  // a model made for another encoder is refused, naming both
  r = run("eval navigate --episodes 1 --json " + dir.file("x.json") + " --model " + model);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("dinov3_vits16_random_seed0"), std::string::npos) << r.err;
  EXPECT_EQ(run("eval navigate --episodes 1 --model " + model).code, 2);  // no --json
  // the clock: the default measures the plans; --clock frozen stands still while they are computed
  EXPECT_EQ(j["config"]["clock"], "measured");
  EXPECT_GT(j["mean_latency_s"].get<double>(), 0.0);
  r = run("eval navigate --seed 5 --episodes 1 --clock frozen --goal-in-view --json " + dir.file("frozen.json") + " --model " +
          model + " --weights " + weights + " --config " + dir.file("eval.json") + " --threads 1 --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto jf = nlohmann::json::parse(slurp(dir.file("frozen.json")));
  EXPECT_EQ(jf["config"]["clock"], "frozen");
  EXPECT_EQ(jf["config"]["goal_in_view"], true);
  EXPECT_EQ(jf["mean_latency_s"].get<double>(), 0.0);
  r = run("eval navigate --episodes 1 --clock later --json " + dir.file("z.json") + " --model " + model);
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("--clock: expected measured, fixed or frozen"), std::string::npos) << r.err;
  // without --model: the shipped demo model (config/demo/model.safetensors), or a usage error saying so
  r = run("eval navigate --episodes 1 --json " + dir.file("y.json"));
  if (!std::filesystem::exists(std::string(RELNWM_TEST_DATA_DIR) + "/../../config/demo/model.safetensors")) {
    EXPECT_EQ(r.code, 2);
    EXPECT_NE(r.err.find("config/demo/model.safetensors"), std::string::npos) << r.err;
  }
}

}  // namespace
}  // namespace relnwm
