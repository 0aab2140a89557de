#include "engine/safetensors.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <atomic>
#include <bit>
#include <cerrno>
#include <cstring>
#include <limits>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <utility>

#include "engine/core/error.hpp"
#include "engine/float16.hpp"

namespace relnwm::engine {
namespace {

// Element data is copied with memcpy, which matches the little-endian file format only on a
// little-endian host (all we build for).
static_assert(std::endian::native == std::endian::little, "safetensors I/O assumes little-endian");

using Json = nlohmann::json;

constexpr std::uint64_t kMaxHeaderSize = 100'000'000;  // the reference reader's MAX_HEADER_SIZE
constexpr DType kAllDTypes[] = {DType::F64, DType::F32, DType::F16, DType::BF16, DType::I64,
                                DType::I32, DType::I16, DType::I8,  DType::U8,   DType::BOOL};

std::optional<DType> parse_dtype(std::string_view s) {
  for (DType t : kAllDTypes) {
    if (dtype_name(t) == s) return t;
  }
  return std::nullopt;
}

// prod(shape), or nullopt for a negative dimension or when a partial product exceeds INT64_MAX
// (so that TensorInfo::numel() can never overflow on a validated tensor).
std::optional<std::uint64_t> element_count(std::span<const std::int64_t> shape) {
  std::uint64_t n = 1;
  for (std::int64_t d : shape) {
    if (d < 0) return std::nullopt;
    const auto ud = static_cast<std::uint64_t>(d);
    if (ud != 0 && n > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max()) / ud) {
      return std::nullopt;
    }
    n *= ud;
  }
  return n;
}

// A non-negative JSON integer. Floats such as 2.0 are rejected, as by the reference (serde).
std::optional<std::uint64_t> to_u64(const Json& j) {
  if (j.is_number_unsigned()) return j.get<std::uint64_t>();
  if (j.is_number_integer() && j.get<std::int64_t>() == 0) return 0;  // "-0"
  return std::nullopt;
}

// nlohmann's default parse keeps the last of repeated keys; a file naming a tensor twice must be
// rejected instead, so the parser callback tracks the keys of every open object.
Json parse_header(std::string_view text, const std::string& source) {
  std::vector<std::set<std::string>> open_objects;
  auto check_keys = [&](int, Json::parse_event_t event, Json& parsed) {
    if (event == Json::parse_event_t::object_start) {
      open_objects.emplace_back();
    } else if (event == Json::parse_event_t::object_end) {
      open_objects.pop_back();
    } else if (event == Json::parse_event_t::key) {
      const auto& key = parsed.get_ref<const std::string&>();
      if (!open_objects.back().insert(key).second) {
        throw Error(source + (open_objects.size() == 1 ? ": duplicate tensor name '" : ": duplicate key '") +
                    key + "' in the header");
      }
    }
    return true;
  };
  try {
    return Json::parse(text.begin(), text.end(), check_keys);
  } catch (const Json::exception& e) {
    throw Error(source + ": header is not valid JSON: " + e.what());
  }
}

std::string shape_string(std::span<const std::int64_t> shape) {
  std::string s = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) s += (i ? "," : "") + std::to_string(shape[i]);
  return s + "]";
}

std::string offsets_str(const TensorInfo& t) {
  return "[" + std::to_string(t.begin) + "," + std::to_string(t.end) + "]";
}

