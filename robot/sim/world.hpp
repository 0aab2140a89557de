// Procedural indoor worlds for the simulator: from a seed, a layout of rooms, corridors and
// doorways with walls, floors, furniture, wall posters and lights, as MJCF fragments for MuJoCo and
// as an occupancy grid for free-pose sampling and geodesic distances. No MuJoCo here.
//
//   WorldConfig cfg;                          // from JSON: config::from_json<WorldConfig>(j, "world")
//   cfg.family = Family::corridor;
//   World w = generate_world(cfg, 42);        // the same seed, the same world, on any machine
//   Pose2 p = w.grid.sample_free_pose(rng, 0.4);
//   std::string xml = w.assets_xml + w.bodies_xml;   // see simulator.hpp's model_xml()
//
// Portability: every number comes from engine::Rng through +, -, ×, ÷ and rounding to whole
// centimetres (no libm, no std distributions, world.cpp is built without FMA contraction), so the
// MJCF text and the grid are byte-identical across compilers and machines.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "engine/core/config.hpp"
#include "robot/sim/occupancy.hpp"

namespace relnwm::robot::sim {

/// Layout families. rooms: a 2-3 × 2-3 grid of rooms joined by doorways (a random spanning tree
/// plus extra doors); corridor: a long hallway with 3-5 side rooms either side, each with a door;
/// open: one large hall with furniture islands and free-standing partition walls. any: one of the
/// three, chosen by the seed.
enum class Family { rooms, corridor, open, any };
constexpr std::array<std::pair<Family, std::string_view>, 4> enum_table(Family) {
  return {{{Family::rooms, "rooms"}, {Family::corridor, "corridor"}, {Family::open, "open"}, {Family::any, "any"}}};
}

struct WorldConfig {
  Family family = Family::any;
  double wall_height = 2.6;
  double wall_thickness = 0.2;
  double min_door_width = 1.0;
  double max_door_width = 1.4;
  int max_furniture_per_room = 4;
  int landmarks_per_room = 3;
  double grid_resolution = 0.05;
  int texture_size = 64;

  template <class V>
  void visit(V& v) {
    v("family", family, "layout: rooms | corridor | open | any (chosen by the seed)");
    v("wall_height", wall_height, "metres");
    v("wall_thickness", wall_thickness, "metres, between two rooms (outer walls: half)");
    v("min_door_width", min_door_width, "metres");
    v("max_door_width", max_door_width, "metres");
    v("max_furniture_per_room", max_furniture_per_room, "furniture items per room: 1..this (open: islands)");
    v("landmarks_per_room", landmarks_per_room, "wall posters per room (the open hall: 4x; a corridor: one per 4 m of wall)");
    v("grid_resolution", grid_resolution, "occupancy grid cell size (m)");
    v("texture_size", texture_size, "side of the procedural textures (texels): small keeps rendering fast");
  }
  void validate() const;
};

/// A room's floor area (walls included) and its name ("room3", "corridor", "north1", "hall").
struct Room {
  std::string name;
  Rect rect;
};

/// A doorway: a gap [lo, hi] in the wall on the line x = at (vertical) or y = at.
struct Door {
  bool vertical = false;
  double at = 0, lo = 0, hi = 0;
};

/// Something the robot collides with, seen from above: a box (half extents hx, hy, axis-aligned)
/// or a cylinder (radius hx). Walls and furniture.
struct Obstacle {
  enum class Shape { box, cylinder };
  Shape shape = Shape::box;
  double cx = 0, cy = 0, hx = 0, hy = 0, height = 0;
  bool wall = false;
};

/// A wall poster's centre and the unit normal of the wall it hangs on (pointing into the room).
struct Landmark {
  double x = 0, y = 0, z = 0, nx = 0, ny = 0, width = 0;
};

struct World {
  std::uint64_t seed = 0;
  Family family = Family::rooms;
  WorldConfig config;
  Rect bounds;  // the union of the rooms
  std::vector<Room> rooms;
  std::vector<Door> doors;
  std::vector<Obstacle> obstacles;
  std::vector<Landmark> landmarks;
  std::string assets_xml;  // <texture> and <material> elements (inside <asset>)
  std::string bodies_xml;  // <light> and <geom> elements (inside <worldbody>)
  OccupancyGrid grid;      // finalized: clearances ready
};

/// Generates the world of `seed`. Deterministic; throws relnwm::Error for an invalid config.
World generate_world(const WorldConfig& config, std::uint64_t seed);

}  // namespace relnwm::robot::sim
