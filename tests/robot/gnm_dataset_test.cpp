// Tests for robot/dataset/gnm_dataset.cpp
#include "robot/dataset/gnm_dataset.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <sstream>
#include <string>
#include <vector>

#include "engine/core/error.hpp"
#include "robot/image_io.hpp"
#include "tests/test_util.hpp"

namespace relnwm::robot {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;
using test::TempDir;

#define EXPECT_THROW_MESSAGE(stmt, substring) RELNWM_EXPECT_THROW_MESSAGE(stmt, ::relnwm::Error, substring)

const std::string kPickles = std::string(RELNWM_TEST_DATA_DIR) + "/pickles/";
constexpr int kT = 5;

Bytes read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  EXPECT_TRUE(in) << path;
  return Bytes(std::istreambuf_iterator<char>(in), {});
}

void write_text(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
}

// make_pickles.py's formula: position[i] = (0.5 i, -0.25 i), yaw[i] = 0.1 i.
std::vector<GnmPose> formula_poses(bool f32 = false) {
  std::vector<GnmPose> p;
  for (int i = 0; i < kT; ++i) {
    const double yaw = f32 ? static_cast<double>(static_cast<float>(0.1 * i)) : 0.1 * i;
    p.push_back({0.5 * i, -0.25 * i, yaw});
  }
  return p;
}

// Poses that no short decimal spells, so that a round trip that is not bit-exact shows.
std::vector<GnmPose> awkward_poses(int n, int seed) {
  std::vector<GnmPose> p;
  for (int i = 0; i < n; ++i)
    p.push_back({std::sin(seed + 0.37 * i) * 123.456789, -std::cos(seed * 1.3 + i) * 1e-7 + i / 3.0,
                 std::atan2(std::sin(i * 0.9 + seed), std::cos(i * 0.9))});
  return p;
}

RgbImage tiny_image(float shade) {
  RgbImage img;
  img.width = 8;
  img.height = 6;
  img.data.assign(8 * 6 * 3, shade);
  return img;
}

std::vector<Bytes> jpegs(int n) {
  std::vector<Bytes> out;
  for (int i = 0; i < n; ++i) out.push_back(encode_jpeg(tiny_image(0.1f * static_cast<float>(i % 10)), 80));
  return out;
}

GnmDatasetInfo unit_info() {
  GnmDatasetInfo info;
  info.name = "unit";
  info.metric_waypoint_spacing = 0.25;
  info.frame_rate_hz = 4.0;
  info.source = "gnm_dataset_test";
  return info;
}

TEST(GnmDataset, EncodeTrajDataIsPythonsProtocol2ByteForByte) {
  // traj_canonical_p2.pkl is pickle.dump({"position": ..., "yaw": ...}, f, protocol=2) by Python 3.11
  // with numpy 1.24.
  EXPECT_EQ(encode_traj_data(formula_poses()), read_bytes(kPickles + "traj_canonical_p2.pkl"));
  EXPECT_THROW_MESSAGE(encode_traj_data({}), "at least one pose");
}

TEST(GnmDataset, DecodeTrajDataReadsEveryFixtureForm) {
  for (int p : {2, 3, 4, 5}) {
    const std::string pre = kPickles + "traj_p" + std::to_string(p);
    for (const char* v : {"_f8.pkl", "_yaw_col.pkl", "_fortran.pkl"})
      EXPECT_EQ(decode_traj_data(read_bytes(pre + v), pre + v), formula_poses()) << pre + v;
    EXPECT_EQ(decode_traj_data(read_bytes(pre + "_f4.pkl"), pre), formula_poses(true)) << pre;
  }
  for (const char* v : {"traj_p4_lists.pkl", "traj_p2_tuples.pkl", "traj_p4_row_arrays.pkl"})
    EXPECT_EQ(decode_traj_data(read_bytes(kPickles + v), v), formula_poses()) << v;
}

