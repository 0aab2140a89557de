// The run recorder (server/recorder.cpp) on its own: rotation into new trajectories, the log, the
// disk quota (the oldest finished recordings go first; the current one stops rather than grow past
// it), a write that fails (its folder removed) stopping the recording with the reason, bad config.
#include "server/recorder.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <thread>

#include "engine/core/error.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "tests/test_util.hpp"

namespace relnwm::server {
namespace {

namespace fs = std::filesystem;

std::vector<std::uint8_t> jpeg(float shade) {
  return robot::encode_jpeg(robot::RgbImage{32, 24, std::vector<float>(32 * 24 * 3, shade)}, 90);
}

RecorderConfig config(const test::TempDir& dir) {
  RecorderConfig c;
  c.dir = dir.path().string();
  c.trajectory_frames = 8;
  return c;
}

TEST(Recorder, RotatesTrajectoriesAndLogsWhatHappened) {
  test::TempDir dir;
  Recorder r(config(dir), {.frame_rate_hz = 4, .metric_waypoint_spacing = 0.25, .source = "test"});
  r.frame(jpeg(0.5f), {}, 0.0, {});  // not recording: ignored
  r.log({{"kind", "drive"}});
  const std::string name = r.start("test");
  EXPECT_THROW(r.start("test"), Error);
  for (int i = 0; i < 20; ++i) {
    r.log({{"kind", "drive"}, {"i", i}});
    r.frame(jpeg(0.02f * i), {0.1 * i, 0.0, 0.01 * i}, 0.25 * i, i % 2 ? std::optional<double>(0.5) : std::nullopt);
  }
  EXPECT_TRUE(r.stop("done"));
  EXPECT_FALSE(r.stop("again"));
  const auto st = r.status();
  EXPECT_FALSE(st.active);
  EXPECT_EQ(st.frames, 20);
  EXPECT_EQ(st.trajectories, 3);  // 8 + 8 + 4
  EXPECT_EQ(st.ended, "done");
  const auto ds = robot::GnmDataset::open(st.path);
  EXPECT_EQ(ds.info().metric_waypoint_spacing, 0.25);
  ASSERT_EQ(ds.split("train"), (std::vector<std::string>{name + "_0", name + "_1", name + "_2"}));
  const auto t1 = ds.trajectory(name + "_1");
  ASSERT_EQ(t1.frames, 8);
  EXPECT_NEAR(t1.poses[0].x, 0.8, 1e-12);  // frame 8 overall
  EXPECT_NEAR(t1.poses[0].yaw, 0.08, 1e-12);
  std::ifstream log(st.path + "/relnwm_log.jsonl");
  int frames = 0, drives = 0;
  std::string last;
  for (std::string line; std::getline(log, line); last = line) {
    const auto j = nlohmann::json::parse(line);
    frames += j["kind"] == "frame";
    drives += j["kind"] == "drive";
  }
  EXPECT_EQ(frames, 20);
  EXPECT_EQ(drives, 20) << "the line logged before the recording is not in it";
  EXPECT_EQ(nlohmann::json::parse(last)["kind"], "recording_ended");
}

TEST(Recorder, KeepsUnderItsQuotaByDeletingTheOldestThenStops) {
  test::TempDir dir;
  RecorderConfig c = config(dir);
  const double frame_mb = static_cast<double>(jpeg(0.5f).size()) / 1e6;
  c.max_total_mb = 30 * frame_mb;  // about 25 frames with their pkls
  Recorder r(c, {.frame_rate_hz = 4});
  const std::string first = r.start("test");
  for (int i = 0; i < 12; ++i) r.frame(jpeg(0.5f), {}, i, {});
  r.stop("done");
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));  // a new name (one per second)
  const std::string second = r.start("test");
  for (int i = 0; i < 40 && r.status().active; ++i) r.frame(jpeg(0.5f), {}, i, {});
  EXPECT_FALSE(fs::exists(dir.path() / first)) << "the oldest finished recording made room";
  const auto st = r.status();
  EXPECT_FALSE(st.active) << "the current recording stops at the quota";
  EXPECT_NE(st.ended.find("max_total_mb"), std::string::npos) << st.ended;
  EXPECT_GT(st.frames, 12);
  EXPECT_EQ(robot::GnmDataset::open(st.path).trajectory(second + "_0").frames, 8);  // what it wrote is readable
}

TEST(Recorder, AFailedWriteStopsTheRecordingAndSaysWhy) {
  test::TempDir dir;
  Recorder r(config(dir), {.frame_rate_hz = 4});
  r.start("test");
  r.frame(jpeg(0.5f), {}, 0, {});
  fs::remove_all(r.status().path);
  r.frame(jpeg(0.5f), {}, 1, {});
  EXPECT_FALSE(r.status().active);
  EXPECT_NE(r.status().ended.find("failed"), std::string::npos) << r.status().ended;
  r.start("test");  // and it records again
  EXPECT_TRUE(r.status().active);
}

TEST(Recorder, ConfigIsChecked) {
  test::TempDir dir;
  RecorderConfig c = config(dir);
  c.jpeg_quality = 0;
  EXPECT_THROW(Recorder(c, {}), Error);
  c = config(dir);
  c.trajectory_frames = 2;
  EXPECT_THROW(Recorder(c, {}), Error);
  c = config(dir);
  c.split = "../x";
  EXPECT_THROW(Recorder(c, {}), Error);
  c = config(dir);
  c.dir.clear();
  EXPECT_THROW(Recorder(c, {}), Error);
}

}  // namespace
}  // namespace relnwm::server
