#include "robot/sim/occupancy.hpp"

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>
#include <queue>

#include "engine/core/error.hpp"

namespace relnwm::robot::sim {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// The 1-D squared Euclidean distance transform of Felzenszwalb & Huttenlocher (2012): d[i] =
// min_j (i - j)² + f[j], in O(n). f holds 0 at obstacles and "infinity" (a large finite value,
// so the parabola intersections stay finite) elsewhere.
void edt_1d(const std::vector<double>& f, std::vector<double>& d, std::vector<int>& v, std::vector<double>& z) {
  const int n = static_cast<int>(f.size());
  int k = 0;
  v[0] = 0;
  z[0] = -kInf;
  z[1] = kInf;
  for (int q = 1; q < n; ++q) {
    auto meet = [&](int p) {
      return ((f[q] + static_cast<double>(q) * q) - (f[p] + static_cast<double>(p) * p)) / (2.0 * (q - p));
    };
    double s = meet(v[k]);
    while (s <= z[k]) s = meet(v[--k]);  // z[0] = -inf ends the loop
    ++k;
    v[k] = q;
    z[k] = s;
    z[k + 1] = kInf;
  }
  k = 0;
  for (int q = 0; q < n; ++q) {
    while (z[k + 1] < q) ++k;
    const double dq = q - v[k];
    d[q] = dq * dq + f[v[k]];
  }
}

}  // namespace

OccupancyGrid::OccupancyGrid(const Rect& bounds, double resolution) : res_(resolution) {
  if (!(resolution > 0) || !(bounds.x1 > bounds.x0) || !(bounds.y1 > bounds.y0))
    throw Error("occupancy grid: empty bounds or non-positive resolution");
  x0_ = std::floor(bounds.x0 / res_) * res_;
  y0_ = std::floor(bounds.y0 / res_) * res_;
  width_ = static_cast<int>(std::ceil((bounds.x1 - x0_) / res_ - 1e-9));
  height_ = static_cast<int>(std::ceil((bounds.y1 - y0_) / res_ - 1e-9));
  cells_.assign(static_cast<std::size_t>(width_) * height_, free);
}

int OccupancyGrid::cell_x(double x) const { return static_cast<int>(std::floor((x - x0_) / res_)); }
int OccupancyGrid::cell_y(double y) const { return static_cast<int>(std::floor((y - y0_) / res_)); }

void OccupancyGrid::fill_rect(const Rect& r) {
  // cells whose centre lies within the rectangle grown by half a cell: every touched cell
  const double h = 0.5 * res_;
  const int ix0 = std::max(0, static_cast<int>(std::ceil((r.x0 - h - x0_) / res_ - 0.5)));
  const int ix1 = std::min(width_ - 1, static_cast<int>(std::floor((r.x1 + h - x0_) / res_ - 0.5)));
  const int iy0 = std::max(0, static_cast<int>(std::ceil((r.y0 - h - y0_) / res_ - 0.5)));
  const int iy1 = std::min(height_ - 1, static_cast<int>(std::floor((r.y1 + h - y0_) / res_ - 0.5)));
  for (int iy = iy0; iy <= iy1; ++iy)
    for (int ix = ix0; ix <= ix1; ++ix) cells_[index(ix, iy)] = occupied;
}

void OccupancyGrid::fill_disc(double cx, double cy, double radius) {
  const double reach = radius + 0.5 * res_ * std::sqrt(2.0);
  const int ix0 = std::max(0, cell_x(cx - reach)), ix1 = std::min(width_ - 1, cell_x(cx + reach));
  const int iy0 = std::max(0, cell_y(cy - reach)), iy1 = std::min(height_ - 1, cell_y(cy + reach));
  for (int iy = iy0; iy <= iy1; ++iy)
    for (int ix = ix0; ix <= ix1; ++ix) {
      // the cell's nearest point to the centre
      const double nx = std::clamp(cx, x0_ + ix * res_, x0_ + (ix + 1) * res_);
      const double ny = std::clamp(cy, y0_ + iy * res_, y0_ + (iy + 1) * res_);
      if ((nx - cx) * (nx - cx) + (ny - cy) * (ny - cy) <= radius * radius) cells_[index(ix, iy)] = occupied;
    }
}

