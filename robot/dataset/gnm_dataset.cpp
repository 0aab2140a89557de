#include "robot/dataset/gnm_dataset.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <utility>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "robot/dataset/pickle_reader.hpp"

namespace relnwm::robot {

namespace fs = std::filesystem;

namespace {

using Bytes = std::vector<std::uint8_t>;

Bytes read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open");
  Bytes bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw Error(path + ": cannot read");
  return bytes;
}

struct FileDescriptor {
  int fd = -1;
  ~FileDescriptor() {
    if (fd >= 0) ::close(fd);
  }
};

// A temporary name in the target's directory (so that rename() is atomic: same file system),
// synced before the rename so that the final name never points at data still in flight.
void write_file_atomic(const std::string& path, std::span<const std::uint8_t> bytes) {
  static std::atomic<unsigned> counter{0};
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(counter++);
  FileDescriptor f{::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666)};
  if (f.fd < 0) throw Error(path + ": cannot create the temporary file " + tmp + ": " + std::strerror(errno));
  std::string failed;
  std::size_t done = 0;
  while (done < bytes.size() && failed.empty()) {
    const ssize_t n = ::write(f.fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) failed = "cannot write " + tmp;
    else done += static_cast<std::size_t>(n);
  }
  if (failed.empty() && ::fsync(f.fd) != 0) failed = "cannot sync " + tmp;
  if (failed.empty() && ::close(std::exchange(f.fd, -1)) != 0) failed = "cannot close " + tmp;
  if (failed.empty() && ::rename(tmp.c_str(), path.c_str()) != 0) failed = "cannot rename " + tmp + " to it";
  if (!failed.empty()) {
    const int error = errno;
    ::unlink(tmp.c_str());
    throw Error(path + ": " + failed + ": " + std::strerror(error));
  }
}

void write_text_atomic(const std::string& path, const std::string& text) {
  write_file_atomic(path, {reinterpret_cast<const std::uint8_t*>(text.data()), text.size()});
}

// Makes the renames inside `dir` durable.
void sync_dir(const std::string& dir) {
  FileDescriptor f{::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC)};
  if (f.fd >= 0) ::fsync(f.fd);
}

// "<i>.jpg" as GNM names frames (f"{i}.jpg": no sign, no zero padding); the index, or -1.
long long frame_index(const std::string& file) {
  if (file.size() < 5 || file.size() > 4 + 12 || file.compare(file.size() - 4, 4, ".jpg") != 0) return -1;
  const std::string digits = file.substr(0, file.size() - 4);
  if (!std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; })) return -1;
  if (digits.size() > 1 && digits[0] == '0') return -1;
  return std::stoll(digits);
}

// ---- traj_data.pkl -------------------------------------------------------------------------------

// A numeric table read from an array or from lists: `rows` rows of `cols` values.
struct Table {
  std::size_t rows = 0;
  std::size_t cols = 0;
  std::vector<double> values;
};

// One list item as a row of numbers: a number (numpy scalars arrive as numbers), a 0-d or 1-d
// array, or a list/tuple of numbers.
std::vector<double> row_of(const PickleValue& item, const std::string& where) {
  using K = PickleValue::Kind;
  if (item.is_number()) return {item.to_double()};
  if (item.kind == K::NdArray && item.array.shape.size() <= 1) return item.array.data;
  if (item.kind == K::List || item.kind == K::Tuple) {
    std::vector<double> row;
    for (const auto& v : item.items) {
      if (!v.is_number()) throw Error(where + ": expected numbers, found " + std::string(kind_name(v.kind)));
      row.push_back(v.to_double());
    }
    return row;
  }
  throw Error(where + ": expected a number or a row of numbers, found " + std::string(kind_name(item.kind)) +
              (item.kind == PickleValue::Kind::NdArray ? " of rank " + std::to_string(item.array.shape.size()) : ""));
}

Table table_of(const PickleValue& v, const std::string& where) {
  using K = PickleValue::Kind;
  Table t;
  if (v.kind == K::NdArray) {
    const auto& shape = v.array.shape;
    if (shape.size() != 1 && shape.size() != 2)
      throw Error(where + ": expected an array of rank 1 or 2, found rank " + std::to_string(shape.size()));
    t.rows = static_cast<std::size_t>(shape[0]);
    t.cols = shape.size() == 2 ? static_cast<std::size_t>(shape[1]) : 1;
    t.values = v.array.data;
    return t;
  }
  if (v.kind == K::List || v.kind == K::Tuple) {
    t.rows = v.items.size();
    for (std::size_t i = 0; i < v.items.size(); ++i) {
      const auto row = row_of(v.items[i], where + "[" + std::to_string(i) + "]");
      if (i == 0) t.cols = row.size();
      if (row.size() != t.cols)
        throw Error(where + "[" + std::to_string(i) + "]: expected " + std::to_string(t.cols) + " values like row 0, found " +
                    std::to_string(row.size()));
      t.values.insert(t.values.end(), row.begin(), row.end());
    }
    return t;
  }
  throw Error(where + ": expected a numpy array or a list, found " + std::string(kind_name(v.kind)));
}