TEST(GnmDataset, DecodeTrajDataRefusesWhatIsNoTrajectory) {
  auto decode = [](const char* name) { return decode_traj_data(read_bytes(kPickles + name), name); };
  EXPECT_THROW_MESSAGE(decode("bad_traj_position3.pkl"), "bad_traj_position3.pkl: position: expected shape [T, 2], found 3 columns");
  EXPECT_THROW_MESSAGE(decode("bad_traj_rows.pkl"), "position has 5 rows but yaw has 4");
  EXPECT_THROW_MESSAGE(decode("bad_traj_nan.pkl"), "pose 2 is not finite");
  EXPECT_THROW_MESSAGE(decode("bad_traj_no_yaw.pkl"), "missing key 'yaw'");
  EXPECT_THROW_MESSAGE(decode("bad_traj_not_dict.pkl"), "expected a dict with 'position' and 'yaw', found list");
  EXPECT_THROW_MESSAGE(decode("evil_os_system.pkl"), "forbidden global 'posix.system'");
}

TEST(GnmDataset, WriterThenReaderGivesTheSamePosesFramesAndSplits) {
  TempDir tmp;
  const std::string dir = tmp.file("unit");
  GnmDatasetWriter w(dir, unit_info());
  const auto pa = awkward_poses(4, 1), pb = awkward_poses(3, 2), pc = awkward_poses(6, 3);
  w.add_trajectory("traj_a", jpegs(4), pa);
  const std::vector<RgbImage> images = {tiny_image(0.2f), tiny_image(0.4f), tiny_image(0.6f)};
  w.add_trajectory("traj_b", images, pb);
  w.add_trajectory("traj_c", jpegs(6), pc);
  w.write_splits({{"train", {"traj_c", "traj_a"}}, {"test", {"traj_b"}}});

  const auto ds = GnmDataset::open(dir);
  EXPECT_EQ(ds.info().name, "unit");
  EXPECT_EQ(ds.info().metric_waypoint_spacing, 0.25);
  EXPECT_EQ(ds.info().frame_rate_hz, 4.0);
  EXPECT_EQ(ds.info().source, "gnm_dataset_test");
  EXPECT_EQ(ds.trajectories(), (std::vector<std::string>{"traj_a", "traj_b", "traj_c"}));
  EXPECT_EQ(ds.split("train"), (std::vector<std::string>{"traj_c", "traj_a"}));
  EXPECT_EQ(ds.split("test"), (std::vector<std::string>{"traj_b"}));
  EXPECT_EQ(read_bytes(dir + "/data_splits/unit/test/traj_names.txt"), (Bytes{'t', 'r', 'a', 'j', '_', 'b', '\n'}));

  const auto a = ds.trajectory("traj_a");
  EXPECT_EQ(a.frames, 4);
  EXPECT_EQ(a.poses, pa);  // bit-exact
  EXPECT_EQ(ds.trajectory("traj_c").poses, pc);
  const auto b = ds.trajectory("traj_b");
  EXPECT_EQ(b.poses, pb);
  ASSERT_EQ(b.frames, 3);
  EXPECT_EQ(b.frame_path(2), dir + "/traj_b/2.jpg");
  const auto img = load_image(b.frame_path(2));
  EXPECT_EQ(img.width, 8);
  EXPECT_NEAR(img.data[0], 0.6f, 0.02f);

  const GnmPose u = ds.to_units({1.0, -0.5, 0.3});
  EXPECT_DOUBLE_EQ(u.x, 4.0);
  EXPECT_DOUBLE_EQ(u.y, -2.0);
  EXPECT_EQ(u.yaw, 0.3);

  // nothing but final names is left behind
  for (const auto& e : fs::recursive_directory_iterator(dir))
    EXPECT_EQ(e.path().filename().string().find(".tmp-"), std::string::npos) << e.path();
}

