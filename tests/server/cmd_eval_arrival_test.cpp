// relnwm eval arrival as a real process: a small random encoder and model, a few goals; the
// table, the recommendation and the samples.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "tests/server/cli_util.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

TEST(CliEvalArrival, MeasuresEnergyAgainstDistanceAndRecommendsAThreshold) {
#if !RELNWM_WITH_SIM
  GTEST_SKIP() << "this build has no simulator";
#endif
  test::TempDir dir;
  const std::string weights = small_weights(dir), model = dir.file("model.safetensors");
  std::ofstream(dir.file("model.json"))
      << R"({"state_dim": 32, "dim": 32, "tokens": 4, "depth": 1, "heads": 2, "frequencies": 4, "action_dim": 12,
            "tl_hidden": 16, "metric_waypoint_spacing": 0.2, "encoder_id": "dinov3_vits16_random_seed1"})";
  ASSERT_EQ(run("model init --seed 3 --out " + model + " --config " + dir.file("model.json")).code, 0);
  const std::string out = dir.file("cal/arrival.json");
  const auto r = run("eval arrival --goals 3 --views 4 --json " + out + " --model " + model + " --weights " + weights +
                     " --threads 1 --precision 0.9 --look-deg 20 --look-step-deg 10 --geometric");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(slurp(out));
  ASSERT_EQ(j["samples"].size(), 12u);
  for (const auto& s : j["samples"]) {
    EXPECT_LE(s["distance_m"].get<double>(), 3.5 + 1e-9);
    EXPECT_LE(s["heading_rad"].get<double>(), M_PI / 4 + 1e-6);
    EXPECT_GE(s["energy"].get<double>(), -1e-6);
    // the look-around includes the view itself, within +-20 degrees
    EXPECT_LE(s["look_energy"].get<double>(), s["energy"].get<double>() + 1e-7);
    EXPECT_LE(std::abs(s["look_heading_rad"].get<double>()), M_PI / 4 + 20 * M_PI / 180 + 1e-6);
  }
  EXPECT_EQ(j["look_deg"].get<double>(), 20);
  for (const auto& s : j["samples"]) EXPECT_GE(s["inliers"].get<int>(), 0);  // --geometric: every view was matched
  EXPECT_EQ(j["geometric_gate"].size(), 9u);
  // precision and recall are by definition of the samples: recompute one row of each decision
  const double candidate = j["arrival_energy"].get<double>();
  for (const char* decision : {"single", "verified"}) {
    ASSERT_GE(j["tables"][decision].size(), 1u) << decision;
    const auto& row = j["tables"][decision].back();
    int declared = 0, good = 0;
    for (const auto& s : j["samples"]) {
      const bool yes = std::string(decision) == "single"
                           ? s["energy"].get<double>() <= row["threshold"].get<double>()
                           : s["energy"].get<double>() <= candidate && s["look_energy"].get<double>() <= row["threshold"].get<double>();
      if (!yes) continue;
      ++declared;
      good += s["distance_m"].get<double>() <= 1.0;
    }
    EXPECT_EQ(row["declared"], declared) << decision;
    if (declared) {
      EXPECT_NEAR(row["precision"].get<double>(), static_cast<double>(good) / declared, 1e-12) << decision;
    }
  }
  const double auc = j["near_below_far"]["single"].is_null() ? 0.5 : j["near_below_far"]["single"].get<double>();
  EXPECT_GE(auc, 0.0);
  EXPECT_LE(auc, 1.0);
  EXPECT_NE(r.out.find("best precision at recall >= 0.60"), std::string::npos) << r.out;
  EXPECT_NE(slurp(dir.file("cal/arrival.md")).find("| distance (m) |"), std::string::npos);
  // with the encoder alone (no model): its own input size and pooling
  const auto alone = run("eval arrival --goals 1 --views 2 --json " + dir.file("alone.json") + " --weights " + weights + " --threads 1");
  ASSERT_EQ(alone.code, 0) << alone.err;
  EXPECT_EQ(nlohmann::json::parse(slurp(dir.file("alone.json")))["image_size"], 224);
  // the model was made for the small encoder: the default one is refused, naming both
  const auto refused = run("eval arrival --goals 1 --json " + dir.file("x.json") + " --model " + model);
  EXPECT_EQ(refused.code, 1);
  EXPECT_NE(refused.err.find("dinov3_vits16_random_seed0"), std::string::npos) << refused.err;
}

}  // namespace
}  // namespace relnwm
