// SIGINT / SIGTERM for the long-running commands (serve, sim serve-dds): the main thread waits
// for them with sigwait(); construct before starting any thread of your own.
#pragma once

#include <csignal>

namespace relnwm::cli {

/// Blocks SIGINT and SIGTERM in the calling (main) thread, which threads started later inherit,
/// and sends any that reach a thread started earlier (OpenBLAS starts its pool at load, signals
/// unblocked) back to the main thread. Without the forwarding, a signal that arrives while the
/// main thread is not yet in wait() takes its default action through such a thread: the process
/// dies without stopping the robot.
class StopSignals {
 public:
  StopSignals();
  /// Waits for SIGINT or SIGTERM and returns it.
  int wait();

 private:
  sigset_t set_{};
};

}  // namespace relnwm::cli
