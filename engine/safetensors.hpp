// safetensors files: a memory-mapped, bounds-checked reader and an atomic writer.
//
// Format (huggingface/safetensors):
//   bytes [0, 8)        N, unsigned 64-bit little-endian: the header length
//   bytes [8, 8+N)      UTF-8 JSON object: "name": {"dtype": "F32", "shape": [d0, ...],
//                       "data_offsets": [begin, end]} per tensor, plus an optional "__metadata__"
//                       object of string -> string
//   bytes [8+N, EOF)    the data buffer; offsets are relative to its start, little-endian, C order
// The reader accepts exactly the files the reference reader accepts: offsets inside the buffer,
// no overlaps, end - begin == prod(shape) * sizeof(dtype), unique names. The writer pads the header
// with spaces to a multiple of 8 so that the data starts 8-byte aligned.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace relnwm::engine {

/// Tensor element types. Only F32, F16 and BF16 can be read as floats; the others are recognised
/// so that files holding them (an I64 step counter, say) still open.
enum class DType { F64, F32, F16, BF16, I64, I32, I16, I8, U8, BOOL };

std::string_view dtype_name(DType t);
std::size_t dtype_size(DType t);

struct TensorInfo {
  std::string name;
  DType dtype = DType::F32;
  std::vector<std::int64_t> shape;
  std::uint64_t begin = 0;  // offsets into the data buffer, end one past
  std::uint64_t end = 0;

  std::int64_t numel() const;
  std::string shape_str() const;  // "[384,3,16,16]"
};

/// An open safetensors file. Immutable; reading is thread-safe.
class SafetensorsFile {
 public:
  /// Memory-maps and validates `path`. Throws relnwm::Error naming the file and the tensor.
  static SafetensorsFile open(const std::string& path);
  /// Validates an in-memory copy (tests, fuzzing). `source` names it in errors.
  static SafetensorsFile from_bytes(std::vector<std::uint8_t> bytes, std::string source);

  const std::string& source() const { return source_; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  /// All tensors, sorted by name.
  const std::vector<TensorInfo>& tensors() const { return tensors_; }
  /// Nullptr when absent.
  const TensorInfo* find(std::string_view name) const;

  /// Converts a F32/F16/BF16 tensor to floats; out.size() must equal numel.
  void read_f32(const TensorInfo& t, std::span<float> out) const;
  std::vector<float> read_f32(std::string_view name) const;
  /// The raw little-endian bytes of a tensor.
  std::span<const std::uint8_t> raw(const TensorInfo& t) const;

 private:
  SafetensorsFile() = default;
  void parse();

  std::string source_;
  std::shared_ptr<const void> storage_;  // owns the mapping or the vector
  const std::uint8_t* data_ = nullptr;   // whole file
  std::size_t size_ = 0;
  std::size_t data_start_ = 0;           // 8 + N
  std::map<std::string, std::string> metadata_;
  std::vector<TensorInfo> tensors_;
};

/// One tensor a model file must (or may) hold, and where its floats go.
struct ExpectedTensor {
  std::string name;
  std::vector<std::int64_t> shape;
  std::vector<float>* dest;
  bool optional = false;
};

/// Reads every expected tensor into its `dest`, checking presence, shape, dtype (F32/F16/BF16) and
/// finiteness, and that the file holds no other tensor. Collects every problem and throws one
/// relnwm::Error: "<file>: not <what>: problem; problem; ...<hint>".
void read_expected(const SafetensorsFile& file, std::span<const ExpectedTensor> tensors, const std::string& what,
                   const std::string& hint = {});

std::string shape_str(const std::vector<std::int64_t>& shape);

/// One tensor to write: float data stored as `dtype` (F32, F16 or BF16; rounded to nearest even).
struct TensorToWrite {
  std::string name;
  std::vector<std::int64_t> shape;
  std::span<const float> data;
  DType dtype = DType::F32;
};

/// The bytes of a safetensors file holding `tensors` and `metadata`.
std::vector<std::uint8_t> serialize_safetensors(std::span<const TensorToWrite> tensors,
                                                const std::map<std::string, std::string>& metadata);
/// Writes atomically: a temporary file next to `path`, then rename, so a crash never leaves a
/// truncated file under the final name.
void write_safetensors(const std::string& path, std::span<const TensorToWrite> tensors,
                       const std::map<std::string, std::string>& metadata);

}  // namespace relnwm::engine
