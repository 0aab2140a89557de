#include "server/cli/stop_signals.hpp"

#include <pthread.h>
#include <sys/syscall.h>
#include <unistd.h>

namespace relnwm::cli {
namespace {

pid_t g_main_tid = 0;

// Runs on a thread that has the signals unblocked (never the main thread: it blocks them);
// tgkill is a plain system call, safe in a handler. Blocked there, the signal stays pending until wait().
extern "C" void forward_to_main(int sig) { syscall(SYS_tgkill, getpid(), g_main_tid, sig); }

}  // namespace

StopSignals::StopSignals() {
  sigemptyset(&set_);
  sigaddset(&set_, SIGINT);
  sigaddset(&set_, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set_, nullptr);
  g_main_tid = static_cast<pid_t>(syscall(SYS_gettid));
  struct sigaction sa {};
  sa.sa_handler = forward_to_main;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = SA_RESTART;
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

int StopSignals::wait() {
  int sig = 0;
  sigwait(&set_, &sig);
  return sig;
}

}  // namespace relnwm::cli