TensorInfo parse_tensor(const std::string& source, const std::string& name, const Json& entry,
                        std::uint64_t buffer_size) {
  const std::string where = source + ": tensor '" + name + "': ";
  if (!entry.is_object()) throw Error(where + "entry is not a JSON object");
  for (const auto& [key, value] : entry.items()) {
    if (key != "dtype" && key != "shape" && key != "data_offsets") {
      throw Error(where + "unknown field '" + key + "'");
    }
  }
  for (const char* key : {"dtype", "shape", "data_offsets"}) {
    if (!entry.contains(key)) throw Error(where + "missing field '" + key + "'");
  }
  TensorInfo t;
  t.name = name;

  const Json& dtype = entry.at("dtype");
  if (!dtype.is_string()) throw Error(where + "dtype is not a string");
  const std::optional<DType> parsed = parse_dtype(dtype.get_ref<const std::string&>());
  if (!parsed) throw Error(where + "unknown dtype '" + dtype.get<std::string>() + "'");
  t.dtype = *parsed;

  const Json& shape = entry.at("shape");
  if (!shape.is_array()) throw Error(where + "shape is not an array");
  for (const Json& d : shape) {
    const std::optional<std::uint64_t> v = to_u64(d);
    if (!v || *v > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max())) {
      throw Error(where + "shape must hold non-negative integers, got " + d.dump().substr(0, 40));
    }
    t.shape.push_back(static_cast<std::int64_t>(*v));
  }

  const Json& offsets = entry.at("data_offsets");
  const bool two = offsets.is_array() && offsets.size() == 2;
  const std::optional<std::uint64_t> begin = two ? to_u64(offsets[0]) : std::nullopt;
  const std::optional<std::uint64_t> end = two ? to_u64(offsets[1]) : std::nullopt;
  if (!begin || !end) throw Error(where + "data_offsets must be two non-negative integers");
  t.begin = *begin;
  t.end = *end;
  if (t.begin > t.end) throw Error(where + "data_offsets " + offsets_str(t) + " begin after end");
  if (t.end > buffer_size) {
    throw Error(where + "data_offsets " + offsets_str(t) + " exceed the data buffer (" +
                std::to_string(buffer_size) + " bytes)");
  }

  const std::optional<std::uint64_t> count = element_count(t.shape);
  const std::uint64_t size = dtype_size(t.dtype);
  if (!count || *count > std::numeric_limits<std::uint64_t>::max() / size) {
    throw Error(where + "shape " + t.shape_str() + " has too many elements (overflow)");
  }
  if (*count * size != t.end - t.begin) {
    throw Error(where + "shape " + t.shape_str() + " of " + std::string(dtype_name(t.dtype)) + " needs " +
                std::to_string(*count * size) + " bytes but data_offsets " + offsets_str(t) + " hold " +
                std::to_string(t.end - t.begin));
  }
  return t;
}

// Closes a file descriptor on every path out of a function.
struct FileDescriptor {
  int fd = -1;
  explicit FileDescriptor(int f) : fd(f) {}
  FileDescriptor(const FileDescriptor&) = delete;
  FileDescriptor& operator=(const FileDescriptor&) = delete;
  ~FileDescriptor() {
    if (fd >= 0) ::close(fd);
  }
};

bool write_all(int fd, std::span<const std::uint8_t> bytes) {
  while (!bytes.empty()) {
    const ssize_t n = ::write(fd, bytes.data(), bytes.size());
    if (n < 0 && errno == EINTR) continue;
    if (n == 0) errno = EIO;  // write() made no progress without saying why
    if (n <= 0) return false;
    bytes = bytes.subspan(static_cast<std::size_t>(n));
  }
  return true;
}

}  // namespace

std::string_view dtype_name(DType t) {
  switch (t) {
    case DType::F64: return "F64";
    case DType::F32: return "F32";
    case DType::F16: return "F16";
    case DType::BF16: return "BF16";
    case DType::I64: return "I64";
    case DType::I32: return "I32";
    case DType::I16: return "I16";
    case DType::I8: return "I8";
    case DType::U8: return "U8";
    case DType::BOOL: return "BOOL";
  }
  RELNWM_DEMAND(false);
}

std::size_t dtype_size(DType t) {
  switch (t) {
    case DType::F64: case DType::I64: return 8;
    case DType::F32: case DType::I32: return 4;
    case DType::F16: case DType::BF16: case DType::I16: return 2;
    case DType::I8: case DType::U8: case DType::BOOL: return 1;
  }
  RELNWM_DEMAND(false);
}

std::int64_t TensorInfo::numel() const {
  std::int64_t n = 1;
  for (std::int64_t d : shape) n *= d;
  return n;
}

std::string TensorInfo::shape_str() const { return shape_string(shape); }

