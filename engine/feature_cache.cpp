#include "engine/feature_cache.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "engine/float16.hpp"
#include "engine/safetensors.hpp"

namespace relnwm::engine {

namespace fs = std::filesystem;

namespace {

constexpr const char* kIndexName = "cache.json";

bool valid_name(const std::string& name) {
  if (name.empty() || name == "." || name == "..") return false;
  return std::all_of(name.begin(), name.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' ||
           c == '-';
  });
}

std::uint64_t split_hash(std::uint64_t seed, const std::string& name) {
  std::uint64_t h = 0xcbf29ce484222325ull;  // FNV-1a
  for (unsigned char c : name) h = (h ^ c) * 0x100000001b3ull;
  std::uint64_t z = h ^ (seed * 0x9E3779B97F4A7C15ull);  // SplitMix64 finaliser
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

template <class T>
T require(const config::Json& j, const char* key, const std::string& where) {
  const auto it = j.find(key);
  if (it == j.end()) throw Error(where + ": missing key '" + key + "'");
  T v{};
  config::read_value(*it, where + "." + key, v);
  return v;
}

}  // namespace

void FeatureCacheInfo::validate() const {
  if (encoder_id.empty()) throw Error("encoder_id: must not be empty");
  if (state_pool < 1) throw Error("state_pool: must be >= 1");
  if (grid < 1) throw Error("grid: must be >= 1");
  if (grid % state_pool) throw Error("state_pool: " + std::to_string(state_pool) + " does not divide grid " + std::to_string(grid));
  if (state_dim < 1) throw Error("state_dim: must be >= 1");
  if (!(metric_waypoint_spacing > 0) || !std::isfinite(metric_waypoint_spacing))
    throw Error("metric_waypoint_spacing: must be > 0");
  if (!(frame_rate_hz > 0) || !std::isfinite(frame_rate_hz)) throw Error("frame_rate_hz: must be > 0");
}

namespace {

// Everything a state depends on, as cache.json lists it (and every trajectory file repeats it).
config::Json info_json(const FeatureCacheInfo& info) {
  return {{"format", kFeatureCacheFormat},
          {"encoder_id", info.encoder_id},
          {"state_pool", info.state_pool},
          {"grid", info.grid},
          {"state_tokens", info.state_tokens()},
          {"state_dim", info.state_dim},
          {"metric_waypoint_spacing", info.metric_waypoint_spacing},
          {"frame_rate_hz", info.frame_rate_hz}};
}

}  // namespace

FeatureCacheWriter::FeatureCacheWriter(std::string dir, FeatureCacheInfo info) : dir_(std::move(dir)), info_(std::move(info)) {
  info_.validate();
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw Error(dir_ + ": cannot create the cache directory: " + ec.message());
}

void FeatureCacheWriter::add(const std::string& name, std::span<const float> states, std::span<const Pose2> poses) {
  if (finished_) throw Error(dir_ + ": add() after finish()");
  if (!valid_name(name)) throw Error(dir_ + ": trajectory name '" + name + "' must be non-empty [A-Za-z0-9._-]");
  for (const auto& t : trajectories_)
    if (t.name == name) throw Error(dir_ + ": duplicate trajectory name '" + name + "'");
  const std::size_t frame = static_cast<std::size_t>(info_.state_tokens()) * info_.state_dim;
  if (poses.empty()) throw Error(dir_ + ": trajectory '" + name + "' has no frames");
  if (states.size() != poses.size() * frame)
    throw Error(dir_ + ": trajectory '" + name + "': " + std::to_string(states.size()) + " state values for " +
                std::to_string(poses.size()) + " poses of " + std::to_string(frame) + " values each");
  std::vector<float> p(poses.size() * 3);
  for (std::size_t i = 0; i < poses.size(); ++i) {
    p[3 * i] = static_cast<float>(poses[i].x);
    p[3 * i + 1] = static_cast<float>(poses[i].y);
    p[3 * i + 2] = static_cast<float>(poses[i].theta);
  }
  const auto n = static_cast<std::int64_t>(poses.size());
  const TensorToWrite tensors[] = {
      {"states", {n, info_.state_tokens(), info_.state_dim}, states, DType::F16},
      {"poses", {n, 3}, p, DType::F32},
  };
  const std::string file = name + ".safetensors";
  write_safetensors((fs::path(dir_) / file).string(), tensors,
                    {{"relnwm.format", kFeatureCacheFormat}, {"relnwm.cache_info", info_json(info_).dump()}});
  trajectories_.push_back({name, static_cast<int>(n), file});
}

bool FeatureCacheWriter::resume(const std::string& name, int frames) {
  if (finished_) throw Error(dir_ + ": resume() after finish()");
  if (!valid_name(name)) throw Error(dir_ + ": trajectory name '" + name + "' must be non-empty [A-Za-z0-9._-]");
  for (const auto& t : trajectories_)
    if (t.name == name) throw Error(dir_ + ": duplicate trajectory name '" + name + "'");
  const std::string file = name + ".safetensors";
  const fs::path path = fs::path(dir_) / file;
  if (!fs::exists(path)) return false;
  try {
    const auto f = SafetensorsFile::open(path.string());
    const auto& meta = f.metadata();
    const auto fmt = meta.find("relnwm.format"), inf = meta.find("relnwm.cache_info");
    if (fmt == meta.end() || fmt->second != kFeatureCacheFormat || inf == meta.end() ||
        config::Json::parse(inf->second) != info_json(info_))
      return false;
    const TensorInfo *states = f.find("states"), *poses = f.find("poses");
    const std::vector<std::int64_t> want_states = {frames, info_.state_tokens(), info_.state_dim}, want_poses = {frames, 3};
    if (!states || !poses || states->shape != want_states || poses->shape != want_poses) return false;
  } catch (const Error&) {
    return false;  // not ours or damaged: add() rewrites it
  } catch (const config::Json::exception&) {
    return false;
  }
  trajectories_.push_back({name, frames, file});
  return true;
}

void FeatureCacheWriter::finish() {
  if (finished_) return;
  config::Json j = info_json(info_);
  j["trajectories"] = config::Json::array();
  for (const auto& t : trajectories_) j["trajectories"].push_back({{"name", t.name}, {"frames", t.frames}, {"file", t.file}});
  const fs::path final_path = fs::path(dir_) / kIndexName;
  const fs::path tmp = fs::path(dir_) / (std::string(kIndexName) + ".tmp");
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out << j.dump(2) << "\n";
    if (!out) throw Error(tmp.string() + ": cannot write");
  }
  std::error_code ec;
  fs::rename(tmp, final_path, ec);
  if (ec) throw Error(final_path.string() + ": cannot rename into place: " + ec.message());
  finished_ = true;
}

