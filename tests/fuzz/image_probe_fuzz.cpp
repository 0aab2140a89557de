// libFuzzer target for robot/image_probe.cpp: for any bytes the probe either reports a JPEG, PNG or
// WebP of a positive size or throws relnwm::Error, reading nothing past the input (ASan).
#include <cstddef>
#include <cstdint>
#include <span>

#include "engine/core/error.hpp"
#include "robot/image_probe.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    const auto h = relnwm::robot::probe_image(std::span(data, size), "fuzz");
    if (h.width <= 0 || h.height <= 0) __builtin_trap();
    if (h.format != "jpeg" && h.format != "png" && h.format != "webp") __builtin_trap();
  } catch (const relnwm::Error&) {
  }
  return 0;
}
