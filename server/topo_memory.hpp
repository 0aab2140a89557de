// The navigator's topological memory (issue 19 §1, docs/design/exploration.md): places about
// node_spacing_m apart in odometry, each with the view it saw in each of `headings` directions
// (the state the goal energy is taken on, and that energy), what the range scan saw free in each
// direction, and edges for the motion between places. It answers the navigator's three questions:
// where the goal looked most like itself (best_view), which unvisited direction to explore next
// (best_frontier: goal evidence and route length), and how to get there (route, over edges the
// robot has walked).
//
//   TopoMemory m(config);
//   int here = m.visit(pose);                    // the node at this pose (new beyond the spacing)
//   m.view(here, yaw, energy, state);            // a frame seen here
//   m.scan(here, pose, scan);                    // what is free around it
//   if (auto t = m.best_view(); t && t->energy <= recognise) ... drive to t->node, face t->bin
//   else if (auto f = m.best_frontier(here)) ... drive to f->node, then along f->bin
//
// Not thread-safe: the navigator's thread owns it; status() is a copy for the API.
#pragma once

#include <functional>
#include <optional>
#include <span>
#include <vector>

#include "engine/se2.hpp"
#include "robot/frame.hpp"

namespace relnwm::server {

struct MemoryConfig {
  bool enabled = true;
  double node_spacing_m = 1.0;      // a new place when the robot is this far from every place
  int headings = 4;                 // view directions per place (90 degrees apart, odometry-aligned)
  double recognise_energy = 0.4;    // a stored view at or below this goal energy: the goal is recognised there
  double frontier_clear_m = 1.0;    // a direction is open when the scan sees at least this much free range along it
  double explore_step_m = 2.5;      // how far a frontier is walked into before the next look-around
  double explore_speed_mps = 0.6;   // walking speed along routes
  double distance_weight = 0.15;    // frontier score = its view's goal energy + this x the route's metres
  int max_nodes = 200;              // places kept: no new ones beyond (a view of the demo model is 75 kB: 60 MB at the cap)

  template <class V>
  void visit(V& v) {
    v("enabled", enabled,
      "keep a topological memory of places and explore frontiers when the goal is not recognised (false: look around "
      "and plan toward the goal only, the behaviour before issue 19)");
    v("node_spacing_m", node_spacing_m, "a new place is made when the robot is this far from every place (m)");
    v("headings", headings, "view directions per place, evenly spaced and aligned with the odometry frame (4: 90 degrees)");
    v("recognise_energy", recognise_energy,
      "a stored view whose goal energy is at or below this counts as seeing the goal: the navigator drives there and "
      "plans toward the goal");
    v("frontier_clear_m", frontier_clear_m,
      "a direction of a place is open for exploration when the range scan saw at least this much free space along it (m; "
      "without a scan every unvisited direction is open until a walk into it fails)");
    v("explore_step_m", explore_step_m, "how far into a frontier the robot walks before it looks around again (m)");
    v("explore_speed_mps", explore_speed_mps, "walking speed along a route between places (m/s)");
    v("distance_weight", distance_weight,
      "frontier ranking: its view's goal energy plus this times the route's length from here (per metre)");
    v("max_nodes", max_nodes, "places kept at most (further ones are not made)");
  }
  void validate() const;
};

struct TopoNode {
  int id = 0;
  engine::Pose2 pose;                    // odometry frame (theta: the heading when it was made)
  std::vector<float> energy;             // per heading: the lowest goal energy seen (2: not seen)
  std::vector<std::vector<float>> state; // per heading: the state of that view (empty: not seen)
  std::vector<float> free_m;             // per heading: free range the scan saw (-1: unknown)
  std::vector<char> tried;               // per heading: walked into from here, or a walk that failed
  std::vector<char> spent;               // per heading: planned toward the goal from this view without reaching it
};

struct TopoEdge {
  int a = 0, b = 0;
  double length_m = 0;
};

class TopoMemory {
 public:
  explicit TopoMemory(MemoryConfig config);
  const MemoryConfig& config() const { return config_; }
  void clear();

  /// The place the robot at `pose` is at: the nearest within node_spacing_m, else a new one (up to
  /// max_nodes), linked by an edge to the previous place visited.
  int visit(const engine::Pose2& pose);
  int current() const { return current_; }
  /// The heading bin of a yaw, and a bin's yaw (bin b looks along b x 360/headings degrees).
  int bin_of(double yaw) const;
  double bin_yaw(int bin) const;
  /// How far `yaw` is from its bin's centre (rad, >= 0).
  double off_bin(double yaw) const;
  /// A frame seen at `node` looking along `yaw` with this goal energy and state: kept when it is the
  /// lowest for its bin (frames more than half a bin's width off centre are not kept).
  void view(int node, double yaw, float energy, std::span<const float> state);
  /// The range scan taken at `pose` (odometry) updates the free range of `node`'s headings.
  void scan(int node, const engine::Pose2& pose, const robot::Scan& scan);
  /// A new goal: every stored view's energy again from its state.
  void rescore(const std::function<float(std::span<const float>)>& energy);
  void mark_tried(int node, int bin) { nodes_.at(node).tried.at(bin) = 1; }
  void mark_spent(int node, int bin) { nodes_.at(node).spent.at(bin) = 1; }
  /// Whether every heading of `node` has a view.
  bool looked_around(int node) const;

  struct Target {
    int node = -1, bin = -1;
    float energy = 2;
    double route_m = 0;
  };
  /// The view most like the goal that no plan from it has yet spent, with its route from `from`.
  std::optional<Target> best_view(int from) const;
  /// The open, untried, unvisited direction with the lowest score (energy + distance_weight x route).
  std::optional<Target> best_frontier(int from) const;
  /// Whether (node, bin) is a frontier: untried, open (or unknown without a scan), and no place lies
  /// that way within the spacing.
  bool is_frontier(int node, int bin) const;
  /// The places from `from` to `to` over edges (both included; empty when not connected).
  std::vector<int> route(int from, int to) const;

  const std::vector<TopoNode>& nodes() const { return nodes_; }
  const std::vector<TopoEdge>& edges() const { return edges_; }

 private:
  /// Route lengths from `from` to every node (infinity: not connected).
  std::vector<double> distances(int from, std::vector<int>* previous = nullptr) const;
  void link(int a, int b);

  MemoryConfig config_;
  std::vector<TopoNode> nodes_;
  std::vector<TopoEdge> edges_;
  std::vector<std::vector<int>> adjacent_;  // edge indices per node
  int current_ = -1;
};

}  // namespace relnwm::server
