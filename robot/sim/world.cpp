#include "robot/sim/world.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>

#include "engine/core/error.hpp"

namespace relnwm::robot::sim {


namespace {

// Whole centimetres: short MJCF and grid rasterisation that cannot depend on the last bit.
double cm(double x) { return std::round(x * 100.0) / 100.0; }

struct Rgb {
  double r, g, b;
};

// The distances that keep the free space connected for the robot: furniture is either flush with
// a wall or at least this far from it and from other furniture (robot diameter 0.5 m + margin).
constexpr double kGap = 0.8;
constexpr double kDoorZone = 1.2;  // kept clear on both sides of a doorway

class Builder {
 public:
  Builder(const WorldConfig& cfg, std::uint64_t seed) : cfg_(cfg), rng_(seed, engine::Rng::stream_of("world")) {}

  World build(std::uint64_t seed) {
    World w;
    w.seed = seed;
    w.config = cfg_;
    w.family = cfg_.family;
    if (w.family == Family::any) w.family = static_cast<Family>(pick(3));
    switch (w.family) {
      case Family::rooms: layout_rooms(); break;
      case Family::corridor: layout_corridor(); break;
      case Family::open: layout_open(); break;
      case Family::any: break;
    }
    bounds_ = rooms_[0].rect;
    for (const auto& r : rooms_) {
      bounds_.x0 = std::min(bounds_.x0, r.rect.x0);
      bounds_.y0 = std::min(bounds_.y0, r.rect.y0);
      bounds_.x1 = std::max(bounds_.x1, r.rect.x1);
      bounds_.y1 = std::max(bounds_.y1, r.rect.y1);
    }
    lights();
    for (std::size_t i = 0; i < rooms_.size(); ++i) dress_room(i, w.family);
    for (const auto& d : doors_) lintel(d);
    ceiling();

    w.bounds = bounds_;
    w.rooms = rooms_;
    w.doors = doors_;
    w.obstacles = obstacles_;
    w.landmarks = landmarks_;
    w.assets_xml = assets_;
    w.bodies_xml = bodies_;
    const double m = 0.5;
    w.grid = OccupancyGrid({bounds_.x0 - m, bounds_.y0 - m, bounds_.x1 + m, bounds_.y1 + m}, cfg_.grid_resolution);
    for (const auto& o : obstacles_) {
      if (o.shape == Obstacle::Shape::box)
        w.grid.fill_rect({o.cx - o.hx, o.cy - o.hy, o.cx + o.hx, o.cy + o.hy});
      else
        w.grid.fill_disc(o.cx, o.cy, o.hx);
    }
    w.grid.finalize();
    return w;
  }

 private:
  // ---- random numbers (engine::Rng: portable) ----
  // At most one draw per full expression: the order in which function arguments are evaluated is
  // unspecified (GCC goes right to left, Clang left to right), and so would be the world.
  double uni(double lo, double hi) { return lo + (hi - lo) * static_cast<double>(rng_.uniform()); }
  int pick(int n) { return static_cast<int>(rng_.next_u64() % static_cast<std::uint64_t>(n)); }
  bool chance(double p) { return static_cast<double>(rng_.uniform()) < p; }

  // Hue in [0, 1), saturation and value in [0, 1] to RGB, without libm.
  static Rgb hsv(double h, double s, double v) {
    const double h6 = (h - std::floor(h)) * 6.0;
    const int sector = std::min(5, static_cast<int>(h6));
    const double f = h6 - sector, p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
    switch (sector) {
      case 0: return {v, t, p};
      case 1: return {q, v, p};
      case 2: return {p, v, t};
      case 3: return {p, q, v};
      case 4: return {t, p, v};
      default: return {v, p, q};
    }
  }
  Rgb colour(double s_lo, double s_hi, double v_lo, double v_hi) {
    const double h = uni(0, 1), s = uni(s_lo, s_hi), v = uni(v_lo, v_hi);
    return hsv(h, s, v);
  }

