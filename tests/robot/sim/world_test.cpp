// Tests for robot/sim/world.cpp
#include "robot/sim/world.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "tests/test_util.hpp"

namespace relnwm::robot::sim {
namespace {

WorldConfig family(Family f) {
  WorldConfig c;
  c.family = f;
  return c;
}

std::uint64_t fnv1a(const std::string& s) { return engine::Rng::stream_of(s); }

TEST(World, TheSameSeedGivesTheSameWorld) {
  for (Family f : {Family::rooms, Family::corridor, Family::open, Family::any})
    for (std::uint64_t seed : {0ull, 1ull, 77ull}) {
      const World a = generate_world(family(f), seed), b = generate_world(family(f), seed);
      EXPECT_EQ(a.assets_xml, b.assets_xml);
      EXPECT_EQ(a.bodies_xml, b.bodies_xml);
      EXPECT_EQ(a.grid.cells(), b.grid.cells());
      EXPECT_EQ(a.grid.width(), b.grid.width());
      EXPECT_EQ(a.family, b.family);
    }
}

// The text of one world, fixed: the generator uses only portable arithmetic, so this holds on every
// machine and compiler. It changes only when the generator is changed on purpose (then update it).
TEST(World, GoldenWorldText) {
  const World w = generate_world(family(Family::rooms), 12345);
  EXPECT_EQ(fnv1a(w.assets_xml + w.bodies_xml), 0x0c1e3a6a85570110ull) << std::hex << fnv1a(w.assets_xml + w.bodies_xml);
  EXPECT_EQ(fnv1a(std::string(w.grid.cells().begin(), w.grid.cells().end())), 0xdeb736addc671e54ull)
      << std::hex << fnv1a(std::string(w.grid.cells().begin(), w.grid.cells().end()));
}

TEST(World, DifferentSeedsDiffer) {
  std::set<std::string> seen;
  std::set<Family> families;
  for (std::uint64_t seed = 0; seed < 12; ++seed) {
    const World w = generate_world(WorldConfig{}, seed);
    seen.insert(w.bodies_xml);
    families.insert(w.family);
  }
  EXPECT_EQ(seen.size(), 12u);
  EXPECT_EQ(families.size(), 3u) << "family any picks all three families over a dozen seeds";
}

TEST(World, FamiliesHaveTheirShape) {
  const World rooms = generate_world(family(Family::rooms), 3);
  EXPECT_GE(rooms.rooms.size(), 4u);
  EXPECT_GE(rooms.doors.size(), rooms.rooms.size() - 1) << "a spanning tree of doors at least";
  const World corridor = generate_world(family(Family::corridor), 3);
  EXPECT_EQ(corridor.rooms[0].name, "corridor");
  EXPECT_GE(corridor.rooms.size(), 7u);
  EXPECT_GT(corridor.rooms[0].rect.width(), 4 * corridor.rooms[0].rect.depth());
  const World open = generate_world(family(Family::open), 3);
  EXPECT_EQ(open.rooms.size(), 1u);
  EXPECT_GE(open.obstacles.size(), 4u + 4u);
  for (const World* w : {&rooms, &corridor, &open}) {
    EXPECT_GE(w->landmarks.size(), w->rooms.size()) << "posters to tell places apart";
    // several distinct materials: walls, floors and posters differ
    std::size_t materials = 0;
    for (std::size_t at = 0; (at = w->assets_xml.find("<material", at)) != std::string::npos; ++at) ++materials;
    EXPECT_GE(materials, 2 * w->rooms.size());
  }
}

// Free space is one connected region for the robot: sampled poses reach each other, and the free
// path is never shorter than the straight line.
TEST(World, SampledPosesAreFreeAndConnected) {
  for (Family f : {Family::rooms, Family::corridor, Family::open})
    for (std::uint64_t seed = 0; seed < 6; ++seed) {
      const World w = generate_world(family(f), seed);
      engine::Rng rng(seed, 9);
      Pose2 prev = w.grid.sample_free_pose(rng, 0.4);
      for (int i = 0; i < 4; ++i) {
        const Pose2 p = w.grid.sample_free_pose(rng, 0.4);
        EXPECT_GE(w.grid.clearance(p.x, p.y), 0.4);
        for (const auto& o : w.obstacles) {  // against the exact geometry, not just the grid
          const double dx = std::max(std::abs(p.x - o.cx) - (o.shape == Obstacle::Shape::box ? o.hx : 0), 0.0);
          const double dy = std::max(std::abs(p.y - o.cy) - (o.shape == Obstacle::Shape::box ? o.hy : 0), 0.0);
          const double dist = o.shape == Obstacle::Shape::box ? std::hypot(dx, dy) : std::hypot(dx, dy) - o.hx;
          ASSERT_GE(dist, 0.4 - 1e-9) << config::enum_name(f) << " seed " << seed;
        }
        const double d = w.grid.geodesic_distance(prev.x, prev.y, p.x, p.y, 0.25);
        EXPECT_TRUE(std::isfinite(d)) << config::enum_name(f) << " seed " << seed << ": (" << prev.x << ", " << prev.y
                                      << ") to (" << p.x << ", " << p.y << ")";
        EXPECT_GE(d, std::hypot(p.x - prev.x, p.y - prev.y) - 1e-9);
        prev = p;
      }
    }
}

TEST(World, ConfigRejectsUnknownKeysAndBadValues) {
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<WorldConfig>(config::Json{{"famly", "rooms"}}, "world"), Error,
                              "world.famly: unknown key");
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<WorldConfig>(config::Json{{"family", "maze"}}, "world"), Error,
                              "world.family: unknown value 'maze'");
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<WorldConfig>(config::Json{{"min_door_width", 0.3}}, "world"), Error,
                              "world: min_door_width");
  const auto c = config::from_json<WorldConfig>(config::Json{{"family", "corridor"}, {"texture_size", 32}}, "world");
  EXPECT_EQ(c.family, Family::corridor);
  EXPECT_EQ(generate_world(c, 1).family, Family::corridor);
}

}  // namespace
}  // namespace relnwm::robot::sim