FeatureCache FeatureCache::open(const std::string& dir) {
  const std::string index = (fs::path(dir) / kIndexName).string();
  if (!fs::exists(index)) throw Error(dir + ": not a feature cache (no " + kIndexName + ")");
  const config::Json j = config::load_file(index);
  if (!j.is_object()) throw Error(index + ": expected a JSON object");
  FeatureCache c;
  c.dir_ = dir;
  const auto format = require<std::string>(j, "format", index);
  if (format != kFeatureCacheFormat)
    throw Error(index + ": format '" + format + "' is not " + kFeatureCacheFormat);
  FeatureCacheInfo& info = c.info_;
  info.encoder_id = require<std::string>(j, "encoder_id", index);
  info.state_pool = require<int>(j, "state_pool", index);
  info.grid = require<int>(j, "grid", index);
  info.state_dim = require<int>(j, "state_dim", index);
  info.metric_waypoint_spacing = require<double>(j, "metric_waypoint_spacing", index);
  info.frame_rate_hz = require<double>(j, "frame_rate_hz", index);
  try {
    info.validate();
  } catch (const Error& e) {
    throw e.with_context(index);
  }
  const int m = require<int>(j, "state_tokens", index);
  if (m != info.state_tokens())
    throw Error(index + ": state_tokens " + std::to_string(m) + " is not (grid / state_pool)^2 = " +
                std::to_string(info.state_tokens()));
  const auto it = j.find("trajectories");
  if (it == j.end() || !it->is_array()) throw Error(index + ": 'trajectories' must be an array");
  if (it->empty()) throw Error(index + ": no trajectories");
  std::set<std::string> names;
  for (std::size_t i = 0; i < it->size(); ++i) {
    const auto& e = (*it)[i];
    const std::string where = index + ": trajectories[" + std::to_string(i) + "]";
    if (!e.is_object()) throw Error(where + ": expected an object");
    FeatureTrajectory t{require<std::string>(e, "name", where), require<int>(e, "frames", where),
                        require<std::string>(e, "file", where)};
    if (!names.insert(t.name).second) throw Error(where + ": duplicate trajectory name '" + t.name + "'");
    if (t.frames < 1) throw Error(where + ": frames must be >= 1");
    if (!valid_name(t.file)) throw Error(where + ": file '" + t.file + "' must be a plain file name in the cache directory");
    const std::string path = (fs::path(dir) / t.file).string();
    auto file = std::make_shared<const SafetensorsFile>(SafetensorsFile::open(path));
    const auto& meta = file->metadata();
    const auto f = meta.find("relnwm.format");
    if (f == meta.end() || f->second != kFeatureCacheFormat)
      throw Error(path + ": metadata relnwm.format is not " + std::string(kFeatureCacheFormat));
    const TensorInfo* states = file->find("states");
    const TensorInfo* poses = file->find("poses");
    if (!states) throw Error(path + ": no tensor 'states'");
    if (!poses) throw Error(path + ": no tensor 'poses'");
    const std::vector<std::int64_t> want_states = {t.frames, m, info.state_dim}, want_poses = {t.frames, 3};
    if (states->shape != want_states)
      throw Error(path + ": 'states' is " + states->shape_str() + ", cache.json says [" + std::to_string(t.frames) + "," +
                  std::to_string(m) + "," + std::to_string(info.state_dim) + "]");
    if (poses->shape != want_poses)
      throw Error(path + ": 'poses' is " + poses->shape_str() + ", cache.json says [" + std::to_string(t.frames) + ",3]");
    for (const TensorInfo* ti : {states, poses})
      if (ti->dtype != DType::F16 && ti->dtype != DType::F32 && ti->dtype != DType::BF16)
        throw Error(path + ": '" + ti->name + "' has dtype " + std::string(dtype_name(ti->dtype)) + " (expected F16, BF16 or F32)");
    const auto p = file->read_f32("poses");
    for (std::size_t k = 0; k < p.size(); ++k)
      if (!std::isfinite(p[k])) throw Error(path + ": pose " + std::to_string(k / 3) + " is not finite");
    c.trajectories_.push_back(std::move(t));
    c.files_.push_back(std::move(file));
  }
  return c;
}