void put_u32(Bytes& out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}

// The opcodes of Python's pickler at protocol 2, with its memo numbering.
class Protocol2Writer {
 public:
  Bytes out;

  void op(char c) { out.push_back(static_cast<std::uint8_t>(c)); }
  void op(std::uint8_t c) { out.push_back(c); }
  void put() {  // BINPUT n: Python memoises every str, tuple, global and reduce result
    op('q');
    out.push_back(static_cast<std::uint8_t>(memo_++));
  }
  void get(int index) {
    op('h');
    out.push_back(static_cast<std::uint8_t>(index));
  }
  void global(const char* module, const char* name) {
    op('c');
    for (const char* s : {module, name}) {
      out.insert(out.end(), s, s + std::strlen(s));
      op('\n');
    }
    put();
  }
  void str(std::string_view s) {  // BINUNICODE: protocol 2 has no SHORT_BINUNICODE
    op('X');
    put_u32(out, static_cast<std::uint32_t>(s.size()));
    out.insert(out.end(), s.begin(), s.end());
    put();
  }
  void integer(std::int64_t v) {  // as save_long: the shortest of BININT1, BININT2, BININT
    if (v >= 0 && v <= 0xFF) {
      op('K');
      out.push_back(static_cast<std::uint8_t>(v));
    } else if (v >= 0 && v <= 0xFFFF) {
      op('M');
      out.push_back(static_cast<std::uint8_t>(v));
      out.push_back(static_cast<std::uint8_t>(v >> 8));
    } else {
      RELNWM_DEMAND(v >= INT32_MIN && v <= INT32_MAX);
      op('J');
      put_u32(out, static_cast<std::uint32_t>(v));
    }
  }
  // Protocol 2 has no bytes opcode: Python writes _codecs.encode(<latin1 text>, "latin1").
  void latin1(std::span<const double> values) {
    std::string s;
    s.reserve(values.size() * 12);
    for (double d : values) {
      const auto bits = std::bit_cast<std::uint64_t>(d);
      for (int i = 0; i < 8; ++i) {
        const auto b = static_cast<std::uint8_t>(bits >> (8 * i));
        if (b < 0x80) {
          s.push_back(static_cast<char>(b));
        } else {  // U+0080..U+00FF in UTF-8
          s.push_back(static_cast<char>(0xC0 | (b >> 6)));
          s.push_back(static_cast<char>(0x80 | (b & 0x3F)));
        }
      }
    }
    str(s);
  }

 private:
  int memo_ = 0;
};

}  // namespace

// ---- names, info, poses ----------------------------------------------------------------------------

bool valid_trajectory_name(const std::string& name) {
  if (name.empty() || name == "." || name == "..") return false;
  return std::none_of(name.begin(), name.end(), [](char c) { return c == '/' || c == '\0' || c == '\n' || c == '\r'; });
}

void GnmDatasetInfo::validate() const {
  if (format != kGnmDatasetFormat) throw Error("format: expected '" + std::string(kGnmDatasetFormat) + "', found '" + format + "'");
  if (!valid_trajectory_name(name)) throw Error("name: '" + name + "' is not a usable folder name");
  if (!(metric_waypoint_spacing > 0) || !std::isfinite(metric_waypoint_spacing))
    throw Error("metric_waypoint_spacing: must be > 0 (metres per unit; recon 0.25, scand 0.38, sacson 0.255)");
  if (!(frame_rate_hz > 0) || !std::isfinite(frame_rate_hz)) throw Error("frame_rate_hz: must be > 0");
}