void OccupancyGrid::finalize() {
  // outside: flood fill from the border through free cells (4-connected, so a closed wall stops it)
  std::deque<std::pair<int, int>> todo;
  auto seed = [&](int ix, int iy) {
    auto& c = cells_[index(ix, iy)];
    if (c == free) {
      c = outside;
      todo.emplace_back(ix, iy);
    }
  };
  for (int ix = 0; ix < width_; ++ix) {
    seed(ix, 0);
    seed(ix, height_ - 1);
  }
  for (int iy = 0; iy < height_; ++iy) {
    seed(0, iy);
    seed(width_ - 1, iy);
  }
  while (!todo.empty()) {
    const auto [ix, iy] = todo.front();
    todo.pop_front();
    if (ix > 0) seed(ix - 1, iy);
    if (ix + 1 < width_) seed(ix + 1, iy);
    if (iy > 0) seed(ix, iy - 1);
    if (iy + 1 < height_) seed(ix, iy + 1);
  }

  // clearance: exact Euclidean distance transform (rows, then columns) to the nearest blocked cell
  const double big = 1e12;
  const int n = std::max(width_, height_);
  std::vector<double> grid(cells_.size()), f(n), d(n), z(n + 1);
  std::vector<int> v(n);
  for (std::size_t i = 0; i < cells_.size(); ++i) grid[i] = cells_[i] == free ? big : 0.0;
  f.resize(width_);
  d.resize(width_);
  for (int iy = 0; iy < height_; ++iy) {
    for (int ix = 0; ix < width_; ++ix) f[ix] = grid[index(ix, iy)];
    edt_1d(f, d, v, z);
    for (int ix = 0; ix < width_; ++ix) grid[index(ix, iy)] = d[ix];
  }
  f.resize(height_);
  d.resize(height_);
  for (int ix = 0; ix < width_; ++ix) {
    for (int iy = 0; iy < height_; ++iy) f[iy] = grid[index(ix, iy)];
    edt_1d(f, d, v, z);
    for (int iy = 0; iy < height_; ++iy) grid[index(ix, iy)] = d[iy];
  }
  clearance_.resize(cells_.size());
  for (std::size_t i = 0; i < cells_.size(); ++i)
    clearance_[i] = cells_[i] == free ? static_cast<float>((std::sqrt(grid[i]) - 0.5) * res_) : 0.0f;
}

double OccupancyGrid::clearance(double x, double y) const {
  const int ix = cell_x(x), iy = cell_y(y);
  if (!in_bounds(ix, iy) || clearance_.empty()) return 0.0;
  return clearance_[index(ix, iy)];
}

Pose2 OccupancyGrid::sample_free_pose(engine::Rng& rng, double clearance) const {
  RELNWM_DEMAND(!clearance_.empty());
  std::vector<std::uint32_t> candidates;
  for (std::size_t i = 0; i < clearance_.size(); ++i)
    if (cells_[i] == free && clearance_[i] >= clearance) candidates.push_back(static_cast<std::uint32_t>(i));
  if (candidates.empty())
    throw Error("occupancy grid: no free cell with " + std::to_string(clearance) + " m clearance");
  const std::uint32_t c = candidates[rng.next_u64() % candidates.size()];
  // yaw from integer bits scaled by π in double: no libm call, the same on every machine
  const double yaw = static_cast<double>(rng.uniform_pm1()) * 3.14159265358979323846;
  return {centre_x(static_cast<int>(c % width_)), centre_y(static_cast<int>(c / width_)), yaw};
}

double OccupancyGrid::geodesic_distance(double ax, double ay, double bx, double by, double radius) const {
  return search(ax, ay, bx, by, radius, nullptr);
}

