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
                     " --threads 1 --precision 0.9");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(slurp(out));
  ASSERT_EQ(j["samples"].size(), 12u);
  for (const auto& s : j["samples"]) {
    EXPECT_LE(s["distance_m"].get<double>(), 3.5 + 1e-9);
    EXPECT_LE(s["heading_rad"].get<double>(), M_PI / 4 + 1e-6);
    EXPECT_GE(s["energy"].get<double>(), -1e-6);
  }
  ASSERT_EQ(j["thresholds"].size(), 30u);
  // precision is by definition of the samples: recompute one row
  const auto& row = j["thresholds"][9];  // 0.05
  int declared = 0, good = 0;
  for (const auto& s : j["samples"])
    if (s["energy"].get<double>() <= row["arrival_energy"].get<double>()) {
      ++declared;
      good += s["distance_m"].get<double>() <= 1.0;
    }
  EXPECT_EQ(row["declared"], declared);
  if (declared) {
    EXPECT_NEAR(row["precision"].get<double>(), static_cast<double>(good) / declared, 1e-12);
  }
  EXPECT_GE(j["recommended_arrival_energy"].get<double>(), 0.0);
  EXPECT_NE(r.out.find("recommended arrival_energy"), std::string::npos) << r.out;
  EXPECT_NE(slurp(dir.file("cal/arrival.md")).find("| distance (m) |"), std::string::npos);
  // the model was made for the small encoder: the default one is refused, naming both
  const auto refused = run("eval arrival --goals 1 --json " + dir.file("x.json") + " --model " + model);
  EXPECT_EQ(refused.code, 1);
  EXPECT_NE(refused.err.find("dinov3_vits16_random_seed0"), std::string::npos) << refused.err;
}

}  // namespace
}  // namespace relnwm