  static std::string num(double x) {
    char b[32];
    std::snprintf(b, sizeof b, "%.3f", x);
    // trailing zeros off: "1.500" -> "1.5", "2.000" -> "2"
    std::string s(b);
    while (!s.empty() && s.back() == '0') s.pop_back();
    if (!s.empty() && s.back() == '.') s.pop_back();
    return s == "-0" ? "0" : s;
  }
  static std::string rgb(const Rgb& c) { return num(c.r) + " " + num(c.g) + " " + num(c.b); }
  static std::string vec(double a, double b, double c) { return num(a) + " " + num(b) + " " + num(c); }

  // ---- materials: MuJoCo's builtin procedural textures ----
  std::string texture(const std::string& builtin, const Rgb& a, const Rgb& b, const std::string& extra = "") {
    const std::string name = "t" + std::to_string(ntex_++);
    assets_ += "<texture name=\"" + name + "\" type=\"2d\" builtin=\"" + builtin + "\" rgb1=\"" + rgb(a) +
               "\" rgb2=\"" + rgb(b) + "\" width=\"" + std::to_string(cfg_.texture_size) + "\" height=\"" +
               std::to_string(cfg_.texture_size) + "\"" + extra + "/>\n";
    return name;
  }
  std::string material(const std::string& tex, double repeat_per_m, const Rgb* tint = nullptr) {
    const std::string name = "m" + std::to_string(nmat_++);
    assets_ += "<material name=\"" + name + "\"" + (tex.empty() ? "" : " texture=\"" + tex + "\"") +
               " texrepeat=\"" + num(repeat_per_m) + " " + num(repeat_per_m) + "\" texuniform=\"true\"" +
               (tint ? " rgba=\"" + rgb(*tint) + " 1\"" : "") + " specular=\"0.05\" shininess=\"0.1\"/>\n";
    return name;
  }
  // A wall finish: painted with speckles, tiles, panels or a two-tone gradient.
  std::string wall_material() {
    const Rgb base = colour(0.05, 0.55, 0.45, 0.95);
    const Rgb near = {base.r * 0.8, base.g * 0.8, base.b * 0.8};
    switch (pick(4)) {
      case 0: {
        const Rgb mark = colour(0.0, 0.4, 0.2, 0.9);
        return material(texture("flat", base, base, " mark=\"random\" random=\"0.03\" markrgb=\"" + rgb(mark) + "\""), 1.0);
      }
      case 1: return material(texture("checker", base, near), uni(1.0, 3.0));
      case 2: {
        const Rgb mark = colour(0.0, 0.6, 0.1, 0.7);
        return material(texture("flat", base, base, " mark=\"edge\" markrgb=\"" + rgb(mark) + "\""), uni(0.5, 1.2));
      }
      default: {
        const Rgb other = colour(0.1, 0.6, 0.4, 0.9);
        return material(texture("gradient", base, other), uni(0.3, 0.8));
      }
    }
  }
  std::string floor_material() {
    const Rgb a = colour(0.05, 0.5, 0.25, 0.8);
    switch (pick(3)) {
      case 0: return material(texture("checker", a, {a.r * 0.7, a.g * 0.7, a.b * 0.7}), uni(1.0, 2.5));
      case 1: {
        const Rgb mark = colour(0.0, 0.5, 0.1, 0.9);
        return material(texture("flat", a, a, " mark=\"random\" random=\"0.08\" markrgb=\"" + rgb(mark) + "\""), 1.0);
      }
      default: {
        const Rgb mark = colour(0.0, 0.3, 0.1, 0.5);
        return material(texture("flat", a, a, " mark=\"edge\" markrgb=\"" + rgb(mark) + "\""), uni(1.0, 3.0));
      }
    }
  }

