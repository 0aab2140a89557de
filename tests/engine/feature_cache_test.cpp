// Feature caches (engine/feature_cache.cpp): round trip, every malformation refused with a message
// naming the file, and the deterministic by-trajectory split.
#include "engine/feature_cache.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "engine/float16.hpp"
#include "engine/safetensors.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

using test::TempDir;

FeatureCacheInfo small_info() {
  FeatureCacheInfo info;
  info.encoder_id = "test_encoder";
  info.grid = 4;
  info.state_pool = 2;  // M = 4
  info.state_dim = 3;
  info.metric_waypoint_spacing = 0.25;
  info.frame_rate_hz = 4.0;
  return info;
}

struct Written {
  std::vector<std::vector<float>> states;
  std::vector<std::vector<Pose2>> poses;
};

Written write_cache(const std::string& dir, int trajectories = 3) {
  const FeatureCacheInfo info = small_info();
  FeatureCacheWriter w(dir, info);
  Written out;
  for (int t = 0; t < trajectories; ++t) {
    const int frames = 5 + t;
    out.states.push_back(test::random_normal(static_cast<std::size_t>(frames) * 4 * 3, 100 + t));
    std::vector<Pose2> p;
    for (int k = 0; k < frames; ++k) p.push_back({0.1 * k, -0.05 * k * t, 0.01 * k});
    out.poses.push_back(p);
    w.add("traj_" + std::to_string(t), out.states.back(), p);
  }
  w.finish();
  return out;
}

config::Json read_index(const std::string& dir) { return config::load_file(dir + "/cache.json"); }
void write_index(const std::string& dir, const config::Json& j) { std::ofstream(dir + "/cache.json") << j.dump(2); }

TEST(FeatureCache, RoundTrip) {
  TempDir d;
  const std::string dir = d.file("cache");
  const Written w = write_cache(dir);
  const auto c = FeatureCache::open(dir);
  EXPECT_EQ(c.info().encoder_id, "test_encoder");
  EXPECT_EQ(c.info().state_tokens(), 4);
  EXPECT_EQ(c.info().state_dim, 3);
  EXPECT_DOUBLE_EQ(c.info().metric_waypoint_spacing, 0.25);
  ASSERT_EQ(c.trajectories().size(), 3u);
  for (std::size_t t = 0; t < 3; ++t) {
    EXPECT_EQ(c.trajectories()[t].name, "traj_" + std::to_string(t));
    const int frames = c.trajectories()[t].frames;
    EXPECT_EQ(frames, 5 + static_cast<int>(t));
    std::vector<float> all(static_cast<std::size_t>(frames) * c.frame_size());
    c.read_states(t, 0, frames, all);
    for (std::size_t i = 0; i < all.size(); ++i) ASSERT_EQ(all[i], f16_to_f32(f32_to_f16(w.states[t][i]))) << "value " << i;
    std::vector<float> part(2 * c.frame_size());
    c.read_states(t, 2, 2, part);
    for (std::size_t i = 0; i < part.size(); ++i) EXPECT_EQ(part[i], all[2 * c.frame_size() + i]);
    const auto p = c.poses(t);
    ASSERT_EQ(p.size(), w.poses[t].size());
    for (std::size_t k = 0; k < p.size(); ++k) {
      EXPECT_FLOAT_EQ(static_cast<float>(p[k].x), static_cast<float>(w.poses[t][k].x));
      EXPECT_FLOAT_EQ(static_cast<float>(p[k].y), static_cast<float>(w.poses[t][k].y));
      EXPECT_FLOAT_EQ(static_cast<float>(p[k].theta), static_cast<float>(w.poses[t][k].theta));
    }
  }
  // states are stored as F16, poses as F32
  const auto f = SafetensorsFile::open(dir + "/traj_0.safetensors");
  EXPECT_EQ(f.find("states")->dtype, DType::F16);
  EXPECT_EQ(f.find("poses")->dtype, DType::F32);
}

