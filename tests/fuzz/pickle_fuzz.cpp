// libFuzzer target for robot/dataset/pickle_reader.cpp: for any input bytes the reader either
// returns a value within its limits or throws relnwm::Error. Any other exception, a crash, a hang
// or a sanitizer report is a bug (traj_data.pkl files come from users' datasets).
#include <cstddef>
#include <cstdint>
#include <span>

#include "engine/core/error.hpp"
#include "robot/dataset/pickle_reader.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  relnwm::robot::PickleLimits limits;
  limits.max_objects = 100'000;  // keeps each run short; the limit's own error path is exercised
  try {
    (void)relnwm::robot::parse_pickle(std::span(data, size), "fuzz.pkl", limits);
  } catch (const relnwm::Error&) {
  }
  return 0;
}
