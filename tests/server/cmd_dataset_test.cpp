// relnwm dataset encode, run as a real process on a small GNM-layout dataset written here.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include "engine/feature_cache.hpp"
#include "engine/safetensors.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "tests/server/cli_util.hpp"
#include "tests/test_util.hpp"

namespace relnwm {
namespace {

// Two trajectories of 3 and 5 frames cut from the room fixture at different offsets, so that
// frames differ; poses along a line.
void write_dataset(const std::string& dir) {
  const auto room = robot::load_image(kRoom);
  robot::GnmDatasetWriter w(dir, {.name = "tiny", .metric_waypoint_spacing = 0.25});
  for (const auto& [name, frames] : {std::pair{"a", 3}, {"b", 5}}) {
    std::vector<robot::RgbImage> images;
    std::vector<robot::GnmPose> poses;
    for (int i = 0; i < frames; ++i) {
      robot::RgbImage im{room.width / 2, room.height / 2, {}};
      const int ox = 10 * i + (name[0] == 'b' ? 40 : 0);
      for (int y = 0; y < im.height; ++y)
        for (int x = 0; x < im.width; ++x)
          for (int c = 0; c < 3; ++c)
            im.data.push_back(room.data[(static_cast<std::size_t>(y) * room.width + x + ox) * 3 + c]);
      images.push_back(std::move(im));
      poses.push_back({0.2 * i, name[0] == 'b' ? 1.0 : 0.0, 0.05 * i});
    }
    w.add_trajectory(name, images, poses);
  }
  w.write_splits({{"train", {"a"}}, {"test", {"b"}}});
}

TEST(CliDataset, EncodeWritesTheFeatureCacheAndResumes) {
  test::TempDir dir;
  const std::string data = dir.file("data"), cache = dir.file("cache"), weights = small_weights(dir);
  write_dataset(data);
  auto r = run("dataset encode --data " + data + " --weights " + weights + " --out " + cache + " --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("2 trajectories (0 kept"), std::string::npos) << r.err;
  {
    const auto c = engine::FeatureCache::open(cache);
    EXPECT_EQ(c.info().encoder_id, "dinov3_vits16_random_seed1");
    EXPECT_EQ(c.info().state_tokens(), 49);  // 14x14 patches pooled by 2
    EXPECT_EQ(c.info().state_dim, 32);
    EXPECT_DOUBLE_EQ(c.info().metric_waypoint_spacing, 0.25);
    ASSERT_EQ(c.trajectories().size(), 2u);
    EXPECT_EQ(c.trajectories()[1].name, "b");
    EXPECT_EQ(c.trajectories()[1].frames, 5);
    const auto poses = c.poses(1);
    EXPECT_NEAR(poses[4].x, 0.8, 1e-6);  // metres, as recorded
    EXPECT_NEAR(poses[4].y, 1.0, 1e-6);
    EXPECT_NEAR(poses[4].theta, 0.2, 1e-6);
    // the states are what `relnwm encode` gives for the same frame (F16 in the cache)
    ASSERT_EQ(run("encode " + data + "/b/3.jpg --weights " + weights + " --pool 2 --out " + dir.file("b3.safetensors")).code, 0);
    const auto ref = engine::SafetensorsFile::open(dir.file("b3.safetensors")).read_f32("patches");
    std::vector<float> got(c.frame_size());
    c.read_states(1, 3, 1, got);
    ASSERT_EQ(ref.size(), got.size());
    for (std::size_t i = 0; i < got.size(); ++i) ASSERT_NEAR(got[i], ref[i], 2e-3 * (1 + std::abs(ref[i]))) << i;
  }
  // interrupted before cache.json, one trajectory file lost: the other is kept, not re-encoded
  std::filesystem::remove(cache + "/cache.json");
  std::filesystem::remove(cache + "/b.safetensors");
  r = run("dataset encode --data " + data + " --weights " + weights + " --out " + cache + " --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("2 trajectories (1 kept from an earlier run, 5 frames encoded)"), std::string::npos) << r.err;
  EXPECT_EQ(engine::FeatureCache::open(cache).trajectories().size(), 2u);
  // a split only
  r = run("dataset encode --data " + data + " --weights " + weights + " --out " + dir.file("test-cache") +
          " --split test --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto t = engine::FeatureCache::open(dir.file("test-cache"));
  ASSERT_EQ(t.trajectories().size(), 1u);
  EXPECT_EQ(t.trajectories()[0].name, "b");
}

TEST(CliDataset, EncodeErrorsNameTheCulprit) {
  test::TempDir dir;
  const std::string data = dir.file("data"), weights = small_weights(dir);
  write_dataset(data);
  std::filesystem::remove(data + "/relnwm_dataset.json");
  auto r = run("dataset encode --data " + data + " --weights " + weights + " --out " + dir.file("c") + " --no-progress");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("metric_waypoint_spacing"), std::string::npos) << r.err;
  // with --spacing it works; a broken frame is an error naming the file
  { std::ofstream(data + "/a/1.jpg", std::ios::trunc) << "not a jpeg"; }
  r = run("dataset encode --data " + data + " --spacing 0.25 --weights " + weights + " --out " + dir.file("c") +
          " --no-progress");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("a/1.jpg"), std::string::npos) << r.err;
  EXPECT_EQ(run("dataset frobnicate").code, 2);
  EXPECT_EQ(run("dataset encode --data " + data).code, 2);  // missing --weights / --out
}

}  // namespace
}  // namespace relnwm