  // ---- geoms ----
  void box(double cx, double cy, double cz, double hx, double hy, double hz, const std::string& mat, bool solid,
           const Rgb* rgba = nullptr) {
    bodies_ += "<geom type=\"box\" pos=\"" + vec(cx, cy, cz) + "\" size=\"" + vec(hx, hy, hz) + "\"" +
               (mat.empty() ? "" : " material=\"" + mat + "\"") + (rgba ? " rgba=\"" + rgb(*rgba) + " 1\"" : "") +
               (solid ? " class=\"solid\"" : "") + "/>\n";
  }
  void cylinder(double cx, double cy, double r, double h, const Rgb& c) {
    bodies_ += "<geom type=\"cylinder\" pos=\"" + vec(cx, cy, h / 2) + "\" size=\"" + num(r) + " " + num(h / 2) +
               "\" rgba=\"" + rgb(c) + " 1\" class=\"solid\"/>\n";
  }
  void solid_box(const Rect& r, double height, const std::string& mat, bool wall, const Rgb* rgba = nullptr) {
    const double hx = (r.x1 - r.x0) / 2, hy = (r.y1 - r.y0) / 2;
    box(r.x0 + hx, r.y0 + hy, height / 2, hx, hy, height / 2, mat, true, rgba);
    obstacles_.push_back({Obstacle::Shape::box, r.x0 + hx, r.y0 + hy, hx, hy, height, wall});
  }

  void lights() {
    // Two directional lights from different sides shade each wall orientation differently (a cue
    // for heading); fixed-function lighting without shadows costs nearly nothing to render.
    const double cx = (bounds_.x0 + bounds_.x1) / 2, cy = (bounds_.y0 + bounds_.y1) / 2;
    const double ax = uni(-0.5, 0.5), ay = uni(-0.5, 0.5), bx = uni(-1, 1), by = uni(-1, 1);
    bodies_ += "<light directional=\"true\" castshadow=\"false\" pos=\"" + vec(cx, cy, 10) + "\" dir=\"" +
               vec(ax, ay, -1) + "\" diffuse=\"0.5 0.5 0.5\" specular=\"0 0 0\"/>\n";
    bodies_ += "<light directional=\"true\" castshadow=\"false\" pos=\"" + vec(cx, cy, 10) + "\" dir=\"" +
               vec(bx, by, -0.3) + "\" diffuse=\"0.3 0.3 0.3\" specular=\"0 0 0\"/>\n";
  }

  // The lights shine down, so the ceiling glows a little of its own (emission) to look lit.
  void ceiling() {
    const double t = 0.02, m = cfg_.wall_thickness;
    const Rgb c = colour(0.0, 0.1, 0.85, 0.95);
    const std::string mat = "ceiling";
    assets_ += "<material name=\"" + mat + "\" rgba=\"" + rgb(c) + " 1\" emission=\"0.25\" specular=\"0\"/>\n";
    box((bounds_.x0 + bounds_.x1) / 2, (bounds_.y0 + bounds_.y1) / 2, cfg_.wall_height + t,
        (bounds_.x1 - bounds_.x0) / 2 + m, (bounds_.y1 - bounds_.y0) / 2 + m, t, mat, false);
  }

  void lintel(const Door& d) {
    const double top = cfg_.wall_height, bottom = std::min(2.1, top - 0.2), t = cfg_.wall_thickness / 2;
    const double mid = (d.lo + d.hi) / 2, half = (d.hi - d.lo) / 2, hz = (top - bottom) / 2;
    const Rgb c = {0.85, 0.85, 0.82};
    if (d.vertical)
      box(d.at, mid, bottom + hz, t, half, hz, "", false, &c);
    else
      box(mid, d.at, bottom + hz, half, t, hz, "", false, &c);
  }

  // ---- layouts: rooms_ and doors_ ----
  void add_door(bool vertical, double at, double lo, double hi) {
    const double margin = 0.3 + cfg_.wall_thickness / 2;
    const double w = cm(uni(cfg_.min_door_width, cfg_.max_door_width));
    const double span_lo = lo + margin + w / 2, span_hi = hi - margin - w / 2;
    if (span_hi < span_lo) return;  // the shared wall is too short for a door
    const double c = cm(uni(span_lo, span_hi));
    doors_.push_back({vertical, at, cm(c - w / 2), cm(c + w / 2)});
  }

