#include "server/topo_memory.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <queue>

#include "engine/core/error.hpp"

namespace relnwm::server {

namespace {
constexpr double kTwoPi = 6.283185307179586;
constexpr double kRobotRadius = 0.3;  // the corridor a direction's free range is measured in (the sim's collider + 5 cm)
double dist(const engine::Pose2& a, const engine::Pose2& b) { return std::hypot(a.x - b.x, a.y - b.y); }
}  // namespace

void MemoryConfig::validate() const {
  if (!(node_spacing_m > 0.2 && node_spacing_m <= 10)) throw Error("memory.node_spacing_m: must be in (0.2, 10]");
  if (headings < 2 || headings > 16) throw Error("memory.headings: must be in 2..16");
  if (!(recognise_energy >= 0 && recognise_energy <= 2)) throw Error("memory.recognise_energy: must be in [0, 2]");
  if (!(frontier_clear_m >= 0)) throw Error("memory.frontier_clear_m: must be >= 0");
  if (!(explore_step_m > 0)) throw Error("memory.explore_step_m: must be > 0");
  if (!(explore_speed_mps > 0 && explore_speed_mps <= 2)) throw Error("memory.explore_speed_mps: must be in (0, 2]");
  if (!(distance_weight >= 0)) throw Error("memory.distance_weight: must be >= 0");
  if (max_nodes < 1) throw Error("memory.max_nodes: must be >= 1");
}

TopoMemory::TopoMemory(MemoryConfig config) : config_(std::move(config)) { config_.validate(); }

void TopoMemory::clear() {
  nodes_.clear();
  edges_.clear();
  adjacent_.clear();
  current_ = -1;
}

int TopoMemory::bin_of(double yaw) const {
  const double w = kTwoPi / config_.headings;
  const int b = static_cast<int>(std::lround(yaw / w)) % config_.headings;
  return b < 0 ? b + config_.headings : b;
}

double TopoMemory::bin_yaw(int bin) const { return engine::wrap_angle(bin * kTwoPi / config_.headings); }

double TopoMemory::off_bin(double yaw) const { return std::abs(std::remainder(yaw - bin_yaw(bin_of(yaw)), kTwoPi)); }

void TopoMemory::link(int a, int b) {
  if (a == b || a < 0 || b < 0) return;
  for (int e : adjacent_[a])
    if (edges_[e].a == b || edges_[e].b == b) return;
  edges_.push_back({a, b, dist(nodes_[a].pose, nodes_[b].pose)});
  adjacent_[a].push_back(static_cast<int>(edges_.size()) - 1);
  adjacent_[b].push_back(static_cast<int>(edges_.size()) - 1);
}

int TopoMemory::visit(const engine::Pose2& pose) {
  int nearest = -1;
  double best = std::numeric_limits<double>::infinity();
  for (const auto& n : nodes_)
    if (const double d = dist(n.pose, pose); d < best) best = d, nearest = n.id;
  // the current place holds until the robot is a spacing away from it (no flicker between two)
  if (current_ >= 0 && dist(nodes_[current_].pose, pose) < 0.6 * config_.node_spacing_m) return current_;
  int here = nearest;
  if ((nearest < 0 || best >= config_.node_spacing_m) && static_cast<int>(nodes_.size()) < config_.max_nodes) {
    TopoNode n;
    n.id = static_cast<int>(nodes_.size());
    n.pose = pose;
    const auto h = static_cast<std::size_t>(config_.headings);
    n.energy.assign(h, 2.0f);
    n.state.assign(h, {});
    n.free_m.assign(h, -1.0f);
    n.tried.assign(h, 0);
    n.spent.assign(h, 0);
    nodes_.push_back(std::move(n));
    adjacent_.emplace_back();
    here = nodes_.back().id;
  } else if (best >= 0.6 * config_.node_spacing_m) {
    return current_ >= 0 ? current_ : nearest;  // between places: still at the last one
  }
  link(current_, here);
  current_ = here;
  return here;
}

void TopoMemory::view(int node, double yaw, float energy, std::span<const float> state) {
  if (node < 0 || node >= static_cast<int>(nodes_.size())) return;
  if (off_bin(yaw) > kTwoPi / config_.headings / 4) return;  // within a quarter of a bin's width of its centre
  TopoNode& n = nodes_[node];
  const int b = bin_of(yaw);
  if (energy < n.energy[b]) {
    if (energy < n.energy[b] - 0.02f) n.spent[b] = 0;  // clearly better than what was spent: worth another plan
    n.energy[b] = energy;
    n.state[b].assign(state.begin(), state.end());
  }
}

void TopoMemory::scan(int node, const engine::Pose2& pose, const robot::Scan& s) {
  if (node < 0 || node >= static_cast<int>(nodes_.size()) || s.ranges.empty()) return;
  TopoNode& n = nodes_[node];
  for (int b = 0; b < config_.headings; ++b) {
    // the free length of a robot-wide corridor from the scan's pose along the bin's direction
    const double a = bin_yaw(b) - pose.theta;
    const double ux = std::cos(a), uy = std::sin(a);
    double free = s.range_max;
    for (std::size_t i = 0; i < s.ranges.size(); ++i) {
      const double r = s.ranges[i];
      if (!std::isfinite(r) || r <= 0 || r > s.range_max) continue;
      const double t = s.angle_min + static_cast<double>(i) * s.angle_step;
      const double px = r * std::cos(t), py = r * std::sin(t);
      const double along = px * ux + py * uy, across = px * uy - py * ux;
      if (along <= 0 || std::abs(across) >= kRobotRadius) continue;
      free = std::min(free, along - std::sqrt(kRobotRadius * kRobotRadius - across * across));
    }
    // measured from the place, not the scan's pose (the robot may stand a little off it)
    const double offset = (pose.x - n.pose.x) * std::cos(bin_yaw(b)) + (pose.y - n.pose.y) * std::sin(bin_yaw(b));
    n.free_m[b] = static_cast<float>(std::max(0.0, free + offset));
  }
}

void TopoMemory::rescore(const std::function<float(std::span<const float>)>& energy) {
  for (auto& n : nodes_)
    for (int b = 0; b < config_.headings; ++b) {
      n.energy[b] = n.state[b].empty() ? 2.0f : energy(n.state[b]);
      n.spent[b] = 0;
    }
}

bool TopoMemory::looked_around(int node) const {
  const auto& n = nodes_.at(node);
  return std::all_of(n.state.begin(), n.state.end(), [](const auto& s) { return !s.empty(); });
}

std::vector<double> TopoMemory::distances(int from, std::vector<int>* previous) const {
  const std::size_t n = nodes_.size();
  std::vector<double> d(n, std::numeric_limits<double>::infinity());
  if (previous) previous->assign(n, -1);
  if (from < 0 || from >= static_cast<int>(n)) return d;
  using Item = std::pair<double, int>;
  std::priority_queue<Item, std::vector<Item>, std::greater<>> open;
  d[from] = 0;
  open.push({0, from});
  while (!open.empty()) {
    const auto [du, u] = open.top();
    open.pop();
    if (du > d[u]) continue;
    for (int e : adjacent_[u]) {
      const int v = edges_[e].a == u ? edges_[e].b : edges_[e].a;
      if (du + edges_[e].length_m < d[v]) {
        d[v] = du + edges_[e].length_m;
        if (previous) (*previous)[v] = u;
        open.push({d[v], v});
      }
    }
  }
  return d;
}

std::vector<int> TopoMemory::route(int from, int to) const {
  std::vector<int> previous;
  const auto d = distances(from, &previous);
  if (to < 0 || to >= static_cast<int>(nodes_.size()) || !std::isfinite(d[to])) return {};
  std::vector<int> out;
  for (int v = to; v >= 0; v = previous[v]) out.push_back(v);
  std::reverse(out.begin(), out.end());
  return out;
}

std::optional<TopoMemory::Target> TopoMemory::best_view(int from) const {
  const auto d = distances(from);
  std::optional<Target> best;
  for (const auto& n : nodes_) {
    if (!std::isfinite(d[n.id])) continue;
    for (int b = 0; b < config_.headings; ++b)
      if (!n.state[b].empty() && !n.spent[b] && (!best || n.energy[b] < best->energy))
        best = Target{n.id, b, n.energy[b], d[n.id]};
  }
  return best;
}

bool TopoMemory::is_frontier(int node, int bin) const {
  const TopoNode& n = nodes_.at(node);
  if (n.tried[bin]) return false;
  if (n.free_m[bin] >= 0 && n.free_m[bin] < config_.frontier_clear_m) return false;
  // visited: a place lies that way, within the spacing of the point a spacing ahead
  const double yaw = bin_yaw(bin);
  const engine::Pose2 ahead{n.pose.x + config_.node_spacing_m * std::cos(yaw), n.pose.y + config_.node_spacing_m * std::sin(yaw), 0};
  for (const auto& m : nodes_)
    if (m.id != node && dist(m.pose, ahead) < 0.75 * config_.node_spacing_m) return false;
  return true;
}

std::optional<TopoMemory::Target> TopoMemory::best_frontier(int from) const {
  const auto d = distances(from);
  std::optional<Target> best;
  double best_score = std::numeric_limits<double>::infinity();
  for (const auto& n : nodes_) {
    if (!std::isfinite(d[n.id])) continue;
    for (int b = 0; b < config_.headings; ++b) {
      if (!is_frontier(n.id, b)) continue;
      const float e = n.state[b].empty() ? 1.0f : n.energy[b];  // not seen: no evidence either way
      const double score = e + config_.distance_weight * d[n.id];
      if (score < best_score) best_score = score, best = Target{n.id, b, e, d[n.id]};
    }
  }
  return best;
}

}  // namespace relnwm::server