std::vector<std::uint8_t> encode_traj_data(std::span<const GnmPose> poses) {
  if (poses.empty()) throw Error("traj_data.pkl: a trajectory needs at least one pose");
  if (poses.size() > 0x7FFFFFFF) throw Error("traj_data.pkl: too many poses");
  const auto t = static_cast<std::int64_t>(poses.size());
  std::vector<double> position, yaw;
  for (const auto& p : poses) {
    position.push_back(p.x);
    position.push_back(p.y);
    yaw.push_back(p.yaw);
  }
  // Byte for byte what pickle.dumps(d, protocol=2) gives with numpy 1.x (tests/fixtures/pickles/
  // traj_canonical_p2.pkl): memo slots 2, 3, 5, 7, 9 and 16 (_reconstruct, ndarray, _codecs.encode,
  // "latin1", b"b", the dtype) are reused for the second array, as Python's memo reuses objects.
  Protocol2Writer w;
  w.op(std::uint8_t{0x80});
  w.op(std::uint8_t{2});
  w.op('}');
  w.put();  // 0: the dict
  w.op('(');
  w.str("position");                                      // 1
  w.global("numpy.core.multiarray", "_reconstruct");      // 2
  w.global("numpy", "ndarray");                           // 3
  w.integer(0);
  w.op(std::uint8_t{0x85});
  w.put();                                                // 4: (0,)
  w.global("_codecs", "encode");                          // 5
  w.str("b");                                             // 6
  w.str("latin1");                                        // 7
  w.op(std::uint8_t{0x86});
  w.put();                                                // 8: ("b", "latin1")
  w.op('R');
  w.put();                                                // 9: b"b"
  w.op(std::uint8_t{0x87});
  w.put();                                                // 10: (ndarray, (0,), b"b")
  w.op('R');
  w.put();                                                // 11: the array
  w.op('(');
  w.integer(1);                                           // state version
  w.integer(t);
  w.integer(2);
  w.op(std::uint8_t{0x86});
  w.put();                                                // 12: (T, 2)
  w.global("numpy", "dtype");                             // 13
  w.str("f8");                                            // 14
  w.op(std::uint8_t{0x89});
  w.op(std::uint8_t{0x88});
  w.op(std::uint8_t{0x87});
  w.put();                                                // 15: ("f8", False, True)
  w.op('R');
  w.put();                                                // 16: dtype('float64')
  w.op('(');
  w.integer(3);
  w.str("<");                                             // 17
  w.op('N');
  w.op('N');
  w.op('N');
  w.integer(-1);
  w.integer(-1);
  w.integer(0);
  w.op('t');
  w.put();                                                // 18: the dtype's state
  w.op('b');
  w.op(std::uint8_t{0x89});                               // is_fortran = False
  w.get(5);
  w.latin1(position);                                     // 19
  w.get(7);
  w.op(std::uint8_t{0x86});
  w.put();                                                // 20
  w.op('R');
  w.put();                                                // 21: the raw bytes
  w.op('t');
  w.put();                                                // 22: the array's state
  w.op('b');
  w.str("yaw");                                           // 23
  w.get(2);
  w.get(3);
  w.integer(0);
  w.op(std::uint8_t{0x85});
  w.put();                                                // 24
  w.get(9);
  w.op(std::uint8_t{0x87});
  w.put();                                                // 25
  w.op('R');
  w.put();                                                // 26
  w.op('(');
  w.integer(1);
  w.integer(t);
  w.op(std::uint8_t{0x85});
  w.put();                                                // 27: (T,)
  w.get(16);
  w.op(std::uint8_t{0x89});
  w.get(5);
  w.latin1(yaw);                                          // 28
  w.get(7);
  w.op(std::uint8_t{0x86});
  w.put();                                                // 29
  w.op('R');
  w.put();                                                // 30
  w.op('t');
  w.put();                                                // 31
  w.op('b');
  w.op('u');
  w.op('.');
  return std::move(w.out);
}

std::vector<GnmPose> decode_traj_data(std::span<const std::uint8_t> bytes, const std::string& source) {
  const PickleValue v = parse_pickle(bytes, source);
  if (v.kind != PickleValue::Kind::Dict)
    throw Error(source + ": expected a dict with 'position' and 'yaw', found " + std::string(kind_name(v.kind)));
  const PickleValue* position = v.find("position");
  const PickleValue* yaw = v.find("yaw");
  if (!position) throw Error(source + ": missing key 'position'");
  if (!yaw) throw Error(source + ": missing key 'yaw'");
  const Table p = table_of(*position, source + ": position");
  const Table y = table_of(*yaw, source + ": yaw");
  if (p.rows > 0 && p.cols != 2)
    throw Error(source + ": position: expected shape [T, 2], found " + std::to_string(p.cols) + " columns");
  if (y.rows > 0 && y.cols != 1)
    throw Error(source + ": yaw: expected shape [T] or [T, 1], found " + std::to_string(y.cols) + " columns");
  if (p.rows != y.rows)
    throw Error(source + ": position has " + std::to_string(p.rows) + " rows but yaw has " + std::to_string(y.rows));
  std::vector<GnmPose> poses(p.rows);
  for (std::size_t i = 0; i < p.rows; ++i) {
    poses[i] = {p.values[2 * i], p.values[2 * i + 1], y.values[i]};
    if (!std::isfinite(poses[i].x) || !std::isfinite(poses[i].y) || !std::isfinite(poses[i].yaw))
      throw Error(source + ": pose " + std::to_string(i) + " is not finite");
  }
  return poses;
}