  void layout_rooms() {
    const int nx = 2 + pick(2), ny = 2 + pick(2);
    std::vector<double> xs{0}, ys{0};
    for (int i = 0; i < nx; ++i) xs.push_back(cm(xs.back() + uni(3.0, 5.0)));
    for (int j = 0; j < ny; ++j) ys.push_back(cm(ys.back() + uni(3.0, 5.0)));
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i)
        rooms_.push_back({"room" + std::to_string(j * nx + i), {xs[i], ys[j], xs[i + 1], ys[j + 1]}});
    // adjacencies, shuffled (Fisher-Yates); a random spanning tree (Kruskal) plus extra doors
    struct Edge {
      int a, b;
    };
    std::vector<Edge> edges;
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i) {
        if (i + 1 < nx) edges.push_back({j * nx + i, j * nx + i + 1});
        if (j + 1 < ny) edges.push_back({j * nx + i, (j + 1) * nx + i});
      }
    for (int k = static_cast<int>(edges.size()) - 1; k > 0; --k) std::swap(edges[k], edges[pick(k + 1)]);
    std::vector<int> parent(rooms_.size());
    std::iota(parent.begin(), parent.end(), 0);
    auto root = [&](int x) {
      while (parent[x] != x) x = parent[x] = parent[parent[x]];
      return x;
    };
    for (const auto& e : edges) {
      const bool joins = root(e.a) != root(e.b);
      if (joins) parent[root(e.a)] = root(e.b);
      if (!joins && !chance(0.3)) continue;
      const Rect &a = rooms_[e.a].rect, &b = rooms_[e.b].rect;
      if (b.x0 == a.x1)
        add_door(true, a.x1, a.y0, a.y1);
      else
        add_door(false, a.y1, a.x0, a.x1);
    }
  }

  void layout_corridor() {
    const double cw = cm(uni(1.8, 2.6)), ds = cm(uni(3.0, 4.5)), dn = cm(uni(3.0, 4.5));
    std::vector<double> south{0}, north{0};
    const int ns = 3 + pick(3), nn = 3 + pick(3);
    for (int i = 0; i < ns; ++i) south.push_back(cm(south.back() + uni(2.8, 4.5)));
    for (int i = 0; i < nn; ++i) north.push_back(cm(north.back() + uni(2.8, 4.5)));
    const double len = std::max(south.back(), north.back());
    south.back() = north.back() = len;  // the shorter side's last room stretches to the end
    rooms_.push_back({"corridor", {0, ds, len, ds + cw}});
    for (int i = 0; i < ns; ++i) {
      rooms_.push_back({"south" + std::to_string(i), {south[i], 0, south[i + 1], ds}});
      add_door(false, ds, south[i], south[i + 1]);
      if (i > 0 && chance(0.25)) add_door(true, south[i], 0, ds);
    }
    for (int i = 0; i < nn; ++i) {
      rooms_.push_back({"north" + std::to_string(i), {north[i], ds + cw, north[i + 1], ds + cw + dn}});
      add_door(false, ds + cw, north[i], north[i + 1]);
      if (i > 0 && chance(0.25)) add_door(true, north[i], ds + cw, ds + cw + dn);
    }
  }

  void layout_open() {
    const double w = cm(uni(10.0, 16.0)), h = cm(uni(8.0, 12.0));
    rooms_.push_back({"hall", {0, 0, w, h}});
  }

  // ---- walls, floor, furniture and posters of one room ----
  // Intervals of the side [lo, hi] on a line that no doorway cuts.
  std::vector<std::pair<double, double>> wall_spans(bool vertical, double at, double lo, double hi) const {
    std::vector<std::pair<double, double>> gaps;
    for (const auto& d : doors_)
      if (d.vertical == vertical && std::abs(d.at - at) < 1e-9 && d.hi > lo && d.lo < hi) gaps.emplace_back(d.lo, d.hi);
    std::sort(gaps.begin(), gaps.end());
    std::vector<std::pair<double, double>> spans;
    double at_lo = lo;
    for (const auto& [g0, g1] : gaps) {
      if (g0 > at_lo) spans.emplace_back(at_lo, g0);
      at_lo = std::max(at_lo, g1);
    }
    if (hi > at_lo) spans.emplace_back(at_lo, hi);
    return spans;
  }

