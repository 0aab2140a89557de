// A 2-D occupancy grid of a simulated world (walls and furniture footprints, seen from above) with
// what evaluation needs from it: collision-free poses with a clearance, and free-path (geodesic)
// distances for SPL with the robot's radius inflated.
//
//   OccupancyGrid g(bounds, 0.05);        // cells of 5 cm, all free
//   g.fill_rect(wall); g.fill_disc(x, y, r);
//   g.finalize();                         // outside of the outer walls -> occupied; clearances
//   engine::Rng rng(seed);
//   Pose2 start = g.sample_free_pose(rng, 0.35);
//   double d = g.geodesic_distance(start, goal, 0.25);   // +inf when unreachable
//   auto path = g.geodesic_path(start.x, start.y, goal.x, goal.y, 0.25);  // empty when unreachable
//
// Cell (ix, iy) covers [x0 + ix·res, x0 + (ix+1)·res) × [y0 + iy·res, ...); row iy = 0 is the
// south edge (smallest y).
#pragma once

#include <cstdint>
#include <vector>

#include "engine/rng.hpp"

namespace relnwm::robot::sim {

/// A planar pose in the world frame: metres, yaw in radians counter-clockwise from +x.
struct Pose2 {
  double x = 0, y = 0, yaw = 0;
};

/// A point in the world frame, metres.
struct Point {
  double x = 0, y = 0;
};

/// An axis-aligned rectangle [x0, x1] × [y0, y1], metres.
struct Rect {
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  double width() const { return x1 - x0; }
  double depth() const { return y1 - y0; }
  bool contains(double x, double y) const { return x >= x0 && x <= x1 && y >= y0 && y <= y1; }
};

class OccupancyGrid {
 public:
  enum Cell : std::uint8_t { free = 0, occupied = 1, outside = 2 };

  OccupancyGrid() = default;
  /// A grid covering `bounds` (rounded outwards to whole cells), everything free.
  OccupancyGrid(const Rect& bounds, double resolution);

  /// Marks every cell the rectangle touches (cells are inflated by half a cell: conservative).
  void fill_rect(const Rect& r);
  void fill_disc(double cx, double cy, double radius);
  /// Marks free cells that the grid's border reaches without crossing an occupied cell as outside
  /// (so the outer walls must be closed), then computes every cell's clearance. Call once, after
  /// the last fill.
  void finalize();

  int width() const { return width_; }
  int height() const { return height_; }
  double resolution() const { return res_; }
  double x0() const { return x0_; }
  double y0() const { return y0_; }
  Cell at(int ix, int iy) const { return static_cast<Cell>(cells_[index(ix, iy)]); }
  const std::vector<std::uint8_t>& cells() const { return cells_; }

  bool in_bounds(int ix, int iy) const { return ix >= 0 && iy >= 0 && ix < width_ && iy < height_; }
  int cell_x(double x) const;
  int cell_y(double y) const;
  double centre_x(int ix) const { return x0_ + (ix + 0.5) * res_; }
  double centre_y(int iy) const { return y0_ + (iy + 0.5) * res_; }

  /// Distance (m) from the point's cell to the nearest occupied or outside cell's edge; 0 when the
  /// cell itself is not free. Exact Euclidean distance between cell centres minus half a cell.
  double clearance(double x, double y) const;
  /// Whether a disc of `radius` at (x, y) touches nothing (to the grid's resolution).
  bool is_free(double x, double y, double radius) const { return clearance(x, y) >= radius; }

  /// A pose at a free cell centre with at least `clearance` metres to every obstacle, uniform over
  /// such cells, yaw uniform in [-π, π). Throws relnwm::Error when no cell qualifies.
  Pose2 sample_free_pose(engine::Rng& rng, double clearance) const;

  /// The shortest path length (m) from a to b through cells with clearance >= radius, on the
  /// 16-connected grid (moves of (1,0), (1,1) and (2,1): at most ~2.7% longer than the true
  /// any-angle path), between the cells holding a and b. +inf when either end is not free or b is
  /// unreachable.
  double geodesic_distance(double ax, double ay, double bx, double by, double radius) const;
  /// The path geodesic_distance measures: the centres of the cells it passes, from a's cell to b's
  /// (consecutive points one (1,0), (1,1) or (2,1) move apart; the polyline's length is the
  /// geodesic distance). Empty when either end is not free or b is unreachable.
  std::vector<Point> geodesic_path(double ax, double ay, double bx, double by, double radius) const;

 private:
  // Dijkstra from a's cell to b's; the length in metres (+inf when unreachable) and, when `path`
  // is given, the cells from a to b.
  double search(double ax, double ay, double bx, double by, double radius, std::vector<std::uint32_t>* path) const;
  std::size_t index(int ix, int iy) const { return static_cast<std::size_t>(iy) * width_ + ix; }

  double x0_ = 0, y0_ = 0, res_ = 0.05;
  int width_ = 0, height_ = 0;
  std::vector<std::uint8_t> cells_;
  std::vector<float> clearance_;  // metres, per cell, after finalize()
};

}  // namespace relnwm::robot::sim