std::string GnmTrajectory::frame_path(int i) const { return (fs::path(dir) / (std::to_string(i) + ".jpg")).string(); }

// ---- reader ----------------------------------------------------------------------------------------

GnmDataset GnmDataset::open(const std::string& dir, const GnmOpenOptions& options) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw Error(dir + ": not a dataset directory (does not exist or is not a directory)");
  GnmDataset ds;
  ds.dir_ = dir;
  ds.frame_mismatch_ = options.frame_mismatch;
  const std::string sidecar = (fs::path(dir) / kGnmSidecarName).string();
  if (fs::exists(sidecar, ec)) {
    ds.info_ = config::from_json<GnmDatasetInfo>(config::load_file(sidecar), sidecar);
  } else {
    if (!options.metric_waypoint_spacing)
      throw Error(dir + ": no " + std::string(kGnmSidecarName) +
                  "; give metric_waypoint_spacing (the dataset's data_config.yaml value, e.g. recon 0.25)");
    std::string base = fs::path(dir).lexically_normal().filename().string();
    if (base.empty()) base = fs::path(dir).lexically_normal().parent_path().filename().string();
    ds.info_.name = base;
  }
  if (options.metric_waypoint_spacing) ds.info_.metric_waypoint_spacing = *options.metric_waypoint_spacing;
  if (options.frame_rate_hz) ds.info_.frame_rate_hz = *options.frame_rate_hz;
  if (options.name) ds.info_.name = *options.name;
  try {
    ds.info_.validate();
  } catch (const Error& e) {
    throw e.with_context(dir);
  }
  ds.splits_dir_ = options.splits_dir.empty() ? (fs::path(dir) / "data_splits").string() : options.splits_dir;
  return ds;
}

std::vector<std::string> GnmDataset::trajectories() const {
  std::vector<std::string> names;
  std::error_code ec;
  for (fs::directory_iterator it(dir_, ec), end; !ec && it != end; it.increment(ec)) {
    std::error_code e2;
    if (it->is_directory(e2) && fs::is_regular_file(it->path() / kTrajDataName, e2))
      names.push_back(it->path().filename().string());
  }
  if (ec) throw Error(dir_ + ": cannot list: " + ec.message());
  std::sort(names.begin(), names.end());
  return names;
}

std::vector<std::string> GnmDataset::split(const std::string& split) const {
  if (!valid_trajectory_name(split)) throw Error(dir_ + ": '" + split + "' is not a split name");
  const std::string path = (fs::path(splits_dir_) / info_.name / split / "traj_names.txt").string();
  const Bytes bytes = read_file(path);
  std::vector<std::string> names;
  std::set<std::string> seen;
  std::string line;
  int line_no = 0;
  auto finish_line = [&] {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();  // written on Windows
    if (line.empty()) return;
    const std::string where = path + ": line " + std::to_string(line_no);
    if (!valid_trajectory_name(line))
      throw Error(where + ": '" + line + "' is not a trajectory name");
    std::error_code ec;
    if (!fs::is_regular_file(fs::path(dir_) / line / kTrajDataName, ec))
      throw Error(where + ": trajectory '" + line + "' has no " + (fs::path(dir_) / line / kTrajDataName).string());
    if (seen.insert(line).second) names.push_back(line);
  };
  for (std::uint8_t c : bytes) {
    if (c == '\n') {
      finish_line();
      line.clear();
    } else {
      line.push_back(static_cast<char>(c));
    }
  }
  finish_line();
  return names;
}

