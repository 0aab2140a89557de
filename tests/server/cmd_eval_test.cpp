// relnwm eval trajectory, run as a real process on a tiny GNM dataset with small random weights.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <numbers>

#include <nlohmann/json.hpp>

#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "tests/server/cli_util.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

using Json = nlohmann::json;

// Test split: "drive", 20 frames moving along world +y (heading π/2) at 0.1 m per frame, so that the
// ground truth of every sample is (0.1·k, 0), k = 1..8, in the robot frame. Train split: "slow",
// 6 frames at 0.05 m per frame (the straight-ahead baseline's step). Frames are crops of the room
// fixture at moving offsets.
void write_dataset(const std::string& dir) {
  const auto room = robot::load_image(kRoom);
  robot::GnmDatasetWriter w(dir, {.name = "tiny", .metric_waypoint_spacing = 0.25});
  for (const auto& [name, frames, step] : {std::tuple{"drive", 20, 0.1}, {"slow", 6, 0.05}}) {
    std::vector<robot::RgbImage> images;
    std::vector<robot::GnmPose> poses;
    for (int i = 0; i < frames; ++i) {
      robot::RgbImage im{96, 72, {}};
      const int ox = 12 * i, oy = 4 * i;
      for (int y = 0; y < im.height; ++y)
        for (int x = 0; x < im.width; ++x)
          for (int c = 0; c < 3; ++c)
            im.data.push_back(room.data[(static_cast<std::size_t>(y + oy) * room.width + x + ox) * 3 + c]);
      images.push_back(std::move(im));
      poses.push_back({1.0, 2.0 + step * i, std::numbers::pi / 2});
    }
    w.add_trajectory(name, images, poses);
  }
  w.write_splits({{"train", {"slow"}}, {"test", {"drive"}}});
}

struct Fixture {
  test::TempDir dir;
  std::string data = dir.file("data"), weights, model = dir.file("model.safetensors"), planner = dir.file("planner.json");
  Fixture() {
    weights = small_weights(dir);  // encoder id dinov3_vits16_random_seed1, embed_dim 32, grid 14
    write_dataset(data);
    std::ofstream(dir.file("model.json"))
        << R"({"state_dim": 32, "dim": 32, "tokens": 4, "depth": 1, "heads": 2, "frequencies": 4, "action_dim": 12,
              "tl_hidden": 16, "metric_waypoint_spacing": 0.25, "encoder_id": "dinov3_vits16_random_seed1"})";
    const auto r = run("model init --seed 3 --out " + model + " --config " + dir.file("model.json"));
    EXPECT_EQ(r.code, 0) << r.err;
    std::ofstream(planner) << R"({"samples": 16, "iterations": 1, "elites": 4})";
  }
  std::string eval(const std::string& extra) const {
    return "eval trajectory --data " + data + " --model " + model + " --planner " + planner + " --threads 1 --batch 1 " +
           "--no-progress " + extra;
  }
};

Json load_json(const std::string& path) { return Json::parse(slurp(path)); }