SafetensorsFile SafetensorsFile::open(const std::string& path) {
  FileDescriptor fd{::open(path.c_str(), O_RDONLY | O_CLOEXEC)};
  if (fd.fd < 0) throw Error(path + ": cannot open: " + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd.fd, &st) != 0) throw Error(path + ": cannot stat: " + std::strerror(errno));
  if (S_ISDIR(st.st_mode)) throw Error(path + ": is a directory, not a safetensors file");
  if (!S_ISREG(st.st_mode)) throw Error(path + ": is not a regular file");

  SafetensorsFile f;
  f.source_ = path;
  f.size_ = static_cast<std::size_t>(st.st_size);
  if (f.size_ > 0) {  // mmap rejects length 0; parse() reports the empty file
    // The mapping outlives the descriptor. A file truncated by someone else while mapped would
    // fault on access; weights files are not rewritten in place (write_safetensors renames).
    void* p = ::mmap(nullptr, f.size_, PROT_READ, MAP_PRIVATE, fd.fd, 0);
    if (p == MAP_FAILED) throw Error(path + ": cannot map: " + std::strerror(errno));
    f.storage_ = std::shared_ptr<const void>(p, [n = f.size_](const void* q) { ::munmap(const_cast<void*>(q), n); });
    f.data_ = static_cast<const std::uint8_t*>(p);
  }
  f.parse();
  return f;
}

SafetensorsFile SafetensorsFile::from_bytes(std::vector<std::uint8_t> bytes, std::string source) {
  auto owned = std::make_shared<const std::vector<std::uint8_t>>(std::move(bytes));
  SafetensorsFile f;
  f.source_ = std::move(source);
  f.data_ = owned->data();
  f.size_ = owned->size();
  f.storage_ = std::move(owned);
  f.parse();
  return f;
}

void SafetensorsFile::parse() {
  if (size_ < 8) {
    throw Error(source_ + ": file has " + std::to_string(size_) +
                " bytes, fewer than the 8-byte header length that starts a safetensors file");
  }
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | data_[i];
  if (n > kMaxHeaderSize) {
    throw Error(source_ + ": header length " + std::to_string(n) + " exceeds the 100 MB limit");
  }
  if (n > size_ - 8) {
    throw Error(source_ + ": header length " + std::to_string(n) + " exceeds the file (" +
                std::to_string(size_) + " bytes)");
  }
  data_start_ = 8 + static_cast<std::size_t>(n);
  const std::uint64_t buffer_size = size_ - data_start_;

  const Json header = parse_header({reinterpret_cast<const char*>(data_) + 8, static_cast<std::size_t>(n)}, source_);
  if (!header.is_object()) throw Error(source_ + ": header is not a JSON object");
  for (const auto& [name, entry] : header.items()) {
    if (name != "__metadata__") {
      tensors_.push_back(parse_tensor(source_, name, entry, buffer_size));
    } else if (!entry.is_null()) {  // the reference reads it as Option<HashMap>, so null is allowed
      if (!entry.is_object()) throw Error(source_ + ": __metadata__ is not a JSON object");
      for (const auto& [key, value] : entry.items()) {
        if (!value.is_string()) throw Error(source_ + ": __metadata__ value of '" + key + "' is not a string");
        metadata_[key] = value.get<std::string>();
      }
    }
  }
  std::sort(tensors_.begin(), tensors_.end(), [](const TensorInfo& a, const TensorInfo& b) { return a.name < b.name; });

  // The reference reader requires the tensors to tile the data buffer exactly.
  std::vector<const TensorInfo*> by_offset;
  for (const TensorInfo& t : tensors_) by_offset.push_back(&t);
  std::sort(by_offset.begin(), by_offset.end(), [](const TensorInfo* a, const TensorInfo* b) {
    return std::pair(a->begin, a->end) < std::pair(b->begin, b->end);
  });
  const TensorInfo* previous = nullptr;
  std::uint64_t covered = 0;
  for (const TensorInfo* t : by_offset) {
    if (previous && t->begin < previous->end) {
      throw Error(source_ + ": tensors '" + previous->name + "' " + offsets_str(*previous) + " and '" + t->name +
                  "' " + offsets_str(*t) + " overlap");
    }
    covered += t->end - t->begin;
    previous = t;
  }
  if (covered != buffer_size) {
    throw Error(source_ + ": data buffer has " + std::to_string(buffer_size - covered) +
                " bytes not covered by any tensor");
  }
}

const TensorInfo* SafetensorsFile::find(std::string_view name) const {
  const auto it = std::lower_bound(tensors_.begin(), tensors_.end(), name,
                                   [](const TensorInfo& t, std::string_view n) { return t.name < n; });
  return it != tensors_.end() && it->name == name ? &*it : nullptr;
}

