// One plan from images (server/image_planner.cpp), on a small random encoder and world model.
#include "server/image_planner.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "tests/server/small_nets.hpp"

namespace relnwm::server {
namespace {

using test::pattern_image;

// One action step is one frame of the model's training data: a 2 Hz model plans 0.5 s steps, so
// the forward bound is max_forward_mps · 0.5 s / spacing, whatever step_seconds the config says.
TEST(ImagePlanner, StepsAtTheModelsFrameRate) {
  auto mc = test::small_model();  // metric_waypoint_spacing 0.2
  mc.frame_rate_hz = 2.0;
  const engine::VitEncoder encoder{test::small_vit(), engine::init_vit_weights(test::small_vit(), 1)};
  const engine::WorldModel model{mc, engine::init_world_model_weights(mc, 2, false)};
  ImagePlanner planner(encoder, model, /*threads=*/1);
  engine::PlannerConfig pc;  // step_seconds 0.25, the 4 Hz default
  pc.samples = 16;
  pc.iterations = 1;
  pc.elites = 4;
  pc.init_std = {5.0, 0.1, 0.1};  // wide in x: many samples clip at the forward bound
  std::vector<robot::RgbImage> context;
  for (int k = 0; k < mc.history; ++k) context.push_back(pattern_image(k));
  const auto r = planner.plan(context, pattern_image(9), pc);

  const float hi = static_cast<float>(pc.max_forward_mps * 0.5 / mc.metric_waypoint_spacing);  // 2 units
  const auto& a = r.plan.candidate_actions;
  const int h = r.plan.horizon;
  ASSERT_EQ(a.size(), static_cast<std::size_t>(pc.samples) * h * 3);
  // sample 0 of the single iteration is the initial mean: the middle of [0, hi] in x
  for (int k = 0; k < h; ++k) EXPECT_FLOAT_EQ(a[3 * k], 0.5f * hi) << "step " << k;
  float max_x = 0;
  for (std::size_t i = 0; i < a.size(); i += 3) max_x = std::max(max_x, a[i]);
  EXPECT_FLOAT_EQ(max_x, hi);
}

}  // namespace
}  // namespace relnwm::server
