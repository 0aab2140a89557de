// A minimal, bounds-checked unpickler for the data that Python 3 (pickle protocols 2-5) and numpy
// write for GNM/NWM `traj_data.pkl` files: dicts, lists, tuples, strings, numbers and numpy arrays.
// It never executes anything: the only globals it accepts are the handful numpy's own pickles name
// (array reconstruction, dtype, scalar, and `_codecs.encode` for protocol 2 bytes), and each is
// interpreted here, not called. Everything else is a relnwm::Error naming the source, the byte
// offset and what was expected. Accepted input: docs/datasets.md.
//
//   auto v = robot::load_pickle("traj/traj_data.pkl");
//   const robot::PickleValue* pos = v.find("position");     // nullptr when absent
//   if (pos && pos->kind == robot::PickleValue::Kind::NdArray)
//     use(pos->array.shape, pos->array.data);                 // [T, 2] as doubles, C order
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace relnwm::robot {

/// A numpy array converted to doubles. int64 values beyond 2^53 lose precision.
struct NdArray {
  std::string dtype;                 // as numpy spells it with byte order: "<f8", "<f4", "<i8", "|u1", ...
  std::vector<std::int64_t> shape;   // empty for a 0-d array
  std::vector<double> data;          // prod(shape) values in C (row-major) order, whatever the file's order

  std::size_t size() const { return data.size(); }
};

/// One unpickled value. A plain tree: shared references in the pickle are copied.
struct PickleValue {
  enum class Kind { None, Bool, Int, Float, String, Bytes, List, Tuple, Dict, NdArray };

  // declared here, defined where PickleValue is complete: pair<PickleValue, PickleValue> of an
  // incomplete type cannot be checked for default construction in the class itself (clang)
  PickleValue();
  PickleValue(const PickleValue&);
  PickleValue(PickleValue&&) noexcept;
  PickleValue& operator=(const PickleValue&);
  PickleValue& operator=(PickleValue&&) noexcept;
  ~PickleValue();

  Kind kind = Kind::None;
  bool boolean = false;
  std::int64_t integer = 0;
  double number = 0;
  std::string text;                                          // String (UTF-8) or Bytes
  std::vector<PickleValue> items;                            // List, Tuple
  std::vector<std::pair<PickleValue, PickleValue>> entries;  // Dict, in insertion order, keys unique
  NdArray array;                                             // NdArray

  /// The value under a string key of a Dict; nullptr when absent or when this is not a Dict.
  const PickleValue* find(std::string_view key) const;
  /// Bool, Int or Float (numpy scalars unpickle as these).
  bool is_number() const { return kind == Kind::Bool || kind == Kind::Int || kind == Kind::Float; }
  double to_double() const;  // of a number; 0 otherwise
};

std::string_view kind_name(PickleValue::Kind kind);

/// Bounds against hostile input. Each limit's error says which one was hit.
struct PickleLimits {
  std::size_t max_input_bytes = std::size_t{256} << 20;
  int max_depth = 100;                  // nesting of containers in the result
  std::size_t max_objects = 1'000'000;  // objects created while unpickling, and values in the result
  // The result's array elements may not exceed the input's byte count (plus this slack), so that
  // one array referenced many times through the memo cannot blow up into copies.
  std::size_t array_element_slack = 1024;
};

/// Unpickles `bytes`; `source` names them in errors ("traj_data.pkl: byte 37 (BINUNICODE): ...").
PickleValue parse_pickle(std::span<const std::uint8_t> bytes, const std::string& source,
                         const PickleLimits& limits = {});
/// Reads and unpickles a file.
PickleValue load_pickle(const std::string& path, const PickleLimits& limits = {});

}  // namespace relnwm::robot
