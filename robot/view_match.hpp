// Geometric verification of two views (a candidate arrival against the goal photo): ORB features,
// ratio-tested Hamming matches, and a RANSAC homography between them. Views from nearly the same
// place differ by a rotation and little parallax, which a homography explains; views metres apart
// differ by parallax it does not. The homography's image of the centre column gives the relative
// heading. OpenCV stays here, at the boundary (the engine knows no OpenCV).
//
//   ViewMatch m = match_views(current, goal, {.hfov_deg = 90});
//   if (m.inliers >= 25) ...   // m.yaw_rad: how far to turn (left positive) to face the goal's view
#pragma once

#include "robot/image_io.hpp"

namespace relnwm::robot {

struct ViewMatchOptions {
  int features = 500;       // ORB features per view
  double ratio = 0.8;       // Lowe's ratio test of the two nearest matches
  double ransac_px = 3.0;   // homography inlier threshold at the view's own size
  double hfov_deg = 90.0;   // camera horizontal field of view (for the heading)
};

struct ViewMatch {
  int features_a = 0, features_b = 0;
  int matches = 0;   // after the ratio test
  int inliers = 0;   // of the RANSAC homography (0 when fewer than 8 matches)
  double yaw_rad = 0;  // the goal view's centre seen from view a: turn by this (left positive) to face it
  double scale = 0;    // the homography's zoom at the goal view's centre (1: the same distance to the scene; 0: no homography)
  // the camera's translation relative to the matched plane's distance, |t| / d, of the homography's
  // decompositions (the smallest): ~0 for a turn on the spot, 0.25 for 1 m sideways of a wall 4 m
  // away; -1 without a homography
  double baseline = -1;
};

/// Matches view `a` (the robot's) against view `b` (the goal's); both RGB in [0, 1], any size.
ViewMatch match_views(const RgbImage& a, const RgbImage& b, const ViewMatchOptions& options = {});

}  // namespace relnwm::robot