  struct Side {
    bool vertical;   // wall along y (west/east) or along x (south/north)
    double at;       // the boundary line
    double inward;   // +1 or -1: the room lies at at + inward·(something)
    double lo, hi;
  };

  void dress_room(std::size_t index, Family family) {
    const Rect r = rooms_[index].rect;
    const double t = cfg_.wall_thickness / 2, h = cfg_.wall_height;
    const Side sides[4] = {{false, r.y0, +1, r.x0, r.x1},
                           {true, r.x1, -1, r.y0, r.y1},
                           {false, r.y1, -1, r.x0, r.x1},
                           {true, r.x0, +1, r.y0, r.y1}};
    // floor
    box((r.x0 + r.x1) / 2, (r.y0 + r.y1) / 2, -0.005, (r.x1 - r.x0) / 2, (r.y1 - r.y0) / 2, 0.005, floor_material(),
        false);
    // walls: the room's half of each wall, in its own finish (the open hall: one finish per side,
    // so that a single large room still tells its directions apart; other rooms: sometimes an
    // accent wall)
    std::string finish = wall_material();
    const int accent = family == Family::open ? -1 : (chance(0.4) ? pick(4) : -1);
    struct Span {
      Side side;
      double lo, hi;
    };
    std::vector<Span> spans;
    for (int s = 0; s < 4; ++s) {
      const Side& sd = sides[s];
      const std::string mat = (family == Family::open && s > 0) || s == accent ? wall_material() : finish;
      for (const auto& [a, b] : wall_spans(sd.vertical, sd.at, sd.lo, sd.hi)) {
        const double w0 = std::min(sd.at, sd.at + sd.inward * t), w1 = std::max(sd.at, sd.at + sd.inward * t);
        if (sd.vertical)
          solid_box({w0, a, w1, b}, h, mat, true);
        else
          solid_box({a, w0, b, w1}, h, mat, true);
        spans.push_back({sd, a, b});
      }
    }
    const Rect inner = {r.x0 + t, r.y0 + t, r.x1 - t, r.y1 - t};
    if (family == Family::open)
      islands(inner);
    else if (rooms_[index].name != "corridor")
      furniture(inner);
    // posters
    int posters = cfg_.landmarks_per_room;
    if (family == Family::open) posters *= 4;
    if (rooms_[index].name == "corridor") posters = std::max(posters, static_cast<int>(2 * (r.x1 - r.x0) / 4));
    for (int k = 0; k < posters && !spans.empty(); ++k) {
      const Span& sp = spans[pick(static_cast<int>(spans.size()))];
      poster(sp.side, sp.lo, sp.hi, t);
    }
  }

  // Whether a footprint keeps the rules that keep the room connected: inside, flush with a wall or
  // kGap from it, kGap from other furniture, and off the doorways.
  bool placeable(const Rect& f, const Rect& inner) const {
    if (f.x0 < inner.x0 - 1e-9 || f.y0 < inner.y0 - 1e-9 || f.x1 > inner.x1 + 1e-9 || f.y1 > inner.y1 + 1e-9) return false;
    for (double gap : {f.x0 - inner.x0, f.y0 - inner.y0, inner.x1 - f.x1, inner.y1 - f.y1})
      if (gap > 0.01 && gap < kGap) return false;
    for (const auto& o : obstacles_) {
      if (o.wall) continue;
      const double dx = std::max(std::abs(o.cx - (f.x0 + f.x1) / 2) - o.hx - (f.x1 - f.x0) / 2, 0.0);
      const double dy = std::max(std::abs(o.cy - (f.y0 + f.y1) / 2) - o.hy - (f.y1 - f.y0) / 2, 0.0);
      if (std::max(dx, dy) < kGap) return false;
    }
    for (const auto& d : doors_) {
      const Rect zone = d.vertical ? Rect{d.at - kDoorZone, d.lo - 0.3, d.at + kDoorZone, d.hi + 0.3}
                                   : Rect{d.lo - 0.3, d.at - kDoorZone, d.hi + 0.3, d.at + kDoorZone};
      if (f.x0 < zone.x1 && f.x1 > zone.x0 && f.y0 < zone.y1 && f.y1 > zone.y0) return false;
    }
    return true;
  }

