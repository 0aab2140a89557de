// Tests for the relnwm command line, run as a real process (server/main.cpp, server/cli/*).
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "engine/safetensors.hpp"
#include "tests/server/cli_util.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

TEST(Cli, ExitCodesAndHelp) {
  EXPECT_EQ(run("").code, 2);
  const auto help = run("--help");
  EXPECT_EQ(help.code, 0);
  EXPECT_NE(help.out.find("encode"), std::string::npos);
  const auto unknown = run("frobnicate");
  EXPECT_EQ(unknown.code, 2);
  EXPECT_NE(unknown.err.find("unknown command 'frobnicate'"), std::string::npos);
  for (const char* cmd : {"encode", "encoder", "bench", "sim"}) {
    const auto r = run(std::string(cmd) + " --help");
    EXPECT_EQ(r.code, 0) << cmd;
    EXPECT_NE(r.out.find("usage: relnwm " + std::string(cmd)), std::string::npos) << r.out;
  }
}

TEST(Cli, UsageErrorsExitTwoWithOneLine) {
  for (const char* args : {"encode", "encode x.png", "encode x.png --weights w --pool many", "encode --bogus 1 x.png",
                           "encoder init --out", "encoder destroy --out x", "bench gpu"}) {
    const auto r = run(args);
    EXPECT_EQ(r.code, 2) << args << ": " << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << args << ": " << r.err;
  }
}

