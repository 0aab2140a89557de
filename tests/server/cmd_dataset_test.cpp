// relnwm dataset encode, run as a real process on a small GNM-layout dataset written here, and
// relnwm dataset generate (the simulator's recorder) when the build has the simulator.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>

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
  // GNM keeps data_splits/ outside the dataset: --splits points at it
  std::filesystem::rename(data + "/data_splits", dir.file("splits"));
  r = run("dataset encode --data " + data + " --weights " + weights + " --out " + dir.file("train-cache") +
          " --split train --splits " + dir.file("splits") + " --no-progress");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(engine::FeatureCache::open(dir.file("train-cache")).trajectories()[0].name, "a");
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

TEST(CliDataset, GenerateRecordsWorldsInTheGnmLayoutAndResumes) {
  test::TempDir dir;
  const std::string out = dir.file("sim");
  const std::string cmd = "dataset generate --worlds 2 --seed 3 --trajectories-per-world 1 --frames 12 --no-progress --out " + out;
#if !RELNWM_WITH_SIM
  const auto none = run(cmd);
  EXPECT_EQ(none.code, 1);
  EXPECT_NE(none.err.find("no simulator"), std::string::npos) << none.err;
  GTEST_SKIP() << "this build has no simulator";
#else
  auto r = run(cmd);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("collisions 0 "), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("dtheta"), std::string::npos) << r.out;
  const auto ds = robot::GnmDataset::open(out);
  EXPECT_EQ(ds.info().name, "relnwm-sim");
  EXPECT_DOUBLE_EQ(ds.info().metric_waypoint_spacing, 0.2);
  EXPECT_DOUBLE_EQ(ds.info().frame_rate_hz, 4.0);
  EXPECT_EQ(ds.trajectories(), (std::vector<std::string>{"w0000_t00", "w0001_t00"}));
  EXPECT_EQ(ds.split("train"), std::vector<std::string>{"w0000_t00"});
  EXPECT_EQ(ds.split("test"), std::vector<std::string>{"w0001_t00"});
  const auto report = nlohmann::json::parse(slurp(out + "/relnwm_generate.json"));
  ASSERT_EQ(report["worlds"].size(), 2u);
  std::vector<std::vector<robot::GnmPose>> recorded;
  for (const auto& name : ds.trajectories()) {
    const auto t = ds.trajectory(name);
    ASSERT_EQ(t.frames, 12) << name;
    const auto img = robot::load_image(t.frame_path(11));
    EXPECT_EQ(img.width, 224);
    const std::string pkl = slurp(t.dir + "/traj_data.pkl");
    const auto poses = robot::decode_traj_data(std::span(reinterpret_cast<const std::uint8_t*>(pkl.data()), pkl.size()), name);
    ASSERT_EQ(poses.size(), t.poses.size());
    for (std::size_t i = 0; i < poses.size(); ++i) EXPECT_EQ(poses[i], t.poses[i]) << name << " " << i;
    // the first pose is the sampled start the report names
    const auto& start = report["worlds"][name == "w0000_t00" ? 0 : 1]["trajectories"][0]["start"];
    EXPECT_NEAR(t.poses[0].x, start[0].get<double>(), 1e-6);
    EXPECT_NEAR(t.poses[0].y, start[1].get<double>(), 1e-6);
    // consecutive poses are at most the speed limits x 0.25 s apart, in the robot's frame (the base
    // tracks its command with a little overshoot)
    bool moved = false;
    for (std::size_t i = 1; i < t.poses.size(); ++i) {
      const auto &a = t.poses[i - 1], &b = t.poses[i];
      const double c = std::cos(a.yaw), s = std::sin(a.yaw), wx = b.x - a.x, wy = b.y - a.y;
      const double dx = c * wx + s * wy, dy = -s * wx + c * wy, dt = std::remainder(b.yaw - a.yaw, 2 * 3.14159265358979);
      EXPECT_LE(dx, 0.8 * 0.25 * 1.02 + 1e-3) << name << " " << i;
      EXPECT_GE(dx, -0.3 * 0.25 * 1.02 - 1e-3) << name << " " << i;
      EXPECT_LE(std::abs(dy), 0.3 * 0.25 * 1.02 + 1e-3) << name << " " << i;
      EXPECT_LE(std::abs(dt), 1.0 * 0.25 * 1.02 + 1e-3) << name << " " << i;
      moved = moved || std::hypot(wx, wy) > 0.02;
    }
    EXPECT_TRUE(moved) << name;
    recorded.push_back(t.poses);
  }
  // interrupted: one trajectory incomplete. The rerun keeps the other and records the same again
  std::filesystem::remove(out + "/w0001_t00/traj_data.pkl");
  r = run(cmd);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("2 trajectories (1 kept from an earlier run, 12 frames recorded)"), std::string::npos) << r.err;
  EXPECT_EQ(robot::GnmDataset::open(out).trajectory("w0001_t00").poses, recorded[1]);
  // another seed into the same folder is refused
  r = run("dataset generate --worlds 2 --seed 4 --trajectories-per-world 1 --frames 12 --no-progress --out " + out);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("another seed or configuration"), std::string::npos) << r.err;
#endif
}

}  // namespace
}  // namespace relnwm
