// Goal uploads (server/goal_store.cpp): accepted formats, thumbnails, ids, limits and every bad
// upload refused with its status and nothing kept.
#include "server/goal_store.hpp"

#include <gtest/gtest.h>

#include <string>

namespace relnwm::server {
namespace {

robot::RgbImage picture(int w, int h) {
  robot::RgbImage im{w, h, {}};
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c) im.data.push_back(static_cast<float>((x * (c + 1) + y) % 64) / 63.0f);
  return im;
}

int status_of(GoalStore& s, std::span<const std::uint8_t> bytes) {
  try {
    s.add(bytes, 0);
  } catch (const GoalRejected& e) {
    return e.status();
  }
  return 200;
}

// The gallery's memory is bounded by goals.max_side, whatever size the uploads have (float RGB at
// full resolution was 480 MB for one 40 MP photo).
TEST(GoalStore, KeepsGoalsShrunkToMaxSide) {
  GoalStore s({.max_side = 256});
  const auto g = s.add(robot::encode_jpeg(picture(1024, 512)), 0);
  EXPECT_EQ(g->image.width, 256);
  EXPECT_EQ(g->image.height, 128);
  EXPECT_EQ(g->image.data.size(), 256u * 128 * 3);
  const auto f = s.add_frame(picture(600, 800), 0);
  EXPECT_EQ(f->image.width, 192);
  EXPECT_EQ(f->image.height, 256);
  EXPECT_EQ(s.add(robot::encode_jpeg(picture(200, 100)), 0)->image.width, 200);  // never enlarged
  EXPECT_THROW(GoalStore({.max_side = 8}), Error);
}

TEST(GoalStore, KeepsDecodedGoalsWithThumbnails) {
  GoalStore s({.max_goals = 2});
  const auto jpeg = robot::encode_jpeg(picture(400, 300));
  const auto a = s.add(jpeg, 1.5);
  EXPECT_EQ(a->id, "g1");
  EXPECT_EQ(a->format, "jpeg");
  EXPECT_EQ(a->image.width, 400);
  EXPECT_EQ(a->created, 1.5);
  const auto thumb = robot::decode_image(a->thumbnail, "thumbnail");
  EXPECT_EQ(thumb.width, 160);
  EXPECT_EQ(thumb.height, 120);
  const auto b = s.add_frame(picture(64, 48), 2.0);
  EXPECT_EQ(b->source, "camera");
  EXPECT_EQ(robot::decode_image(b->thumbnail, "t").width, 64);  // never enlarged
  const auto c = s.add(jpeg, 3.0);
  ASSERT_EQ(s.list().size(), 2u);  // the oldest went
  EXPECT_EQ(s.list()[0]->id, "g2");
  EXPECT_FALSE(s.get("g1"));
  EXPECT_TRUE(s.remove("g2"));
  EXPECT_FALSE(s.remove("g2"));
  EXPECT_EQ(s.add(jpeg, 4.0)->id, "g4");  // ids are never reused
  EXPECT_EQ(c->id, "g3");
}

TEST(GoalStore, RefusesBadUploadsAndKeepsNothing) {
  GoalStore s({.max_body_bytes = 100000, .max_pixels = 1'000'000});
  const auto jpeg = robot::encode_jpeg(picture(200, 100));
  EXPECT_EQ(status_of(s, {}), 400);                                          // 0 bytes
  const std::string text = "{\"not\": \"an image\"}";
  EXPECT_EQ(status_of(s, {reinterpret_cast<const std::uint8_t*>(text.data()), text.size()}), 400);
  EXPECT_EQ(status_of(s, std::span(jpeg).first(jpeg.size() / 2)), 400);      // truncated after its header
  std::vector<std::uint8_t> big(100001, 0xFF);
  EXPECT_EQ(status_of(s, big), 413);
  const std::vector<std::uint8_t> bomb = {0x89, 'P', 'N', 'G', 0x0D, 0x0A, 0x1A, 0x0A, 0, 0, 0, 13, 'I', 'H', 'D', 'R',
                                          0, 0, 0x4E, 0x20, 0, 0, 0x4E, 0x20, 8, 2, 0, 0, 0, 0, 0, 0, 0};
  try {
    s.add(bomb, 0);
    ADD_FAILURE();
  } catch (const GoalRejected& e) {
    EXPECT_EQ(e.status(), 400);
    EXPECT_NE(std::string(e.what()).find("20000x20000"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(s.list().empty());
  EXPECT_EQ(status_of(s, jpeg), 200);  // and still serving
}

}  // namespace
}  // namespace relnwm::server