// An interrupted run resumes: complete files of the same info are kept, anything else is redone.
TEST(FeatureCache, ResumeKeepsCompleteFilesOnly) {
  TempDir d;
  const std::string dir = d.file("cache");
  const Written w = write_cache(dir);
  std::filesystem::remove(dir + "/cache.json");  // as if the run had stopped before finish()
  {
    std::ofstream(dir + "/traj_2.safetensors", std::ios::trunc) << "partial";  // damaged
    FeatureCacheWriter r(dir, small_info());
    EXPECT_TRUE(r.resume("traj_0", 5));
    EXPECT_FALSE(r.resume("traj_1", 7));   // a different frame count than the file holds
    EXPECT_FALSE(r.resume("traj_2", 7));   // damaged
    EXPECT_FALSE(r.resume("traj_9", 3));   // absent
    EXPECT_THROW(r.resume("traj_0", 5), Error);  // listed twice
    r.add("traj_1", w.states[1], w.poses[1]);
    r.add("traj_2", w.states[2], w.poses[2]);
    r.finish();
  }
  const auto c = FeatureCache::open(dir);
  ASSERT_EQ(c.trajectories().size(), 3u);
  std::vector<float> s0(5 * c.frame_size());
  c.read_states(0, 0, 5, s0);
  EXPECT_EQ(s0[7], f16_to_f32(f32_to_f16(w.states[0][7])));
  // a cache of other states (another encoder) never adopts these files
  FeatureCacheInfo other = small_info();
  other.encoder_id = "another_encoder";
  FeatureCacheWriter r2(dir, other);
  EXPECT_FALSE(r2.resume("traj_0", 5));
}

TEST(FeatureCache, WriterRefusesBadInput) {
  TempDir d;
  FeatureCacheWriter w(d.file("c"), small_info());
  const std::vector<Pose2> poses(2);
  const std::vector<float> states(2 * 4 * 3), wrong(7);
  RELNWM_EXPECT_THROW_MESSAGE(w.add("a/b", states, poses), Error, "must be non-empty");
  RELNWM_EXPECT_THROW_MESSAGE(w.add("a", wrong, poses), Error, "7 state values for 2 poses");
  RELNWM_EXPECT_THROW_MESSAGE(w.add("a", {}, {}), Error, "no frames");
  w.add("a", states, poses);
  RELNWM_EXPECT_THROW_MESSAGE(w.add("a", states, poses), Error, "duplicate trajectory name 'a'");
  FeatureCacheInfo bad = small_info();
  bad.state_pool = 3;
  RELNWM_EXPECT_THROW_MESSAGE(FeatureCacheWriter(d.file("x"), bad), Error, "does not divide grid");
}

// Each malformation of cache.json: edit one thing, expect a message that names the file and the cause.
TEST(FeatureCache, RefusesMalformedIndex) {
  struct Case {
    const char* what;
    void (*edit)(config::Json&);
    const char* message;
  };
  const Case cases[] = {
      {"format", [](config::Json& j) { j["format"] = "relnwm-feature-cache/2"; }, "is not relnwm-feature-cache/1"},
      {"missing key", [](config::Json& j) { j.erase("state_dim"); }, "missing key 'state_dim'"},
      {"wrong type", [](config::Json& j) { j["grid"] = "four"; }, "grid: expected integer"},
      {"state_tokens", [](config::Json& j) { j["state_tokens"] = 5; }, "state_tokens 5 is not"},
      {"spacing", [](config::Json& j) { j["metric_waypoint_spacing"] = 0; }, "metric_waypoint_spacing: must be > 0"},
      {"no trajectories", [](config::Json& j) { j["trajectories"] = config::Json::array(); }, "no trajectories"},
      {"frames", [](config::Json& j) { j["trajectories"][1]["frames"] = 7; }, "cache.json says [7,4,3]"},
      {"dup name", [](config::Json& j) { j["trajectories"][1]["name"] = "traj_0"; }, "duplicate trajectory name"},
      {"path escape", [](config::Json& j) { j["trajectories"][0]["file"] = "../x.safetensors"; }, "plain file name"},
      {"missing file", [](config::Json& j) { j["trajectories"][0]["file"] = "nope.safetensors"; }, "nope.safetensors"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.what);
    TempDir d;
    const std::string dir = d.file("cache");
    write_cache(dir);
    auto j = read_index(dir);
    c.edit(j);
    write_index(dir, j);
    RELNWM_EXPECT_THROW_MESSAGE(FeatureCache::open(dir), Error, c.message);
  }
  TempDir d;
  RELNWM_EXPECT_THROW_MESSAGE(FeatureCache::open(d.file("none")), Error, "not a feature cache (no cache.json)");
}