  // A footprint of half extents (hx, hy): against a random wall (flush with a corner sometimes)
  // or free-standing.
  Rect place(const Rect& in, double hx, double hy, bool against_wall) {
    if (!against_wall) {
      const double cx = cm(uni(in.x0 + hx + kGap, in.x1 - hx - kGap)), cy = cm(uni(in.y0 + hy + kGap, in.y1 - hy - kGap));
      return {cx - hx, cy - hy, cx + hx, cy + hy};
    }
    const int side = pick(4);
    if (side % 2) std::swap(hx, hy);  // along the west/east walls the long side runs along y
    double cx = cm(uni(in.x0 + hx, in.x1 - hx)), cy = cm(uni(in.y0 + hy, in.y1 - hy));
    switch (side) {
      case 0: cy = in.y0 + hy; break;
      case 1: cx = in.x1 - hx; break;
      case 2: cy = in.y1 - hy; break;
      default: cx = in.x0 + hx; break;
    }
    if (chance(0.3)) {  // into a corner
      if (side % 2) cy = chance(0.5) ? in.y0 + hy : in.y1 - hy;
      else cx = chance(0.5) ? in.x0 + hx : in.x1 - hx;
    }
    return {cx - hx, cy - hy, cx + hx, cy + hy};
  }

  void furniture(const Rect& in) {
    if (cfg_.max_furniture_per_room == 0) return;
    const int n = 1 + pick(cfg_.max_furniture_per_room);
    int placed = 0;
    for (int attempt = 0; attempt < 40 && placed < n; ++attempt) {
      const int kind = pick(4);
      double hx = 0, hy = 0, height = 0;
      bool against = true, round = false;
      switch (kind) {
        case 0: hx = cm(uni(0.3, 0.7)), hy = cm(uni(0.25, 0.45)), height = 0.75, against = false; break;  // table
        case 1: hx = cm(uni(0.4, 0.9)), hy = cm(uni(0.2, 0.3)), height = cm(uni(1.0, 2.0)); break;        // shelf
        case 2: hx = hy = cm(uni(0.15, 0.35)), height = cm(uni(0.4, 2.2)), round = true, against = chance(0.6); break;
        default: hx = cm(uni(0.8, 1.1)), hy = cm(uni(0.4, 0.5)), height = cm(uni(0.6, 0.9)); break;       // sofa
      }
      if (!against && (in.width() < 2 * (hx + kGap) || in.depth() < 2 * (hy + kGap))) continue;
      if (against && (in.width() < 2 * std::max(hx, hy) || in.depth() < 2 * std::max(hx, hy))) continue;
      const Rect f = place(in, hx, hy, against);
      if (!placeable(f, in)) continue;
      const Rgb c = colour(0.2, 0.8, 0.25, 0.9);
      if (round) {
        cylinder((f.x0 + f.x1) / 2, (f.y0 + f.y1) / 2, hx, height, c);
        obstacles_.push_back({Obstacle::Shape::cylinder, (f.x0 + f.x1) / 2, (f.y0 + f.y1) / 2, hx, hx, height, false});
      } else {
        solid_box(f, height, "", false, &c);
        if (kind == 0) {  // a table top in a second colour: one more cue
          const Rgb top = colour(0.1, 0.9, 0.3, 1.0);
          box((f.x0 + f.x1) / 2, (f.y0 + f.y1) / 2, height + 0.02, f.width() / 2 + 0.05, f.depth() / 2 + 0.05, 0.02, "",
              false, &top);
        }
      }
      ++placed;
    }
  }

