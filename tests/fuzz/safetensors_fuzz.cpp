// libFuzzer target for engine/safetensors.cpp: for any input bytes the reader either accepts the
// file, and then every tensor can be read within bounds, or throws relnwm::Error. Any other
// exception, a crash or a sanitizer report is a bug.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "engine/core/error.hpp"
#include "engine/safetensors.hpp"

namespace {

using relnwm::engine::DType;
using relnwm::engine::SafetensorsFile;
using relnwm::engine::TensorInfo;

bool is_float(DType t) { return t == DType::F32 || t == DType::F16 || t == DType::BF16; }

void check(const SafetensorsFile& file) {
  const TensorInfo* previous = nullptr;
  for (const TensorInfo& t : file.tensors()) {
    if (previous && !(previous->name < t.name)) __builtin_trap();  // sorted, unique
    if (file.find(t.name) != &t) __builtin_trap();
    previous = &t;

    // Reading every byte lets AddressSanitizer catch a span reaching past the buffer.
    unsigned sum = 0;
    for (std::uint8_t b : file.raw(t)) sum += b;
    volatile unsigned sink = sum;
    (void)sink;

    if (is_float(t.dtype)) {
      std::vector<float> out(static_cast<std::size_t>(t.numel()));
      file.read_f32(t, out);
    } else {
      try {
        (void)file.read_f32(t.name);
        __builtin_trap();  // non-float dtypes must be refused
      } catch (const relnwm::Error&) {
      }
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    check(SafetensorsFile::from_bytes(std::vector<std::uint8_t>(data, data + size), "fuzz.safetensors"));
  } catch (const relnwm::Error&) {
  }
  return 0;
}
