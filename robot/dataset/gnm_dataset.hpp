// The GNM/ViNT/NoMaD processed dataset layout that NWM trains on (shared/spec/nwm-protocol-facts.md
// §2.1), read and written. Layout, sidecar and units: docs/datasets.md.
//
//   <dir>/relnwm_dataset.json              {"format": "relnwm-gnm-dataset/1", "name",
//                                           "metric_waypoint_spacing", "frame_rate_hz", "source"}
//   <dir>/<traj>/0.jpg, 1.jpg, ...         frames numbered from 0, no zero padding
//   <dir>/<traj>/traj_data.pkl             {"position": float64 [T, 2], "yaw": float64 [T]}
//   <dir>/data_splits/<name>/<split>/traj_names.txt   one trajectory name per line
//
// Poses are returned as stored: x, y in metres in the recording's odometry frame, yaw in radians.
// NWM's "units" are metres / metric_waypoint_spacing (GnmDataset::to_units).
//
//   GnmDatasetWriter w(dir, {.name = "sim", .metric_waypoint_spacing = 0.25});
//   w.add_trajectory("run_0", jpegs, poses);          // frames + traj_data.pkl, each file atomic
//   w.write_splits({{"train", {"run_0"}}, {"test", {}}});
//
//   auto ds = GnmDataset::open(dir);                  // or {.metric_waypoint_spacing = 0.25}
//   for (const auto& name : ds.split("test")) {
//     GnmTrajectory t = ds.trajectory(name);           // t.poses[i] belongs to t.frame_path(i)
//   }
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "robot/image_io.hpp"

namespace relnwm::robot {

constexpr const char* kGnmDatasetFormat = "relnwm-gnm-dataset/1";
constexpr const char* kGnmSidecarName = "relnwm_dataset.json";
constexpr const char* kTrajDataName = "traj_data.pkl";

/// The sidecar: what GNM keeps in data_config.yaml for a dataset, next to the data.
struct GnmDatasetInfo {
  std::string format = kGnmDatasetFormat;
  std::string name;                      // the dataset's name, as in data_splits/<name>/
  double metric_waypoint_spacing = 0.0;  // metres per NWM unit (recon 0.25, scand 0.38, ...)
  double frame_rate_hz = 4.0;            // NWM treats every dataset as 4 Hz
  std::string source;                    // free text: where the data came from

  template <class V>
  void visit(V& v) {
    v("format", format, "must be relnwm-gnm-dataset/1");
    v("name", name, "dataset name; data_splits/<name>/ holds its splits");
    v("metric_waypoint_spacing", metric_waypoint_spacing, "metres per dataset unit");
    v("frame_rate_hz", frame_rate_hz, "frames per second");
    v("source", source, "where the data came from");
  }
  /// Throws relnwm::Error naming the first invalid field.
  void validate() const;
};

/// One pose of traj_data.pkl: x, y in metres, yaw in radians.
struct GnmPose {
  double x = 0;
  double y = 0;
  double yaw = 0;
  bool operator==(const GnmPose&) const = default;
};

struct GnmTrajectory {
  std::string name;
  std::string dir;              // <dataset>/<name>
  std::vector<GnmPose> poses;   // one per frame
  int frames = 0;               // == poses.size()

  std::string frame_path(int i) const;  // <dir>/<i>.jpg
};

/// What to do when a trajectory has fewer JPEGs than poses. GNM and NWM index frames by
/// len(traj_data["position"]) and never count the JPEGs, so a shortfall only shows when a frame is
/// loaded; here it is an error by default. More JPEGs than poses is read as GNM reads it (the
/// poses' frames; the others are ignored): what a recording cut between a frame and its pose leaves.
enum class FrameMismatch { Error, UseShorter };

struct GnmOpenOptions {
  std::optional<double> metric_waypoint_spacing;  // overrides the sidecar; required without one
  std::optional<double> frame_rate_hz;            // overrides the sidecar (default 4 without one)
  std::optional<std::string> name;                // overrides the sidecar (default: the folder's name)
  std::string splits_dir;                         // default <dir>/data_splits; GNM keeps it elsewhere
  FrameMismatch frame_mismatch = FrameMismatch::Error;
};

/// A GNM-layout dataset directory, opened for reading. Cheap to open: trajectories are read on demand.
class GnmDataset {
 public:
  /// Reads the sidecar (when present) and applies the overrides. Throws relnwm::Error.
  static GnmDataset open(const std::string& dir, const GnmOpenOptions& options = {});