void FeatureCache::read_states(std::size_t i, int first, int count, std::span<float> out) const {
  RELNWM_DEMAND(i < trajectories_.size());
  RELNWM_DEMAND(first >= 0 && count >= 0 && first + count <= trajectories_[i].frames);
  const std::size_t n = frame_size() * static_cast<std::size_t>(count);
  RELNWM_DEMAND(out.size() == n);
  const SafetensorsFile& f = *files_[i];
  const TensorInfo& t = *f.find("states");
  const auto raw = f.raw(t);
  const std::size_t esize = dtype_size(t.dtype), begin = frame_size() * static_cast<std::size_t>(first);
  const std::uint8_t* src = raw.data() + begin * esize;
  if (t.dtype == DType::F32) {
    std::memcpy(out.data(), src, n * sizeof(float));
    return;
  }
  for (std::size_t k = 0; k < n; ++k) {
    std::uint16_t h;
    std::memcpy(&h, src + 2 * k, 2);
    out[k] = t.dtype == DType::F16 ? f16_to_f32(h) : bf16_to_f32(h);
  }
}

std::vector<Pose2> FeatureCache::poses(std::size_t i) const {
  RELNWM_DEMAND(i < trajectories_.size());
  const auto p = files_[i]->read_f32("poses");
  std::vector<Pose2> out(p.size() / 3);
  for (std::size_t k = 0; k < out.size(); ++k) out[k] = {p[3 * k], p[3 * k + 1], p[3 * k + 2]};
  return out;
}

Split split_by_trajectory(std::span<const FeatureTrajectory> trajectories, double val_fraction, std::uint64_t seed) {
  if (!(val_fraction >= 0 && val_fraction < 1)) throw Error("val_fraction: must be in [0, 1)");
  const std::size_t n = trajectories.size();
  std::vector<std::pair<std::uint64_t, std::size_t>> order(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = {split_hash(seed, trajectories[i].name), i};
  std::sort(order.begin(), order.end());
  std::size_t n_val = static_cast<std::size_t>(std::llround(val_fraction * static_cast<double>(n)));
  if (val_fraction > 0 && n >= 2) n_val = std::max<std::size_t>(n_val, 1);
  if (n_val >= n) n_val = n == 0 ? 0 : n - 1;
  Split s;
  for (std::size_t k = 0; k < n; ++k) (k < n_val ? s.validation : s.train).push_back(order[k].second);
  std::sort(s.train.begin(), s.train.end());
  std::sort(s.validation.begin(), s.validation.end());
  return s;
}

}  // namespace relnwm::engine