TEST(Cli, EncoderInitIsDeterministic) {
  test::TempDir dir;
  const auto a = small_weights(dir, 5);
  const std::string b = dir.file("again.safetensors");
  ASSERT_EQ(run("encoder init --seed 5 --out " + b + " --config " + dir.file("small.json")).code, 0);
  EXPECT_EQ(slurp(a), slurp(b));
  EXPECT_NE(slurp(a), slurp(small_weights(dir, 6)));
  // the config file is checked like every config: an unknown key fails with its name
  std::ofstream(dir.file("typo.json")) << R"({"embed_dimm": 32})";
  const auto r = run("encoder init --out " + dir.file("t.safetensors") + " --config " + dir.file("typo.json"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("embed_dimm: unknown key"), std::string::npos) << r.err;
}

TEST(Cli, EncodeWritesShapesAndTimings) {
  test::TempDir dir;
  const auto w = small_weights(dir);
  const std::string out = dir.file("feat.safetensors");
  const auto r = run("encode " + kRoom + " " + kRoom + " --weights " + w + " --pool 2 --threads 2 --out " + out);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("image " + kRoom + ": 640x480"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("patches [2,49,32]"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("ms per image"), std::string::npos) << r.out;
  const auto f = engine::SafetensorsFile::open(out);
  EXPECT_EQ(f.find("patches")->shape, (std::vector<std::int64_t>{2, 49, 32}));
  EXPECT_EQ(f.find("registers")->shape, (std::vector<std::int64_t>{2, 4, 32}));
  const auto p = f.read_f32("patches");
  // the same image twice in one batch: the same features (to rounding: kernel tails differ per row)
  const std::span<const float> all(p);
  EXPECT_LT(test::max_abs_diff(all.subspan(0, 49 * 32), all.subspan(49 * 32)), 1e-5);
  EXPECT_GT(std::abs(p[0]) + std::abs(p[1]), 0.0f);
}

TEST(Cli, FailuresExitOneNamingTheCulprit) {
  test::TempDir dir;
  const auto w = small_weights(dir);
  auto r = run("encode " + kRoom + " --weights " + dir.file("none.safetensors"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("none.safetensors"), std::string::npos) << r.err;
  // a truncated weights file
  const std::string bytes = slurp(w);
  std::ofstream(dir.file("cut.safetensors"), std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  r = run("encode " + kRoom + " --weights " + dir.file("cut.safetensors"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("cut.safetensors"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  // a file that is not an image
  std::ofstream(dir.file("notes.png")) << "not an image";
  r = run("encode " + dir.file("notes.png") + " --weights " + w);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("notes.png: not a decodable image"), std::string::npos) << r.err;
}

TEST(Cli, BenchPrintsTheSummaryLine) {
  test::TempDir dir;
  const auto w = small_weights(dir);
  const auto r = run("bench encoder --weights " + w + " --runs 2 --size 32 --no-torch");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("bench encoder ms_per_frame="), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("ceiling_gflops="), std::string::npos) << r.out;
}

// A tiny world model for the small encoder above (state_dim 32 = its embed_dim, grid 14 at 224²).
std::string small_model(const test::TempDir& dir, const std::string& name = "wm", const std::string& extra = "",
                        int seed = 3) {
  std::ofstream(dir.file(name + ".json"))
      << R"({"state_dim": 32, "dim": 32, "heads": 2, "tokens": 4, "depth": 1, "action_dim": 24, "tl_hidden": 16,)"
      << R"( "frequencies": 4, "mlp_ratio": 2)" << extra << "}";
  const std::string path = dir.file(name + ".safetensors");
  const auto r = run("model init --seed " + std::to_string(seed) + " --out " + path + " --config " + dir.file(name + ".json"));
  EXPECT_EQ(r.code, 0) << r.err;
  return path;
}

std::string context_args(int n) {
  std::string s = " --context";
  for (int i = 0; i < n; ++i) s += " " + kRoom;
  return s;
}

TEST(Cli, PlanAndModelHelp) {
  for (const char* cmd : {"plan", "model"}) {
    const auto r = run(std::string(cmd) + " --help");
    EXPECT_EQ(r.code, 0) << cmd;
    EXPECT_NE(r.out.find("usage: relnwm " + std::string(cmd)), std::string::npos) << r.out;
  }
  EXPECT_NE(run("--help").out.find("plan"), std::string::npos);
}

TEST(Cli, ModelInitIsDeterministic) {
  test::TempDir dir;
  const auto a = small_model(dir, "a");
  const auto b = small_model(dir, "b");
  EXPECT_EQ(slurp(a), slurp(b));
  EXPECT_NE(slurp(a), slurp(small_model(dir, "c", "", 4)));
  std::ofstream(dir.file("typo.json")) << R"({"dimm": 32})";
  const auto r = run("model init --out " + dir.file("t.safetensors") + " --config " + dir.file("typo.json"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("dimm: unknown key"), std::string::npos) << r.err;
}

TEST(Cli, PlanEndToEnd) {
  test::TempDir dir;
  const auto enc = small_weights(dir);
  const auto wm = small_model(dir);
  std::ofstream(dir.file("planner.json")) << R"({"samples": 24, "iterations": 2, "elites": 4})";
  const std::string args = "plan --model " + wm + " --weights " + enc + context_args(4) + " --goal " + kRoom +
                           " --config " + dir.file("planner.json") + " --seed 7 --threads 1";
  const auto r = run(args + " --json");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j.at("horizon"), 8);
  EXPECT_EQ(j.at("samples"), 24);
  EXPECT_EQ(j.at("iterations"), 2);
  const auto lo = j.at("bounds").at("lower").get<std::vector<float>>();
  const auto hi = j.at("bounds").at("upper").get<std::vector<float>>();
  ASSERT_EQ(lo.size(), 3u);
  ASSERT_EQ(hi.size(), 3u);
  // the default robot limits at 0.25 s per step, 1 m per unit: x in [0, 0.2], y in ±0.075, θ in ±0.25
  EXPECT_NEAR(hi[0], 0.2f, 1e-6f);
  EXPECT_NEAR(lo[0], 0.0f, 1e-6f);
  EXPECT_NEAR(hi[1], 0.075f, 1e-6f);
  EXPECT_NEAR(hi[2], 0.25f, 1e-6f);
  const auto& best = j.at("best");
  ASSERT_EQ(best.at("actions").size(), 8u);
  for (const auto& a : best.at("actions")) {
    ASSERT_EQ(a.size(), 3u);
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(a[i].get<float>(), lo[i]) << a;
      EXPECT_LE(a[i].get<float>(), hi[i]) << a;
    }
  }
  EXPECT_EQ(best.at("actions_metric").size(), 8u);
  EXPECT_EQ(best.at("trajectory").size(), 8u);
  const float best_energy = best.at("energy").get<float>();
  EXPECT_TRUE(std::isfinite(best_energy));
  // the first pose is the first displacement (integrated from the origin)
  EXPECT_NEAR(best.at("trajectory")[0][0].get<double>(), best.at("actions_metric")[0][0].get<double>(), 1e-9);
  const auto& cands = j.at("candidates");
  ASSERT_EQ(cands.size(), 24u);
  for (const auto& c : cands) {
    EXPECT_EQ(c.at("actions").size(), 8u);
    EXPECT_EQ(c.at("trajectory").size(), 8u);
    EXPECT_EQ(c.at("trajectory")[0].size(), 3u);
    EXPECT_TRUE(std::isfinite(c.at("energy").get<float>()));
    EXPECT_GE(c.at("energy").get<float>(), best_energy - 1e-6f);
  }
  for (const char* key : {"encode_ms", "observe_ms", "energy_ms", "plan_ms"}) EXPECT_TRUE(j.at("timings").contains(key)) << key;
  // deterministic for a given seed and input
  const auto again = run(args + " --json");
  ASSERT_EQ(again.code, 0) << again.err;
  EXPECT_EQ(nlohmann::json::parse(again.out).at("best"), best);
  // the text form
  const auto text = run(args);
  ASSERT_EQ(text.code, 0) << text.err;
  EXPECT_NE(text.out.find("best plan: energy"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("timing:"), std::string::npos) << text.out;
}

// One action step is one frame of the model's data: a 2 Hz model plans 0.5 s steps whatever the
// planner config's step_seconds (0.25 here, the 4 Hz default), so the bounds double.
TEST(Cli, PlanStepsAtTheModelsFrameRate) {
  test::TempDir dir;
  const auto enc = small_weights(dir);
  const auto wm = small_model(dir, "wm2hz", R"(, "frame_rate_hz": 2.0)");
  std::ofstream(dir.file("planner.json")) << R"({"samples": 8, "iterations": 1, "elites": 2, "step_seconds": 0.25})";
  const auto r = run("plan --model " + wm + " --weights " + enc + context_args(4) + " --goal " + kRoom + " --config " +
                     dir.file("planner.json") + " --threads 1 --json");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  const auto hi = j.at("bounds").at("upper").get<std::vector<float>>();
  ASSERT_EQ(hi.size(), 3u);
  // the default robot limits at 0.5 s per step, 1 m per unit: x up to 0.4, y ±0.15, θ ±0.5
  EXPECT_NEAR(hi[0], 0.4f, 1e-6f);
  EXPECT_NEAR(hi[1], 0.15f, 1e-6f);
  EXPECT_NEAR(hi[2], 0.5f, 1e-6f);
  EXPECT_EQ(j.value("step_seconds", 0.0), 0.5);
}

TEST(Cli, PlanChecksItsInputs) {
  test::TempDir dir;
  const auto enc = small_weights(dir);
  const auto wm = small_model(dir);
  const std::string base = "plan --model " + wm + " --weights " + enc + " --goal " + kRoom + " --threads 1";
  // the number of context images must be the model's history T
  auto r = run(base + context_args(3));
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_NE(r.err.find("history T = 4"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  r = run(base);
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_NE(r.err.find("--context"), std::string::npos) << r.err;
  // a model that does not fit the encoder: the differing field is named
  const auto wide = small_model(dir, "wide", R"(, "state_dim": 48)");
  r = run("plan --model " + wide + " --weights " + enc + context_args(4) + " --goal " + kRoom + " --threads 1");
  EXPECT_EQ(r.code, 1) << r.err;
  EXPECT_NE(r.err.find("state_dim"), std::string::npos) << r.err;
  // a coarser grid is an input size, not an error: the encoder runs at grid x patch (7 x 16 = 112)
  const auto coarse = small_model(dir, "coarse", R"(, "grid": 7, "state_pool": 1)");
  r = run("plan --model " + coarse + " --weights " + enc + context_args(4) + " --goal " + kRoom + " --threads 1 --json");
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("\"image_size\": 112"), std::string::npos) << r.out.substr(0, 400);
}

TEST(Cli, BenchPlannerPrintsTheSummaryLine) {
  const auto r = run("bench planner --runs 2 --dim 32 --depth 1 --threads 1");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto at = r.out.find("bench planner plan_ms=");
  ASSERT_NE(at, std::string::npos) << r.out;
  const std::string line = r.out.substr(at);
  for (const char* key : {"sample_steps_per_s=", "gflops=", "ceiling_gflops=", "ratio_to_ceiling=", "precision=fp32", "peak_rss_mb=", "ratio_vs_libtorch="})
    EXPECT_NE(line.find(key), std::string::npos) << line;
  EXPECT_EQ(std::count(line.begin(), line.end(), '\n'), 1) << line;  // the last line
}

#if RELNWM_WITH_SIM
TEST(Cli, SimSnapshotWritesViewsAndMap) {
  test::TempDir dir;
  const auto r = run("sim snapshot --seed 3 --views 2 --family corridor --out " + dir.file("snap"));
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("world seed 3: corridor"), std::string::npos) << r.out;
  for (const char* f : {"view_0.png", "view_1.png", "map.png"}) {
    const std::string png = slurp(dir.file("snap/") + f);
    ASSERT_GT(png.size(), 100u) << f;
    EXPECT_EQ(png.substr(1, 3), "PNG") << f;
  }
  EXPECT_FALSE(std::filesystem::exists(dir.file("snap/view_2.png")));
  std::ofstream(dir.file("typo.json")) << R"({"camera": {"fov": 90}})";
  const auto bad = run("sim snapshot --out " + dir.file("snap") + " --config " + dir.file("typo.json"));
  EXPECT_EQ(bad.code, 1);
  EXPECT_NE(bad.err.find("camera.fov: unknown key"), std::string::npos) << bad.err;
  EXPECT_EQ(run("sim explode").code, 2);
}

TEST(Cli, BenchSimPrintsTheSummaryLine) {
  const auto r = run("bench sim --runs 20 --seed 2");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto at = r.out.find("bench sim frame_ms=");
  ASSERT_NE(at, std::string::npos) << r.out;
  const std::string line = r.out.substr(at);
  EXPECT_NE(line.find(" fps="), std::string::npos) << line;
  EXPECT_NE(line.find(" step_ms="), std::string::npos) << line;
  EXPECT_EQ(std::count(line.begin(), line.end(), '\n'), 1) << line;  // the last line
}
#else
TEST(Cli, SimSaysTheBuildHasNoSimulator) {
  for (const char* args : {"sim snapshot", "bench sim"}) {
    const auto r = run(args);
    EXPECT_EQ(r.code, 1) << args;
    EXPECT_NE(r.err.find("this build has no simulator"), std::string::npos) << r.err;
  }
}
#endif

}  // namespace
}  // namespace relnwm