// The writer's traj_data.pkl must load in real Python with numpy, as GNM's and NWM's loaders do it.
TEST(GnmDataset, PythonLoadsTheWritersTrajData) {
  if (std::system("/usr/bin/python3 -c 'import numpy' >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "/usr/bin/python3 with numpy is not available, so the Python round trip cannot run";
  TempDir tmp;
  const auto poses = awkward_poses(7, 4);
  GnmDatasetWriter w(tmp.file("ds"), unit_info());
  w.add_trajectory("t0", jpegs(7), poses);
  const std::string pkl = tmp.file("ds/t0/traj_data.pkl");
  const std::string out = tmp.file("values.txt");
  const std::string cmd =
      "/usr/bin/python3 -c \"import pickle, numpy as np, sys\n"
      "d = pickle.load(open(sys.argv[1], 'rb'))\n"
      "p, y = d['position'], d['yaw']\n"
      "assert isinstance(p, np.ndarray) and p.dtype == np.float64 and p.shape == (7, 2), (type(p), p.dtype, p.shape)\n"
      "assert isinstance(y, np.ndarray) and y.dtype == np.float64 and y.shape == (7,), (type(y), y.dtype, y.shape)\n"
      "assert sorted(d) == ['position', 'yaw']\n"
      "print('\\n'.join(float(v).hex() for row in zip(p[:, 0], p[:, 1], y) for v in row))\" " +
      pkl + " > " + out;
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  std::ifstream in(out);
  std::vector<double> values;
  for (std::string line; std::getline(in, line);) values.push_back(std::strtod(line.c_str(), nullptr));
  ASSERT_EQ(values.size(), 3u * poses.size());
  for (std::size_t i = 0; i < poses.size(); ++i) {
    EXPECT_EQ(values[3 * i], poses[i].x);
    EXPECT_EQ(values[3 * i + 1], poses[i].y);
    EXPECT_EQ(values[3 * i + 2], poses[i].yaw);
  }
}

TEST(GnmDataset, FrameCountsThatDisagreeWithThePosesAreErrorsOrTruncated) {
  TempDir tmp;
  const std::string dir = tmp.file("ds");
  GnmDatasetWriter w(dir, unit_info());
  w.add_trajectory("short", jpegs(5), awkward_poses(5, 1));
  w.add_trajectory("holey", jpegs(5), awkward_poses(5, 2));
  fs::remove(dir + "/short/4.jpg");
  fs::remove(dir + "/holey/1.jpg");

  const auto ds = GnmDataset::open(dir);
  EXPECT_THROW_MESSAGE(ds.trajectory("short"), "trajectory 'short' has 4 frames (0.jpg..3.jpg) but traj_data.pkl holds 5 poses");
  EXPECT_THROW_MESSAGE(ds.trajectory("holey"), "frame 1.jpg is missing but 4.jpg exists");
  fs::create_directories(dir + "/bare");
  fs::copy_file(dir + "/short/traj_data.pkl", dir + "/bare/traj_data.pkl");
  EXPECT_THROW_MESSAGE(ds.trajectory("bare"), "trajectory 'bare' has no frames (no 0.jpg) but traj_data.pkl holds 5 poses");
  GnmOpenOptions lenient;
  lenient.frame_mismatch = FrameMismatch::UseShorter;
  const auto t = GnmDataset::open(dir, lenient).trajectory("short");
  EXPECT_EQ(t.frames, 4);
  EXPECT_EQ(t.poses.size(), 4u);
  EXPECT_EQ(t.poses[3], awkward_poses(5, 1)[3]);
  // more frames than poses: the poses' frames, as GNM reads it (a recording cut between a frame and its pose)
  w.add_trajectory("cut", jpegs(5), awkward_poses(5, 3));
  fs::copy_file(dir + "/cut/4.jpg", dir + "/cut/5.jpg");
  EXPECT_EQ(ds.trajectory("cut").frames, 5);
  // zero-padded or foreign names are not frames
  write_text(dir + "/short/004.jpg", "x");
  write_text(dir + "/short/notes.txt", "x");
  EXPECT_EQ(GnmDataset::open(dir, lenient).trajectory("short").frames, 4);
  EXPECT_THROW_MESSAGE(ds.trajectory("../x"), "is not a trajectory name");
  EXPECT_THROW_MESSAGE(ds.trajectory("absent"), "absent/traj_data.pkl: cannot open");
}

TEST(GnmDataset, ADatasetWithoutSidecarNeedsTheSpacingFromTheCaller) {
  TempDir tmp;
  const std::string dir = tmp.file("recon");
  { GnmDatasetWriter w(dir, unit_info()); w.add_trajectory("t", jpegs(2), awkward_poses(2, 1)); }
  fs::remove(dir + "/relnwm_dataset.json");  // as a real GNM dataset has none
  EXPECT_THROW_MESSAGE(GnmDataset::open(dir), "no relnwm_dataset.json; give metric_waypoint_spacing");
  GnmOpenOptions o;
  o.metric_waypoint_spacing = 0.25;
  const auto ds = GnmDataset::open(dir + "/", o);
  EXPECT_EQ(ds.info().name, "recon");  // the folder's name
  EXPECT_EQ(ds.info().metric_waypoint_spacing, 0.25);
  EXPECT_EQ(ds.info().frame_rate_hz, 4.0);
  EXPECT_EQ(ds.trajectories(), std::vector<std::string>{"t"});
  o.metric_waypoint_spacing = -1;
  EXPECT_THROW_MESSAGE(GnmDataset::open(dir, o), "metric_waypoint_spacing: must be > 0");
  EXPECT_THROW_MESSAGE(GnmDataset::open(tmp.file("nothing")), "not a dataset directory");
}

TEST(GnmDataset, SidecarIsValidatedAndOverridable) {
  TempDir tmp;
  const std::string dir = tmp.file("ds");
  { GnmDatasetWriter w(dir, unit_info()); }
  GnmOpenOptions o;
  o.metric_waypoint_spacing = 0.38;
  o.name = "scand";
  EXPECT_EQ(GnmDataset::open(dir, o).info().metric_waypoint_spacing, 0.38);
  EXPECT_EQ(GnmDataset::open(dir, o).info().name, "scand");
  write_text(dir + "/relnwm_dataset.json", R"({"format": "relnwm-gnm-dataset/1", "name": "x", "metric_waypoint_spacing": 0.2, "colour": 1})");
  EXPECT_THROW_MESSAGE(GnmDataset::open(dir), "colour: unknown key");
  write_text(dir + "/relnwm_dataset.json", R"({"format": "other/2", "name": "x", "metric_waypoint_spacing": 0.2})");
  EXPECT_THROW_MESSAGE(GnmDataset::open(dir), "format: expected 'relnwm-gnm-dataset/1'");
  write_text(dir + "/relnwm_dataset.json", R"({"format": "relnwm-gnm-dataset/1", "name": "x", "metric_waypoint_spacing": "0.2"})");
  EXPECT_THROW_MESSAGE(GnmDataset::open(dir), "metric_waypoint_spacing: expected number, got string");
}

TEST(GnmDataset, SplitsAreReadAsGnmWritesThem) {
  TempDir tmp;
  const std::string dir = tmp.file("ds");
  GnmDatasetWriter w(dir, unit_info());
  w.add_trajectory("a", jpegs(1), awkward_poses(1, 1));
  w.add_trajectory("b", jpegs(1), awkward_poses(1, 2));
  fs::create_directories(dir + "/data_splits/unit/train");
  write_text(dir + "/data_splits/unit/train/traj_names.txt", "a\r\n\nb\r\na\n");
  const auto ds = GnmDataset::open(dir);
  EXPECT_EQ(ds.split("train"), (std::vector<std::string>{"a", "b"}));  // CRLF, blank lines, repeats
  write_text(dir + "/data_splits/unit/train/traj_names.txt", "a\nmissing\n");
  EXPECT_THROW_MESSAGE(ds.split("train"), "traj_names.txt: line 2: trajectory 'missing' has no");
  write_text(dir + "/data_splits/unit/train/traj_names.txt", "../../etc\n");
  EXPECT_THROW_MESSAGE(ds.split("train"), "line 1: '../../etc' is not a trajectory name");
  EXPECT_THROW_MESSAGE(ds.split("val"), "data_splits/unit/val/traj_names.txt: cannot open");
  // GNM keeps data_splits outside the data folder
  fs::create_directories(tmp.file("splits/unit/test"));
  write_text(tmp.file("splits/unit/test/traj_names.txt"), "b\n");
  GnmOpenOptions o;
  o.splits_dir = tmp.file("splits");
  EXPECT_EQ(GnmDataset::open(dir, o).split("test"), std::vector<std::string>{"b"});
}

TEST(GnmDataset, WriterRefusesBadInput) {
  TempDir tmp;
  const std::string dir = tmp.file("ds");
  GnmDatasetWriter w(dir, unit_info());
  w.add_trajectory("a", jpegs(2), awkward_poses(2, 1));
  EXPECT_THROW_MESSAGE(w.add_trajectory("a", jpegs(2), awkward_poses(2, 1)), "trajectory 'a' is already in the dataset");
  EXPECT_THROW_MESSAGE(w.add_trajectory("b", jpegs(3), awkward_poses(2, 1)), "3 frames but 2 poses");
  EXPECT_THROW_MESSAGE(w.add_trajectory("b", std::vector<Bytes>{}, {}), "at least one frame");
  EXPECT_THROW_MESSAGE(w.add_trajectory("b", std::vector<Bytes>{{'P', 'N', 'G', '!'}}, awkward_poses(1, 1)),
                       "frame 0 is not JPEG data");
  auto nan = awkward_poses(2, 1);
  nan[1].yaw = std::nan("");
  EXPECT_THROW_MESSAGE(w.add_trajectory("b", jpegs(2), nan), "pose 1 is not finite");
  for (const char* bad : {"", ".", "..", "x/y", "a\nb", "data_splits"})
    EXPECT_THROW_MESSAGE(w.add_trajectory(bad, jpegs(1), awkward_poses(1, 1)), "is not a usable trajectory name");
  EXPECT_FALSE(fs::exists(dir + "/b"));
  EXPECT_THROW_MESSAGE(w.write_splits({{"train", {"a"}}, {"test", {"zzz"}}}), "split 'test' names 'zzz', which is not a trajectory");
  EXPECT_THROW_MESSAGE(w.write_splits({{"train", {"a"}}, {"test", {"a"}}}), "trajectory 'a' is in split 'test' and in 'train'");
  EXPECT_FALSE(fs::exists(dir + "/data_splits"));  // validated before anything is written

  auto other = unit_info();
  other.metric_waypoint_spacing = 0.5;
  EXPECT_THROW_MESSAGE(GnmDatasetWriter(dir, other), "refusing to change it");
  EXPECT_NO_THROW(GnmDatasetWriter(dir, unit_info()));  // reopening to add is fine
  auto no_name = unit_info();
  no_name.name = "";
  EXPECT_THROW_MESSAGE(GnmDatasetWriter(tmp.file("other"), no_name), "name: '' is not a usable folder name");
}

TEST(GnmDataset, AnInterruptedTrajectoryIsInvisibleAndRewritable) {
  TempDir tmp;
  const std::string dir = tmp.file("ds");
  GnmDatasetWriter w(dir, unit_info());
  // what a writer killed between frames leaves: some frames, a temporary, no traj_data.pkl
  fs::create_directories(dir + "/cut");
  for (const char* f : {"/cut/0.jpg", "/cut/1.jpg", "/cut/7.jpg", "/cut/2.jpg.tmp-123-0"}) write_text(dir + f, "partial");
  EXPECT_TRUE(GnmDataset::open(dir).trajectories().empty());
  w.add_trajectory("cut", jpegs(2), awkward_poses(2, 5));
  EXPECT_FALSE(fs::exists(dir + "/cut/7.jpg"));
  EXPECT_FALSE(fs::exists(dir + "/cut/2.jpg.tmp-123-0"));
  const auto t = GnmDataset::open(dir).trajectory("cut");
  EXPECT_EQ(t.frames, 2);
  EXPECT_NO_THROW(load_image(t.frame_path(0)));
}

}  // namespace
}  // namespace relnwm::robot