std::span<const std::uint8_t> SafetensorsFile::raw(const TensorInfo& t) const {
  RELNWM_DEMAND(t.begin <= t.end && t.end <= size_ - data_start_);  // t must come from this file
  return {data_ + data_start_ + t.begin, static_cast<std::size_t>(t.end - t.begin)};
}

void SafetensorsFile::read_f32(const TensorInfo& t, std::span<float> out) const {
  const std::string where = source_ + ": tensor '" + t.name + "': ";
  if (t.dtype != DType::F32 && t.dtype != DType::F16 && t.dtype != DType::BF16) {
    throw Error(where + "has dtype " + std::string(dtype_name(t.dtype)) +
                "; only F32, F16 and BF16 can be read as floats");
  }
  if (out.size() != static_cast<std::uint64_t>(t.numel())) {
    throw Error(where + "has " + std::to_string(t.numel()) + " elements but the output holds " +
                std::to_string(out.size()));
  }
  const std::span<const std::uint8_t> bytes = raw(t);
  if (bytes.empty()) return;  // memcpy with a null pointer is undefined even for 0 bytes
  if (t.dtype == DType::F32) {
    std::memcpy(out.data(), bytes.data(), bytes.size());
    return;
  }
  for (std::size_t i = 0; i < out.size(); ++i) {
    std::uint16_t h;
    std::memcpy(&h, bytes.data() + 2 * i, 2);
    out[i] = t.dtype == DType::F16 ? f16_to_f32(h) : bf16_to_f32(h);
  }
}

std::vector<float> SafetensorsFile::read_f32(std::string_view name) const {
  const TensorInfo* t = find(name);
  if (!t) throw Error(source_ + ": no tensor named '" + std::string(name) + "'");
  std::vector<float> out(static_cast<std::size_t>(t->numel()));
  read_f32(*t, out);
  return out;
}

std::vector<std::uint8_t> serialize_safetensors(std::span<const TensorToWrite> tensors,
                                                const std::map<std::string, std::string>& metadata) {
  std::vector<const TensorToWrite*> order;
  for (const TensorToWrite& t : tensors) order.push_back(&t);
  std::sort(order.begin(), order.end(), [](const TensorToWrite* a, const TensorToWrite* b) { return a->name < b->name; });

  // ordered_json keeps __metadata__ first and the fields in the reference writer's order.
  nlohmann::ordered_json header = nlohmann::ordered_json::object();
  if (!metadata.empty()) header["__metadata__"] = metadata;
  std::uint64_t offset = 0;
  for (std::size_t i = 0; i < order.size(); ++i) {
    const TensorToWrite& t = *order[i];
    const std::string where = "tensor '" + t.name + "': ";
    if (i > 0 && order[i - 1]->name == t.name) throw Error(where + "written twice");
    if (t.name == "__metadata__") throw Error(where + "the name is reserved for the metadata");
    if (t.dtype != DType::F32 && t.dtype != DType::F16 && t.dtype != DType::BF16) {
      throw Error(where + "cannot write dtype " + std::string(dtype_name(t.dtype)) + "; only F32, F16 and BF16");
    }
    const std::optional<std::uint64_t> count = element_count(t.shape);
    if (!count || *count != t.data.size()) {
      throw Error(where + "shape " + shape_string(t.shape) + " does not match the " +
                  std::to_string(t.data.size()) + " floats given");
    }
    const std::uint64_t end = offset + *count * dtype_size(t.dtype);
    header[t.name] = {{"dtype", dtype_name(t.dtype)}, {"shape", t.shape}, {"data_offsets", {offset, end}}};
    offset = end;
  }

  std::string text;
  try {
    text = header.dump();
  } catch (const nlohmann::ordered_json::exception& e) {
    throw Error(std::string("a tensor name or metadata string is not valid UTF-8: ") + e.what());
  }
  text.append((8 - text.size() % 8) % 8, ' ');  // so that the data starts 8-byte aligned

  std::vector<std::uint8_t> out;
  out.reserve(8 + text.size() + offset);
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::uint8_t>(static_cast<std::uint64_t>(text.size()) >> (8 * i)));
  out.insert(out.end(), text.begin(), text.end());
  for (const TensorToWrite* t : order) {
    for (float v : t->data) {
      if (t->dtype == DType::F32) {
        const auto u = std::bit_cast<std::uint32_t>(v);
        for (int i = 0; i < 4; ++i) out.push_back(static_cast<std::uint8_t>(u >> (8 * i)));
      } else {
        const std::uint16_t h = t->dtype == DType::F16 ? f32_to_f16(v) : f32_to_bf16(v);
        out.push_back(static_cast<std::uint8_t>(h));
        out.push_back(static_cast<std::uint8_t>(h >> 8));
      }
    }
  }
  return out;
}