GnmTrajectory GnmDataset::trajectory(const std::string& name) const {
  if (!valid_trajectory_name(name)) throw Error(dir_ + ": '" + name + "' is not a trajectory name");
  GnmTrajectory t;
  t.name = name;
  t.dir = (fs::path(dir_) / name).string();
  const std::string pkl = (fs::path(t.dir) / kTrajDataName).string();
  t.poses = decode_traj_data(read_file(pkl), pkl);

  std::set<long long> indices;
  std::error_code ec;
  for (fs::directory_iterator it(t.dir, ec), end; !ec && it != end; it.increment(ec)) {
    const long long i = frame_index(it->path().filename().string());
    if (i >= 0) indices.insert(i);
  }
  if (ec) throw Error(t.dir + ": cannot list: " + ec.message());
  long long frames = 0;
  while (indices.count(frames)) ++frames;
  if (!indices.empty() && *indices.rbegin() >= frames)
    throw Error(t.dir + ": frame " + std::to_string(frames) + ".jpg is missing but " + std::to_string(*indices.rbegin()) +
                ".jpg exists");
  const auto poses = static_cast<long long>(t.poses.size());
  // More frames than poses is a trajectory as GNM reads it (it indexes by the poses): what a
  // recording cut between a frame and its pose leaves (GnmTrajectoryAppender). Fewer is an error.
  if (frames < poses) {
    if (frame_mismatch_ == FrameMismatch::Error)
      throw Error(t.dir + ": trajectory '" + name + "' has " +
                  (frames ? std::to_string(frames) + " frames (0.jpg.." + std::to_string(frames - 1) + ".jpg)"
                          : std::string("no frames (no 0.jpg)")) +
                  " but " + kTrajDataName + " holds " + std::to_string(poses) + " poses");
    t.poses.resize(static_cast<std::size_t>(std::min(frames, poses)));
  }
  t.frames = static_cast<int>(t.poses.size());
  return t;
}

GnmPose GnmDataset::to_units(const GnmPose& m) const {
  return {m.x / info_.metric_waypoint_spacing, m.y / info_.metric_waypoint_spacing, m.yaw};
}

// ---- writer ----------------------------------------------------------------------------------------

GnmDatasetWriter::GnmDatasetWriter(std::string dir, GnmDatasetInfo info) : dir_(std::move(dir)), info_(std::move(info)) {
  try {
    info_.validate();
  } catch (const Error& e) {
    throw e.with_context(dir_ + "/" + kGnmSidecarName);
  }
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw Error(dir_ + ": cannot create: " + ec.message());
  const std::string sidecar = (fs::path(dir_) / kGnmSidecarName).string();
  if (fs::exists(sidecar, ec)) {
    const auto old = config::from_json<GnmDatasetInfo>(config::load_file(sidecar), sidecar);
    if (old.name != info_.name || old.metric_waypoint_spacing != info_.metric_waypoint_spacing)
      throw Error(sidecar + ": the dataset exists as '" + old.name + "' with metric_waypoint_spacing " +
                  std::to_string(old.metric_waypoint_spacing) + "; refusing to change it to '" + info_.name + "', " +
                  std::to_string(info_.metric_waypoint_spacing));
  }
  write_text_atomic(sidecar, config::to_json(info_).dump(2) + "\n");
  sync_dir(dir_);
}

void GnmDatasetWriter::add_trajectory(const std::string& name, std::span<const std::vector<std::uint8_t>> jpegs,
                                      std::span<const GnmPose> poses) {
  const std::string tdir = (fs::path(dir_) / name).string();
  if (!valid_trajectory_name(name) || name == "data_splits")
    throw Error(dir_ + ": '" + name + "' is not a usable trajectory name");
  if (jpegs.empty()) throw Error(tdir + ": a trajectory needs at least one frame");
  if (jpegs.size() != poses.size())
    throw Error(tdir + ": " + std::to_string(jpegs.size()) + " frames but " + std::to_string(poses.size()) + " poses");
  for (std::size_t i = 0; i < jpegs.size(); ++i) {
    const auto& j = jpegs[i];
    if (j.size() < 4 || j[0] != 0xFF || j[1] != 0xD8 || j[2] != 0xFF)
      throw Error(tdir + ": frame " + std::to_string(i) + " is not JPEG data (no FF D8 FF start)");
    const auto& p = poses[i];
    if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.yaw))
      throw Error(tdir + ": pose " + std::to_string(i) + " is not finite");
  }
  std::error_code ec;
  const fs::path pkl = fs::path(tdir) / kTrajDataName;
  if (fs::exists(pkl, ec)) throw Error(tdir + ": trajectory '" + name + "' is already in the dataset");
  // A folder without traj_data.pkl is what an interrupted write leaves: its frames are stale.
  if (fs::is_directory(tdir, ec)) {
    for (fs::directory_iterator it(tdir, ec), end; !ec && it != end; it.increment(ec)) {
      const std::string f = it->path().filename().string();
      if (frame_index(f) >= 0 || f.find(".tmp-") != std::string::npos) fs::remove(it->path(), ec);
    }
  }
  fs::create_directories(tdir, ec);
  if (ec) throw Error(tdir + ": cannot create: " + ec.message());
  for (std::size_t i = 0; i < jpegs.size(); ++i)
    write_file_atomic((fs::path(tdir) / (std::to_string(i) + ".jpg")).string(), jpegs[i]);
  write_file_atomic(pkl.string(), encode_traj_data(poses));
  sync_dir(tdir);
  sync_dir(dir_);
}

