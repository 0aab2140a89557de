// Geometric verification of views (robot/view_match.cpp) on the simulator's renders: a view from
// nearly the goal's pose matches it with many homography inliers, one from metres away with few;
// the heading it reports turns toward the goal's view.
#include "robot/view_match.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "engine/rng.hpp"
#include "robot/sim/simulator.hpp"

namespace relnwm::robot {
namespace {

using sim::Pose2;

// measured (seeds 11-14): near views 24-40 inliers at zoom 0.86-0.97, baseline |t|/d 0.05-0.22; 3 m
// back 0-31 inliers at zoom 0.45-0.73, baseline 0.98-3.2; some views face a bare wall and have no
// features at all
TEST(ViewMatch, NearViewsMatchAtUnitZoomFarOnesDoNot) {
  sim::SimConfig cfg;
  int checked = 0;
  auto passes = [](const ViewMatch& m) { return m.inliers >= 20 && m.scale > 0.8 && m.scale < 1.25; };
  for (std::uint64_t seed : {11u, 12u, 13u, 14u}) {
    sim::Simulator s(cfg, seed);
    engine::Rng rng(seed, 5);
    const auto& occ = s.world().grid;
    for (int k = 0; k < 4; ++k) {
      const Pose2 goal = occ.sample_free_pose(rng, 0.6);
      const Pose2 near{goal.x - 0.2 * std::cos(goal.yaw), goal.y - 0.2 * std::sin(goal.yaw), goal.yaw + 0.1};
      const Pose2 far{goal.x - 3.0 * std::cos(goal.yaw), goal.y - 3.0 * std::sin(goal.yaw), goal.yaw};
      if (!occ.is_free(near.x, near.y, 0.3) || !occ.is_free(far.x, far.y, 0.3)) continue;
      const auto g = sim::to_rgb_image(s.render_at(goal));
      const auto mn = match_views(sim::to_rgb_image(s.render_at(near)), g);
      const auto mf = match_views(sim::to_rgb_image(s.render_at(far)), g);
      EXPECT_FALSE(passes(mf)) << "seed " << seed << " goal " << k << ": 3 m away, " << mf.inliers << " inliers at zoom " << mf.scale;
      if (mn.matches < 20) continue;  // a bare wall: nothing to check
      ++checked;
      EXPECT_TRUE(passes(mn)) << "seed " << seed << " goal " << k << ": 0.2 m away, " << mn.inliers << " inliers at zoom " << mn.scale;
      EXPECT_LT(mn.baseline, 0.3) << "seed " << seed << " goal " << k;  // 0.2 m behind, the scene metres away
      if (mf.inliers >= 8) {  // 3 m behind
        EXPECT_GT(mf.baseline, 0.5) << "seed " << seed << " goal " << k;
      }
      // the near view is turned 0.1 rad left of the goal's: the goal's centre is to its right
      EXPECT_NEAR(mn.yaw_rad, -0.1, 0.05) << "seed " << seed << " goal " << k;
    }
  }
  EXPECT_GE(checked, 5);
}

TEST(ViewMatch, FlatImagesHaveNoFeaturesAndBadImagesAreRefused) {
  RgbImage flat{64, 48, std::vector<float>(64 * 48 * 3, 0.5f)};
  const auto m = match_views(flat, flat);
  EXPECT_EQ(m.inliers, 0);
  EXPECT_EQ(m.matches, 0);
  RgbImage bad{64, 48, std::vector<float>(10, 0.5f)};
  EXPECT_THROW(match_views(bad, flat), Error);
}

}  // namespace
}  // namespace relnwm::robot