TEST(CliEval, TrajectoryWritesTableJsonAndPlot) {
  Fixture f;
  const std::string out = f.dir.file("out");
  const auto r = run(f.eval("--weights " + f.weights + " --out " + out + " --seed 5"));
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  // stdout: the Markdown table with the planner and both baselines
  EXPECT_NE(r.out.find("| method | samples | ATE [units] | RPE [units] | ATE [m] | RPE [m] |"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("| planner (CEM + world model) | 2 |"), std::string::npos) << r.out;
  // zero motion, hand-computed: every sample's truth is (0.1 k, 0): ATE = 0.1·sqrt(Σk²/8) =
  // 0.1·sqrt(25.5) = 0.505 m = 2.020 units; RPE = 0.1 m = 0.4 units
  EXPECT_NE(r.out.find("| baseline: zero motion | 2 | 2.020 (2.020) | 0.400 (0.400) | 0.505 (0.505) | 0.100 (0.100) |"),
            std::string::npos)
      << r.out;
  // straight ahead at the train split's 0.05 m: all errors halve
  EXPECT_NE(r.out.find("| baseline: straight ahead at the mean step | 2 | 1.010 (1.010) | 0.200 (0.200) |"),
            std::string::npos)
      << r.out;
  EXPECT_EQ(slurp(out + "/trajectory_eval.md"), r.out.substr(r.out.find("# Trajectory prediction"),
                                                              r.out.find("\nwrote ") - r.out.find("# Trajectory prediction")));

  const auto j = load_json(out + "/trajectory_eval.json");
  EXPECT_EQ(j["format"], "relnwm-trajectory-eval/1");
  EXPECT_EQ(j["config"]["split"], "test");
  EXPECT_EQ(j["config"]["samples_total"], 2);
  EXPECT_EQ(j["config"]["protocol"]["first_curr_time"], 3);
  EXPECT_EQ(j["config"]["protocol"]["stride"], 8);
  EXPECT_EQ(j["config"]["planner"]["samples"], 16);
  EXPECT_EQ(j["config"]["encoder_id"], "dinov3_vits16_random_seed1");
  EXPECT_DOUBLE_EQ(j["config"]["baseline_step_m"].get<double>(), 0.05);
  ASSERT_EQ(j["samples"].size(), 2u);
  double ate_sum = 0;
  int below = 0;
  for (int i = 0; i < 2; ++i) {
    const auto& s = j["samples"][i];
    EXPECT_EQ(s["trajectory"], "drive");
    EXPECT_EQ(s["curr_time"], 3 + 8 * i);
    EXPECT_EQ(s["goal_frame"], 11 + 8 * i);
    EXPECT_EQ(s["context_frames"], Json::array({8 * i, 8 * i + 1, 8 * i + 2, 8 * i + 3}));
    EXPECT_EQ(s["seed"], 5 + i);
    ASSERT_EQ(s["true_units"].size(), 8u);
    ASSERT_EQ(s["planned_units"].size(), 8u);
    for (int k = 0; k < 8; ++k) {
      EXPECT_NEAR(s["true_units"][k][0].get<double>(), 0.4 * (k + 1), 1e-9);
      EXPECT_NEAR(s["true_units"][k][1].get<double>(), 0.0, 1e-9);
      EXPECT_NEAR(s["planned_m"][k][0].get<double>(), 0.25 * s["planned_units"][k][0].get<double>(), 1e-9);
    }
    // the record's ATE is the RMSE of its own positions
    double sq = 0;
    for (int k = 0; k < 8; ++k)
      sq += std::pow(s["planned_units"][k][0].get<double>() - s["true_units"][k][0].get<double>(), 2) +
            std::pow(s["planned_units"][k][1].get<double>() - s["true_units"][k][1].get<double>(), 2);
    EXPECT_NEAR(s["ate_units"].get<double>(), std::sqrt(sq / 8), 1e-9);
    EXPECT_NEAR(s["ate_m"].get<double>(), 0.25 * s["ate_units"].get<double>(), 1e-9);
    EXPECT_NEAR(s["baselines"]["zero_motion"]["ate_units"].get<double>(), 0.4 * std::sqrt(25.5), 1e-9);
    EXPECT_NEAR(s["baselines"]["zero_motion"]["rpe_units"].get<double>(), 0.4, 1e-9);
    EXPECT_TRUE(s["best_energy"].is_number());
    EXPECT_TRUE(s["true_energy"].is_number());
    below += s["best_energy"].get<double>() < s["true_energy"].get<double>();
    EXPECT_GE(s["plan_ms"].get<double>(), 0.0);
    ate_sum += s["ate_units"].get<double>();
  }
  EXPECT_NEAR(j["summary"]["energy"]["plan_below_true_share"].get<double>(), below / 2.0, 1e-9);
  const auto& summary = j["summary"]["planner"];
  EXPECT_EQ(summary["samples"], 2);
  EXPECT_NEAR(summary["ate_units"]["mean"].get<double>(), ate_sum / 2, 1e-9);
  ASSERT_EQ(j["summary"]["methods"].size(), 3u);
  EXPECT_NEAR(j["summary"]["methods"][1]["rpe_m"]["mean"].get<double>(), 0.1, 1e-9);

  const auto png = robot::load_image(out + "/trajectory_eval.png");
  EXPECT_EQ(png.width, 6 + 2 * (256 + 6));  // 2 samples: one row of 2 panels
  EXPECT_EQ(png.height, 28 + 6 + 256 + 6);

  // --max-samples 1 takes sample 0 with the same seed, so the same plan; --json elsewhere
  const auto r1 = run(f.eval("--weights " + f.weights + " --out " + f.dir.file("out1") + " --seed 5 --max-samples 1 --plots 0 --json " +
                             f.dir.file("one/e.json")));
  ASSERT_EQ(r1.code, 0) << r1.err;
  const auto j1 = load_json(f.dir.file("one/e.json"));
  ASSERT_EQ(j1["samples"].size(), 1u);
  EXPECT_EQ(j1["config"]["samples_evaluated"], 1);
  EXPECT_EQ(j1["samples"][0]["planned_units"], j["samples"][0]["planned_units"]);
  EXPECT_FALSE(std::filesystem::exists(f.dir.file("out1/trajectory_eval.png")));
  EXPECT_FALSE(std::filesystem::exists(f.dir.file("out1/trajectory_eval.json")));
}

// One action step is one frame of the model's data: a 2 Hz model plans 0.5 s steps whatever the
// planner file says (0.25 s here), and a dataset at another rate (this one's 4 Hz) is flagged.
TEST(CliEval, TrajectoryPlansAtTheModelsFrameRate) {
  Fixture f;
  const std::string model = f.dir.file("model2hz.safetensors");
  std::ofstream(f.dir.file("model2hz.json"))
      << R"({"state_dim": 32, "dim": 32, "tokens": 4, "depth": 1, "heads": 2, "frequencies": 4, "action_dim": 12,
            "tl_hidden": 16, "metric_waypoint_spacing": 0.25, "frame_rate_hz": 2.0,
            "encoder_id": "dinov3_vits16_random_seed1"})";
  auto r = run("model init --seed 3 --out " + model + " --config " + f.dir.file("model2hz.json"));
  ASSERT_EQ(r.code, 0) << r.err;
  std::ofstream(f.planner) << R"({"samples": 8, "iterations": 1, "elites": 2, "step_seconds": 0.25})";
  const std::string out = f.dir.file("out");
  r = run("eval trajectory --data " + f.data + " --model " + model + " --planner " + f.planner +
          " --threads 1 --batch 1 --no-progress --weights " + f.weights + " --out " + out + " --max-samples 1 --plots 0");
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  const auto j = load_json(out + "/trajectory_eval.json");
  EXPECT_DOUBLE_EQ(j["config"]["planner"]["step_seconds"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(j["config"]["planner"]["metric_waypoint_spacing"].get<double>(), 0.25);
  EXPECT_NE(r.err.find("frame_rate_mismatch"), std::string::npos) << r.err;
}

TEST(CliEval, TrajectoryFromAFeatureCacheAndItsChecks) {
  Fixture f;
  const std::string cache = f.dir.file("cache"), out = f.dir.file("out");
  auto r = run("dataset encode --data " + f.data + " --weights " + f.weights + " --out " + cache + " --split test --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  r = run(f.eval("--cache " + cache + " --out " + out + " --plots 2"));
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  const auto j = load_json(out + "/trajectory_eval.json");
  EXPECT_EQ(j["config"]["states_from"], "cache");
  EXPECT_EQ(j["samples"].size(), 2u);
  EXPECT_NEAR(j["summary"]["methods"][1]["ate_units"]["mean"].get<double>(), 0.4 * std::sqrt(25.5), 1e-9);
  EXPECT_EQ(j["summary"]["states_frames"], 9);  // 0..3 and goal 11, 8..11 and goal 19: 11 read once
  // a cache pooled differently is refused, naming the field
  r = run("dataset encode --data " + f.data + " --weights " + f.weights + " --out " + f.dir.file("cache1") +
          " --pool 1 --split test --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  r = run(f.eval("--cache " + f.dir.file("cache1") + " --out " + out));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("state_pool is 1 but the model"), std::string::npos) << r.err;
  // an encoder other than the model's is refused
  const auto other = small_weights(f.dir, 2);
  r = run(f.eval("--weights " + other + " --out " + out));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("dinov3_vits16_random_seed2"), std::string::npos) << r.err;
  // usage
  EXPECT_EQ(run(f.eval("--out " + out)).code, 2);  // neither --weights nor --cache
  EXPECT_EQ(run(f.eval("--weights " + f.weights + " --cache " + cache)).code, 2);
  EXPECT_EQ(run("eval frobnicate").code, 2);
  EXPECT_EQ(run("eval").code, 2);
  const auto h = run("eval --help");
  EXPECT_EQ(h.code, 0);
  EXPECT_NE(h.out.find("trajectory"), std::string::npos);
  // no samples: a split whose trajectories are too short
  r = run(f.eval("--weights " + f.weights + " --split train --out " + out));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("12 frames one sample needs"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace relnwm