// Malformed trajectory files: the message names the trajectory's file.
TEST(FeatureCache, RefusesMalformedTrajectoryFile) {
  auto rewrite = [](const std::string& path, std::vector<TensorToWrite> tensors, std::map<std::string, std::string> meta) {
    write_safetensors(path, tensors, meta);
  };
  const std::map<std::string, std::string> meta = {{"relnwm.format", kFeatureCacheFormat}};
  const std::vector<float> states5(5 * 4 * 3, 0.5f), states5_wide(5 * 4 * 4, 0.5f), poses5(5 * 3, 0.f);
  std::vector<float> poses_nan = poses5;
  poses_nan[4] = std::numeric_limits<float>::quiet_NaN();
  struct Case {
    const char* what;
    std::vector<TensorToWrite> tensors;
    std::map<std::string, std::string> meta;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"no format", {{"states", {5, 4, 3}, states5, DType::F16}, {"poses", {5, 3}, poses5}}, {}, "relnwm.format"},
      {"no states", {{"poses", {5, 3}, poses5}}, meta, "no tensor 'states'"},
      {"no poses", {{"states", {5, 4, 3}, states5, DType::F16}}, meta, "no tensor 'poses'"},
      {"state dim", {{"states", {5, 4, 4}, states5_wide, DType::F16}, {"poses", {5, 3}, poses5}}, meta,
       "'states' is [5,4,4], cache.json says [5,4,3]"},
      {"pose shape", {{"states", {5, 4, 3}, states5, DType::F16}, {"poses", {5, 3, 1}, poses5}}, meta,
       "'poses' is [5,3,1]"},
      {"pose nan", {{"states", {5, 4, 3}, states5, DType::F16}, {"poses", {5, 3}, poses_nan}}, meta, "pose 1 is not finite"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.what);
    TempDir d;
    const std::string dir = d.file("cache");
    write_cache(dir);
    rewrite(dir + "/traj_0.safetensors", c.tensors, c.meta);
    try {
      FeatureCache::open(dir);
      ADD_FAILURE() << "no error";
    } catch (const Error& e) {
      const std::string msg = e.what();
      EXPECT_NE(msg.find(c.message), std::string::npos) << msg;
      EXPECT_NE(msg.find("traj_0.safetensors"), std::string::npos) << msg;
    }
  }
  {  // a truncated file: the safetensors reader's error, naming the file
    TempDir d;
    const std::string dir = d.file("cache");
    write_cache(dir);
    std::filesystem::resize_file(dir + "/traj_1.safetensors", 20);
    RELNWM_EXPECT_THROW_MESSAGE(FeatureCache::open(dir), Error, "traj_1.safetensors");
  }
}

TEST(FeatureCache, SplitIsDeterministicAndByTrajectory) {
  std::vector<FeatureTrajectory> t;
  for (int i = 0; i < 50; ++i) t.push_back({"run_" + std::to_string(i), 10, "run_" + std::to_string(i) + ".safetensors"});
  const Split a = split_by_trajectory(t, 0.2, 7), b = split_by_trajectory(t, 0.2, 7);
  EXPECT_EQ(a.train, b.train);
  EXPECT_EQ(a.validation, b.validation);
  EXPECT_EQ(a.validation.size(), 10u);
  EXPECT_EQ(a.train.size(), 40u);
  std::set<std::size_t> all(a.train.begin(), a.train.end());
  for (auto v : a.validation) EXPECT_TRUE(all.insert(v).second) << "trajectory " << v << " in both sets";
  EXPECT_EQ(all.size(), 50u);
  // independent of the listing order: the same names are held out after a reversal
  std::vector<FeatureTrajectory> r(t.rbegin(), t.rend());
  const Split c = split_by_trajectory(r, 0.2, 7);
  std::set<std::string> va, vc;
  for (auto i : a.validation) va.insert(t[i].name);
  for (auto i : c.validation) vc.insert(r[i].name);
  EXPECT_EQ(va, vc);
  // another seed, another split
  EXPECT_NE(split_by_trajectory(t, 0.2, 8).validation, a.validation);
  // edge cases: at least one held out, never all
  EXPECT_EQ(split_by_trajectory(std::span(t).first(3), 0.01, 0).validation.size(), 1u);
  EXPECT_EQ(split_by_trajectory(std::span(t).first(2), 0.9, 0).train.size(), 1u);
  EXPECT_TRUE(split_by_trajectory(t, 0.0, 0).validation.empty());
  EXPECT_EQ(split_by_trajectory(std::span(t).first(1), 0.5, 0).train.size(), 1u);
  RELNWM_EXPECT_THROW_MESSAGE(split_by_trajectory(t, 1.0, 0), Error, "val_fraction");
}

}  // namespace
}  // namespace relnwm::engine