  const std::string& dir() const { return dir_; }
  const GnmDatasetInfo& info() const { return info_; }

  /// Every sub-folder holding traj_data.pkl, sorted by name.
  std::vector<std::string> trajectories() const;
  /// The names in <splits_dir>/<name>/<split>/traj_names.txt (empty lines skipped), each checked to
  /// be a trajectory of this dataset.
  std::vector<std::string> split(const std::string& split) const;
  /// Reads traj_data.pkl and counts the frames. Throws relnwm::Error naming the trajectory.
  GnmTrajectory trajectory(const std::string& name) const;

  /// x, y divided by metric_waypoint_spacing (NWM's units); yaw unchanged.
  GnmPose to_units(const GnmPose& metres) const;

 private:
  std::string dir_;
  std::string splits_dir_;
  GnmDatasetInfo info_;
  FrameMismatch frame_mismatch_ = FrameMismatch::Error;
};

/// Writes a dataset in the layout. Every file is written to a temporary name and renamed, and a
/// trajectory's traj_data.pkl comes after its frames, so an interrupted writer leaves no partial
/// file under a final name and no listed trajectory with missing frames.
class GnmDatasetWriter {
 public:
  /// Creates `dir` (and parents) and writes the sidecar. An existing sidecar must agree on name
  /// and spacing (adding to a dataset is fine, silently changing its units is not).
  GnmDatasetWriter(std::string dir, GnmDatasetInfo info);

  /// Writes <name>/<i>.jpg from encoded JPEG bytes and <name>/traj_data.pkl. One pose per frame.
  /// Refuses a name that is already a trajectory; clears frames an interrupted write left behind.
  void add_trajectory(const std::string& name, std::span<const std::vector<std::uint8_t>> jpegs,
                      std::span<const GnmPose> poses);
  /// The same from RGB images, encoded as JPEG at `quality`.
  void add_trajectory(const std::string& name, std::span<const RgbImage> frames, std::span<const GnmPose> poses,
                      int quality = 90);

  /// Writes data_splits/<name>/<split>/traj_names.txt for each split ("train", "test", ...). Each
  /// name must be a trajectory of the dataset and may appear in one split only.
  void write_splits(const std::map<std::string, std::vector<std::string>>& splits);

  const std::string& dir() const { return dir_; }

 private:
  std::string dir_;
  GnmDatasetInfo info_;
};

/// A trajectory written frame by frame (a recording, server/recorder): each append() writes
/// <i>.jpg, then rewrites traj_data.pkl with every pose so far, both atomically and synced, so the
/// trajectory on disk is readable up to its last complete frame whenever the writer stops (a crash,
/// SIGKILL, a power loss): a frame whose pose is not in the pkl yet is an extra JPEG, which readers
/// never index (they count the poses).
class GnmTrajectoryAppender {
 public:
  /// Refuses a name that is already a trajectory of `dataset` (its folder holds traj_data.pkl).
  GnmTrajectoryAppender(const GnmDatasetWriter& dataset, std::string name);
  void append(std::span<const std::uint8_t> jpeg, const GnmPose& pose);
  const std::string& name() const { return name_; }
  const std::string& dir() const { return tdir_; }
  int frames() const { return static_cast<int>(poses_.size()); }
  std::uint64_t bytes() const { return bytes_; }  // JPEGs and the latest pkl

 private:
  std::string name_, tdir_, dataset_dir_;
  std::vector<GnmPose> poses_;
  std::uint64_t bytes_ = 0, pkl_bytes_ = 0;
};

/// The bytes of traj_data.pkl for `poses`: exactly what Python 3 with numpy writes with
/// pickle.dump({"position": float64 [T, 2], "yaw": float64 [T]}, f, protocol=2), so that every
/// GNM/NWM tool (and Python 2) can read it.
std::vector<std::uint8_t> encode_traj_data(std::span<const GnmPose> poses);
/// Parses traj_data.pkl bytes: position [T, 2] and yaw [T] or [T, 1] as any numeric numpy array, or
/// as lists (of numbers, of pairs, of numpy rows). Extra keys are ignored. `source` names them in errors.
std::vector<GnmPose> decode_traj_data(std::span<const std::uint8_t> bytes, const std::string& source);

/// True for names usable as a trajectory folder and a traj_names.txt line: not empty, not "." or
/// "..", no '/', NUL, CR or LF.
bool valid_trajectory_name(const std::string& name);

}  // namespace relnwm::robot