  // The open hall: counters with a plant or a cabinet at the end, pillars, partition walls.
  void islands(const Rect& in) {
    const int partitions = 1 + pick(2);
    for (int k = 0, tries = 0; k < partitions && tries < 20; ++tries) {
      const bool along_x = chance(0.5);
      const double len = cm(uni(2.5, 4.0)) / 2, t = cfg_.wall_thickness / 2;
      const Rect f = place(in, along_x ? len : t, along_x ? t : len, false);
      if (!placeable(f, in)) continue;
      solid_box(f, cfg_.wall_height * 0.8, wall_material(), false);
      ++k;
    }
    const int n = 4 + pick(std::max(1, cfg_.max_furniture_per_room + 1));
    for (int k = 0, tries = 0; k < n && tries < 60; ++tries) {
      if (chance(0.3)) {  // a pillar
        const double r = cm(uni(0.2, 0.4));
        const Rect f = place(in, r, r, false);
        if (!placeable(f, in)) continue;
        const Rgb c = colour(0.0, 0.6, 0.4, 0.95);
        cylinder((f.x0 + f.x1) / 2, (f.y0 + f.y1) / 2, r, cfg_.wall_height, c);
        obstacles_.push_back({Obstacle::Shape::cylinder, (f.x0 + f.x1) / 2, (f.y0 + f.y1) / 2, r, r, cfg_.wall_height, false});
      } else {  // a counter, its far end capped by a cabinet in another colour
        const bool along_x = chance(0.5);
        const double len = cm(uni(0.8, 1.5)), wid = cm(uni(0.3, 0.6));
        const Rect f = place(in, along_x ? len : wid, along_x ? wid : len, chance(0.25));
        if (!placeable(f, in)) continue;
        const Rgb c = colour(0.2, 0.9, 0.3, 0.9), cap = colour(0.3, 0.9, 0.3, 0.9);
        const double height = cm(uni(0.8, 1.1));
        solid_box(f, height, "", false, &c);
        const double cx = along_x ? f.x1 - wid : (f.x0 + f.x1) / 2, cy = along_x ? (f.y0 + f.y1) / 2 : f.y1 - wid;
        box(cx, cy, height + 0.3, wid, wid, 0.3, "", false, &cap);
      }
      ++k;
    }
  }

  void poster(const Side& sd, double lo, double hi, double t) {
    const double len = hi - lo;
    if (len < 1.2) return;
    const double w = cm(uni(0.5, std::min(1.4, len - 0.4))), ph = cm(uni(0.4, 1.0));
    const double along = cm(uni(lo + 0.2 + w / 2, hi - 0.2 - w / 2));
    const double z = cm(std::min(uni(1.0, 1.8), cfg_.wall_height - 0.15 - ph / 2));
    const double face = sd.at + sd.inward * (t + 0.01);
    const double px = sd.vertical ? face : along, py = sd.vertical ? along : face;
    const double hx = sd.vertical ? 0.01 : w / 2, hy = sd.vertical ? w / 2 : 0.01;
    const Rgb a = colour(0.6, 1.0, 0.5, 1.0), b = colour(0.5, 1.0, 0.2, 1.0);
    switch (pick(3)) {
      case 0: box(px, py, z, hx, hy, ph / 2, material(texture("checker", a, b), uni(2.0, 6.0)), false); break;
      case 1: box(px, py, z, hx, hy, ph / 2, material(texture("gradient", a, b), 1.0 / w), false); break;
      default: {  // a panel with a smaller panel of another colour on it
        box(px, py, z, hx, hy, ph / 2, "", false, &a);
        const double off = sd.inward * 0.012, s = uni(0.3, 0.6);
        box(px + (sd.vertical ? off : 0), py + (sd.vertical ? 0 : off), z, sd.vertical ? 0.005 : w / 2 * s,
            sd.vertical ? w / 2 * s : 0.005, ph / 2 * s, "", false, &b);
      }
    }
    landmarks_.push_back({px, py, z, sd.vertical ? sd.inward : 0, sd.vertical ? 0 : sd.inward, w});
  }

  const WorldConfig& cfg_;
  engine::Rng rng_;
  std::vector<Room> rooms_;
  std::vector<Door> doors_;
  std::vector<Obstacle> obstacles_;
  std::vector<Landmark> landmarks_;
  Rect bounds_;
  std::string assets_, bodies_;
  int ntex_ = 0, nmat_ = 0;
};

}  // namespace

World generate_world(const WorldConfig& config, std::uint64_t seed) {
  config.validate();
  return Builder(config, seed).build(seed);
}

}  // namespace relnwm::robot::sim