std::vector<Point> OccupancyGrid::geodesic_path(double ax, double ay, double bx, double by, double radius) const {
  std::vector<std::uint32_t> cells;
  std::vector<Point> path;
  if (std::isinf(search(ax, ay, bx, by, radius, &cells))) return path;
  path.reserve(cells.size());
  for (const auto c : cells) path.push_back({centre_x(static_cast<int>(c % width_)), centre_y(static_cast<int>(c / width_))});
  return path;
}

double OccupancyGrid::search(double ax, double ay, double bx, double by, double radius,
                             std::vector<std::uint32_t>* path) const {
  RELNWM_DEMAND(!clearance_.empty());
  const int sx = cell_x(ax), sy = cell_y(ay), gx = cell_x(bx), gy = cell_y(by);
  if (!in_bounds(sx, sy) || !in_bounds(gx, gy)) return kInf;
  auto passable = [&](int ix, int iy) {
    return in_bounds(ix, iy) && cells_[index(ix, iy)] == free && clearance_[index(ix, iy)] >= radius;
  };
  if (!passable(sx, sy) || !passable(gx, gy)) return kInf;

  struct Move {
    int dx, dy;
    double cost;
  };
  const double s2 = std::sqrt(2.0), s5 = std::sqrt(5.0);
  const Move moves[16] = {{1, 0, 1},   {-1, 0, 1},  {0, 1, 1},   {0, -1, 1},   {1, 1, s2},   {1, -1, s2},
                          {-1, 1, s2}, {-1, -1, s2}, {2, 1, s5},  {2, -1, s5},  {-2, 1, s5},  {-2, -1, s5},
                          {1, 2, s5},  {-1, 2, s5},  {1, -2, s5}, {-1, -2, s5}};
  std::vector<double> dist(cells_.size(), kInf);
  std::vector<std::uint32_t> parent(path ? cells_.size() : 0);
  using Item = std::pair<double, std::uint32_t>;
  std::priority_queue<Item, std::vector<Item>, std::greater<>> heap;
  const std::size_t start = index(sx, sy), goal = index(gx, gy);
  dist[start] = 0;
  heap.emplace(0.0, static_cast<std::uint32_t>(start));
  while (!heap.empty()) {
    const auto [du, u] = heap.top();
    heap.pop();
    if (du > dist[u]) continue;
    if (u == goal) {
      if (path) {
        path->clear();
        for (std::uint32_t c = u; c != start; c = parent[c]) path->push_back(c);
        path->push_back(static_cast<std::uint32_t>(start));
        std::reverse(path->begin(), path->end());
      }
      return du * res_;
    }
    const int ux = static_cast<int>(u % width_), uy = static_cast<int>(u / width_);
    for (const auto& m : moves) {
      const int vx = ux + m.dx, vy = uy + m.dy;
      if (!passable(vx, vy)) continue;
      // a diagonal or knight move must not cut a blocked corner: the cells it sweeps are passable
      if (m.dx != 0 && m.dy != 0) {
        if (std::abs(m.dx) == 1 && std::abs(m.dy) == 1) {
          if (!passable(ux + m.dx, uy) || !passable(ux, uy + m.dy)) continue;
        } else if (std::abs(m.dx) == 2) {
          if (!passable(ux + m.dx / 2, uy) || !passable(ux + m.dx / 2, uy + m.dy)) continue;
        } else {
          if (!passable(ux, uy + m.dy / 2) || !passable(ux + m.dx, uy + m.dy / 2)) continue;
        }
      }
      const std::size_t vi = index(vx, vy);
      const double dv = du + m.cost;
      if (dv < dist[vi]) {
        dist[vi] = dv;
        if (path) parent[vi] = u;
        heap.emplace(dv, static_cast<std::uint32_t>(vi));
      }
    }
  }
  return kInf;
}

}  // namespace relnwm::robot::sim
