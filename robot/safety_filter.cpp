#include "robot/safety_filter.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "engine/core/error.hpp"

namespace relnwm::robot {

void SafetyConfig::validate() const {
  if (!(radius_m > 0)) throw Error("safety.radius_m must be > 0");
  if (!(margin_m >= 0)) throw Error("safety.margin_m must be >= 0");
  if (!(decel_mps2 > 0)) throw Error("safety.decel_mps2 must be > 0");
  if (!(steer_range_m >= 0)) throw Error("safety.steer_range_m must be >= 0");
  if (!(steer_gain >= 0)) throw Error("safety.steer_gain must be >= 0");
  if (!(max_scan_age_s > 0)) throw Error("safety.max_scan_age_s must be > 0");
  if (!(latency_s >= 0 && latency_s <= 2)) throw Error("safety.latency_s must be in [0, 2]");
}

SafetyFilter::SafetyFilter(SafetyConfig config) : config_(config) { config_.validate(); }

double SafetyFilter::clearance(const std::vector<std::pair<double, double>>& points, double ux, double uy,
                               double range_max) const {
  const double r = config_.radius_m;
  double free = range_max;
  for (const auto& [px, py] : points) {
    const double along = px * ux + py * uy;       // how far ahead along the motion
    const double across = std::abs(px * uy - py * ux);  // how far from its line
    if (across >= r || along < -r) continue;      // outside the swept corridor, or behind
    // the disc touches the point once its centre is this far along
    free = std::min(free, std::max(0.0, along - std::sqrt(r * r - across * across)));
  }
  return free;
}

SafetyResult SafetyFilter::filter(const Velocity& v, const Scan* scan, double now) const {
  SafetyResult out;
  out.velocity = v;
  if (!config_.enabled) return out;
  const double speed = std::hypot(v.vx, v.vy);
  if (!scan || !(now - scan->stamp <= config_.max_scan_age_s)) {
    out.clearance_m = 0;
    if (speed > 0) {
      out.velocity.vx = out.velocity.vy = 0;
      out.limited = true;
      char buf[64];
      std::snprintf(buf, sizeof buf, "no scan for %.2f s", scan ? now - scan->stamp : now);
      out.why = scan ? buf : "no scan";
    }
    return out;
  }
  std::vector<std::pair<double, double>> points;
  points.reserve(scan->ranges.size());
  for (std::size_t i = 0; i < scan->ranges.size(); ++i) {
    const double d = scan->ranges[i];
    if (!std::isfinite(d) || d > scan->range_max || d <= 0) continue;
    const double a = scan->angle_min + static_cast<double>(i) * scan->angle_step;
    points.emplace_back(d * std::cos(a), d * std::sin(a));
  }
  out.clearance_m = scan->range_max;
  if (speed == 0) return out;
  double vx = v.vx, vy = v.vy;
  // steer: returns within steer_range of the footprint push sideways (never into the motion's
  // opposite: only the component across the motion), in proportion to the speed
  if (config_.steer_range_m > 0 && config_.steer_gain > 0) {
    const double ux = vx / speed, uy = vy / speed;
    double left = 0, right = 0;  // the deepest intrusion on each side
    for (const auto& [px, py] : points) {
      const double dist = std::hypot(px, py) - config_.radius_m;
      if (dist >= config_.steer_range_m) continue;
      const double ahead = px * ux + py * uy;
      if (ahead < 0) continue;  // behind: moving away already
      const double intrusion = 1.0 - std::max(0.0, dist) / config_.steer_range_m;
      double& side = px * -uy + py * ux > 0 ? left : right;
      side = std::max(side, intrusion);
    }
    const double push = right - left;  // along the left normal (-uy, ux): away from the nearer side
    if (push != 0) {
      vx += -uy * push * config_.steer_gain * speed;
      vy += ux * push * config_.steer_gain * speed;
      out.limited = true;
      out.why = "steered away from a return beside the path";
    }
  }
  // brake: the speed the free distance along the (steered) motion allows
  const double s = std::hypot(vx, vy);
  if (s > 0) {
    const double free = clearance(points, vx / s, vy / s, scan->range_max);
    out.clearance_m = free;
    // stopping distance with a reaction time L (the command's latency and the scan's age, walked at
    // speed v before braking): v L + v^2 / 2a <= free - margin
    const double a = config_.decel_mps2, L = config_.latency_s + std::max(0.0, now - scan->stamp);
    const double allowed = -a * L + std::sqrt(a * a * L * L + 2 * a * std::max(0.0, free - config_.margin_m));
    if (allowed < s) {
      vx *= allowed / s;
      vy *= allowed / s;
      out.limited = true;
      char buf[64];
      std::snprintf(buf, sizeof buf, "a return %.2f m ahead", free);
      out.why = buf;
    }
  }
  out.velocity.vx = vx;
  out.velocity.vy = vy;
  return out;
}

}  // namespace relnwm::robot