void GnmDatasetWriter::add_trajectory(const std::string& name, std::span<const RgbImage> frames,
                                      std::span<const GnmPose> poses, int quality) {
  std::vector<std::vector<std::uint8_t>> jpegs;
  jpegs.reserve(frames.size());
  for (const auto& f : frames) jpegs.push_back(encode_jpeg(f, quality));
  add_trajectory(name, std::span<const std::vector<std::uint8_t>>(jpegs), poses);
}

GnmTrajectoryAppender::GnmTrajectoryAppender(const GnmDatasetWriter& dataset, std::string name)
    : name_(std::move(name)), tdir_((fs::path(dataset.dir()) / name_).string()), dataset_dir_(dataset.dir()) {
  if (!valid_trajectory_name(name_) || name_ == "data_splits")
    throw Error(dataset_dir_ + ": '" + name_ + "' is not a usable trajectory name");
  std::error_code ec;
  if (fs::exists(fs::path(tdir_) / kTrajDataName, ec))
    throw Error(tdir_ + ": trajectory '" + name_ + "' is already in the dataset");
  fs::create_directories(tdir_, ec);
  if (ec) throw Error(tdir_ + ": cannot create: " + ec.message());
}

void GnmTrajectoryAppender::append(std::span<const std::uint8_t> jpeg, const GnmPose& pose) {
  const std::size_t i = poses_.size();
  if (jpeg.size() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 || jpeg[2] != 0xFF)
    throw Error(tdir_ + ": frame " + std::to_string(i) + " is not JPEG data (no FF D8 FF start)");
  if (!std::isfinite(pose.x) || !std::isfinite(pose.y) || !std::isfinite(pose.yaw))
    throw Error(tdir_ + ": pose " + std::to_string(i) + " is not finite");
  write_file_atomic((fs::path(tdir_) / (std::to_string(i) + ".jpg")).string(), jpeg);
  poses_.push_back(pose);
  const auto pkl = encode_traj_data(poses_);
  try {
    write_file_atomic((fs::path(tdir_) / kTrajDataName).string(), pkl);
  } catch (...) {
    poses_.pop_back();  // the pkl on disk still lists the frames before this one
    throw;
  }
  sync_dir(tdir_);
  if (i == 0) sync_dir(dataset_dir_);
  bytes_ += jpeg.size() + pkl.size() - pkl_bytes_;
  pkl_bytes_ = pkl.size();
}

void GnmDatasetWriter::write_splits(const std::map<std::string, std::vector<std::string>>& splits) {
  std::map<std::string, std::string> split_of;
  for (const auto& [split, names] : splits) {
    if (!valid_trajectory_name(split)) throw Error(dir_ + ": '" + split + "' is not a split name");
    for (const auto& n : names) {
      std::error_code ec;
      if (!valid_trajectory_name(n) || !fs::is_regular_file(fs::path(dir_) / n / kTrajDataName, ec))
        throw Error(dir_ + ": split '" + split + "' names '" + n + "', which is not a trajectory of the dataset");
      const auto [it, inserted] = split_of.emplace(n, split);
      if (!inserted)
        throw Error(dir_ + ": trajectory '" + n + "' is in split '" + it->second + "' and in '" + split + "'");
    }
  }
  for (const auto& [split, names] : splits) {
    const fs::path folder = fs::path(dir_) / "data_splits" / info_.name / split;
    std::error_code ec;
    fs::create_directories(folder, ec);
    if (ec) throw Error(folder.string() + ": cannot create: " + ec.message());
    std::string text;
    for (const auto& n : names) text += n + "\n";  // as GNM's data_split.py writes it
    write_text_atomic((folder / "traj_names.txt").string(), text);
    sync_dir(folder.string());
  }
}

}  // namespace relnwm::robot
