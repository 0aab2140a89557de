// Feature caches: trajectories of frozen-encoder states with their poses, the trainer's input
// (../shared/spec/world-model.md §4; format in docs/feature-cache.md).
//
// A cache is a directory:
//   cache.json            {"format": "relnwm-feature-cache/1", "encoder_id", "state_pool", "grid",
//                          "state_tokens" (M), "state_dim" (Ds), "metric_waypoint_spacing",
//                          "frame_rate_hz", "trajectories": [{"name", "frames", "file"}, ...]}
//   <file>.safetensors    per trajectory: "states" [N, M, Ds] F16 (half the size of F32; DINO
//                          features need no more precision) and "poses" [N, 3] F32 (x, y in metres,
//                          yaw in radians, in any fixed world frame), metadata relnwm.format.
//
//   FeatureCacheWriter w(dir, info);
//   if (!w.resume("run_0001", n))              // after an interruption: keep what is complete
//     w.add("run_0001", states, poses);       // writes run_0001.safetensors at once
//   w.finish();                               // writes cache.json (atomically) last
//   auto cache = FeatureCache::open(dir);     // validates everything, memory-maps the files
//   cache.read_states(i, first, count, out);  // frames [first, first+count) as floats
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "engine/se2.hpp"

namespace relnwm::engine {

class SafetensorsFile;

constexpr const char* kFeatureCacheFormat = "relnwm-feature-cache/1";

/// What every state of a cache is: the encoder, its grid and pooling, and the dataset's units.
struct FeatureCacheInfo {
  std::string encoder_id = "dinov3_vits16";
  int state_pool = 2;
  int grid = 14;        // encoder patch grid side; M = (grid / state_pool)^2
  int state_dim = 384;  // Ds
  double metric_waypoint_spacing = 1.0;  // metres per dataset unit of x, y
  double frame_rate_hz = 4.0;

  int state_tokens() const { return (grid / state_pool) * (grid / state_pool); }
  /// Throws relnwm::Error naming the first invalid field.
  void validate() const;
};

struct FeatureTrajectory {
  std::string name;
  int frames = 0;
  std::string file;  // relative to the cache directory
};

/// Writes a cache directory. Trajectory names must be unique, non-empty, and made of
/// [A-Za-z0-9._-] (they become file names).
class FeatureCacheWriter {
 public:
  FeatureCacheWriter(std::string dir, FeatureCacheInfo info);
  /// states [frames, M, Ds] row-major, poses [frames]; at least one frame. Writes the file now.
  void add(const std::string& name, std::span<const float> states, std::span<const Pose2> poses);
  /// Resuming an interrupted run: when <dir>/<name>.safetensors is a complete trajectory file of
  /// this cache's info (encoder, pooling, sizes, units — stored in every file) with `frames` frames,
  /// lists it as if add() had written it and returns true; otherwise returns false (add() then
  /// replaces the file). Files are written atomically, so a file is either complete or absent.
  bool resume(const std::string& name, int frames);
  /// Writes cache.json. Until then the directory is not a valid cache.
  void finish();

 private:
  std::string dir_;
  FeatureCacheInfo info_;
  std::vector<FeatureTrajectory> trajectories_;
  bool finished_ = false;
};

/// An open, validated cache. Immutable; reading is thread-safe.
class FeatureCache {
 public:
  /// Reads cache.json and opens and checks every trajectory file: format tags, shapes against
  /// state_tokens/state_dim, frame counts against cache.json, dtypes, finite poses. Errors name the
  /// file (and the trajectory).
  static FeatureCache open(const std::string& dir);

  const std::string& dir() const { return dir_; }
  const FeatureCacheInfo& info() const { return info_; }
  const std::vector<FeatureTrajectory>& trajectories() const { return trajectories_; }
  std::size_t frame_size() const { return static_cast<std::size_t>(info_.state_tokens()) * info_.state_dim; }

  /// Frames [first, first + count) of trajectory i as floats: out.size() == count * frame_size().
  void read_states(std::size_t i, int first, int count, std::span<float> out) const;
  /// All poses of trajectory i.
  std::vector<Pose2> poses(std::size_t i) const;

 private:
  std::string dir_;
  FeatureCacheInfo info_;
  std::vector<FeatureTrajectory> trajectories_;
  std::vector<std::shared_ptr<const SafetensorsFile>> files_;
};

/// The train/validation split, by trajectory, deterministic: trajectories are ordered by a 64-bit
/// hash of (seed, name) (FNV-1a of the name mixed with the seed by SplitMix64), and the first
/// round(val_fraction · n) of that order are validation — at least one when val_fraction > 0 and
/// n ≥ 2, and never all. Independent of the order in cache.json and of the other names' presence
/// in the sense that a trajectory's hash depends on its name only. Indices are ascending.
struct Split {
  std::vector<std::size_t> train, validation;
};
Split split_by_trajectory(std::span<const FeatureTrajectory> trajectories, double val_fraction, std::uint64_t seed);

}  // namespace relnwm::engine
