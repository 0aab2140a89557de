// A scan-based safety filter between the motion layer's velocity and the base (issue 19 §3): where
// no external local planner takes the waypoints (the G1's FALCO on /way_point), this keeps the
// robot off walls. Pure: the caller brings the scan and the clock.
//
//   SafetyFilter f(config);
//   Velocity safe = f.filter(v, scan, now).velocity;   // robot frame: x forward, y left, ω ccw
//
// The footprint is a disc. Translation is scaled so that the robot can brake to a stop `margin_m`
// before the first return in the corridor it sweeps (v <= sqrt(2 a d)); returns closer than
// `steer_range_m` to the footprint push it sideways, away from them, while it moves; rotation in
// place is never limited (a disc turning touches nothing new). A scan older than `max_scan_age_s`,
// or none, stops the translation: no scan, no sight.
#pragma once

#include <string>
#include <vector>

#include "robot/frame.hpp"
#include "robot/waypoint_follower.hpp"

namespace relnwm::robot {

struct SafetyConfig {
  bool enabled = true;          // off: velocities pass unchanged
  double radius_m = 0.3;        // the footprint's radius around the scan's origin
  double margin_m = 0.1;        // braking ends this far before contact
  double decel_mps2 = 1.0;      // the braking the speed limit assumes
  double steer_range_m = 0.35;  // returns closer than this to the footprint push the robot away
  double steer_gain = 0.6;      // lateral push (m/s) at full intrusion, per m/s of speed
  double max_scan_age_s = 0.3;  // an older scan (or none): no translation
  double latency_s = 0;         // from a command to the base acting on it (beside the scan's age)
  template <class V>
  void visit(V& v) {
    v("enabled", enabled, "filter the motion layer's velocity by the range scan (off: unchanged)");
    v("radius_m", radius_m, "footprint radius around the scan's origin (m)");
    v("margin_m", margin_m, "the robot stops this far before contact (m)");
    v("decel_mps2", decel_mps2, "braking deceleration the speed limit assumes (m/s^2)");
    v("steer_range_m", steer_range_m, "returns closer than this to the footprint push the robot away from them (m)");
    v("steer_gain", steer_gain, "sideways push at full intrusion, per m/s of speed");
    v("max_scan_age_s", max_scan_age_s, "a scan older than this, or none, stops the translation (s)");
    v("latency_s", latency_s,
      "from a command to the base acting on it (s): the robot goes on at its speed this long, and the scan's age, before "
      "braking begins (0 where the scan is of this instant and the base acts at once: the embedded simulator)");
  }
  void validate() const;
};

struct SafetyResult {
  Velocity velocity;
  bool limited = false;     // slowed, stopped or steered
  double clearance_m = 0;   // free distance along the commanded motion (range_max when nothing)
  std::string why;          // "" or what limited it ("no scan for 0.52 s", "a return 0.42 m ahead")
};

class SafetyFilter {
 public:
  explicit SafetyFilter(SafetyConfig config);
  SafetyResult filter(const Velocity& v, const Scan* scan, double now) const;
  /// `v` filtered by the scan `take_scan()` makes at this instant, which is taken only when the
  /// filter is on and `v` translates (turning in place, or standing, needs none).
  template <class TakeScan>
  Velocity filter_now(const Velocity& v, TakeScan&& take_scan) const {
    if (!config_.enabled || (v.vx == 0 && v.vy == 0)) return v;
    const Scan s = take_scan();
    return filter(v, &s, s.stamp).velocity;
  }
  const SafetyConfig& config() const { return config_; }

 private:
  // The free distance along unit direction (ux, uy) for the footprint, over the scan's returns.
  double clearance(const std::vector<std::pair<double, double>>& points, double ux, double uy, double range_max) const;
  SafetyConfig config_;
};

}  // namespace relnwm::robot
