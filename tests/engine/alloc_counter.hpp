// Counts heap allocations of the whole process while a function runs. alloc_counter.cpp replaces
// malloc and friends (libstdc++, libgomp and Eigen included), so it may be linked into one test
// executable only.
#pragma once

#include <functional>

namespace relnwm::test {

/// Runs f and returns how many allocations (malloc, calloc, realloc, memalign, ...) it made.
long allocations_during(const std::function<void()>& f);

}  // namespace relnwm::test
