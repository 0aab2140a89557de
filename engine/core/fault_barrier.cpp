#include "engine/core/fault_barrier.hpp"

#include <atomic>

#include "engine/core/log.hpp"

namespace relnwm {

namespace {
std::atomic<std::uint64_t> g_faults{0};
}

void note_thread_fault(const char* thread, const std::string& what) noexcept {
  g_faults.fetch_add(1, std::memory_order_relaxed);
  try {
    log::error("thread_fault").kv("thread", thread).kv("what", what);
  } catch (...) {
  }
}

std::uint64_t thread_faults() noexcept { return g_faults.load(std::memory_order_relaxed); }

}  // namespace relnwm
