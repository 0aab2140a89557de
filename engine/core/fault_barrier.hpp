// The exception barrier of a long-lived thread (a navigator tick, a stream's round, an I/O loop, a
// DDS reader): one step runs under it, and whatever escapes the step is logged (`thread_fault`, with
// the thread's name and what), counted, and handed to `on_fault`, which stops what must stop (the
// robot); the thread goes on with its next step. Nothing escapes: a thread function that throws
// would std::terminate the whole server.
//
//   while (running) {
//     guarded("navigator", [&] { tick(); }, [&](const std::string& what) { robot.halt(); });
//     sleep_until(next);
//   }
#pragma once

#include <cstdint>
#include <exception>
#include <string>

namespace relnwm {

/// Logs and counts one fault of `thread`.
void note_thread_fault(const char* thread, const std::string& what) noexcept;
/// Faults caught by every barrier of this process since it started.
std::uint64_t thread_faults() noexcept;

/// Runs `step()`; true when it returned. After an exception: note_thread_fault, then `on_fault(what)`
/// (a throw from it is noted too, never rethrown), false.
template <class Step, class OnFault>
bool guarded(const char* thread, Step&& step, OnFault&& on_fault) noexcept {
  std::string what;
  try {
    step();
    return true;
  } catch (const std::exception& e) {
    try {
      what = e.what();
    } catch (...) {
    }
  } catch (...) {
    what = "an exception that is not a std::exception";
  }
  note_thread_fault(thread, what);
  try {
    on_fault(what);
  } catch (const std::exception& e) {
    note_thread_fault(thread, std::string("its fault handler threw too: ") + e.what());
  } catch (...) {
    note_thread_fault(thread, "its fault handler threw too");
  }
  return false;
}

}  // namespace relnwm