void write_safetensors(const std::string& path, std::span<const TensorToWrite> tensors,
                       const std::map<std::string, std::string>& metadata) {
  std::vector<std::uint8_t> bytes;
  try {
    bytes = serialize_safetensors(tensors, metadata);
  } catch (const Error& e) {
    throw e.with_context(path);
  }
  // A unique name in the target's directory, so that rename() is atomic (same file system).
  static std::atomic<unsigned> counter{0};
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(counter++);
  FileDescriptor fd{::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666)};
  if (fd.fd < 0) throw Error(path + ": cannot create the temporary file " + tmp + ": " + std::strerror(errno));

  std::string failed;
  if (!write_all(fd.fd, bytes)) {
    failed = "cannot write " + tmp;
  } else if (::fsync(fd.fd) != 0) {  // the data must be on disk before the name points at it
    failed = "cannot sync " + tmp;
  } else if (::close(std::exchange(fd.fd, -1)) != 0) {
    failed = "cannot close " + tmp;
  } else if (::rename(tmp.c_str(), path.c_str()) != 0) {
    failed = "cannot rename " + tmp + " to it";
  }
  if (!failed.empty()) {
    const int error = errno;
    ::unlink(tmp.c_str());
    throw Error(path + ": " + failed + ": " + std::strerror(error));
  }
}

std::string shape_str(const std::vector<std::int64_t>& shape) {
  std::string out = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) out += (i ? "," : "") + std::to_string(shape[i]);
  return out + "]";
}

void read_expected(const SafetensorsFile& file, std::span<const ExpectedTensor> tensors, const std::string& what,
                   const std::string& hint) {
  std::vector<std::string> problems;
  std::set<std::string> expected;
  for (const ExpectedTensor& e : tensors) {
    expected.insert(e.name);
    const TensorInfo* t = file.find(e.name);
    if (!t) {
      if (!e.optional) problems.push_back("missing '" + e.name + "' " + shape_str(e.shape));
      continue;
    }
    if (t->shape != e.shape) {
      problems.push_back("'" + e.name + "' is " + t->shape_str() + ", expected " + shape_str(e.shape));
      continue;
    }
    if (t->dtype != DType::F32 && t->dtype != DType::F16 && t->dtype != DType::BF16) {
      problems.push_back("'" + e.name + "' has dtype " + std::string(dtype_name(t->dtype)) + ", expected F32, F16 or BF16");
      continue;
    }
    e.dest->resize(static_cast<std::size_t>(t->numel()));
    file.read_f32(*t, *e.dest);
    for (float v : *e.dest)
      if (!std::isfinite(v)) {
        problems.push_back("'" + e.name + "' contains non-finite values");
        break;
      }
  }
  std::vector<std::string> unexpected;
  for (const auto& t : file.tensors())
    if (!expected.count(t.name)) unexpected.push_back(t.name);
  if (!unexpected.empty()) {
    std::string list;
    for (std::size_t i = 0; i < unexpected.size() && i < 8; ++i) list += (i ? ", " : "") + unexpected[i];
    if (unexpected.size() > 8) list += ", ... (" + std::to_string(unexpected.size()) + " in all)";
    problems.push_back("unexpected tensors: " + list);
  }
  if (problems.empty()) return;
  std::string msg = file.source() + ": not " + what + ": ";
  for (std::size_t i = 0; i < problems.size() && i < 12; ++i) msg += (i ? "; " : "") + problems[i];
  if (problems.size() > 12) msg += "; ... (" + std::to_string(problems.size()) + " problems in all)";
  throw Error(msg + "." + hint);
}

}  // namespace relnwm::engine
