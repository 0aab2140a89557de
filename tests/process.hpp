// A child process for integration tests: started with argv, its stdout read line by line (stderr
// to a file), stopped with a signal. The DDS tests run several at once: a simulator peer, a server,
// a probe - each a real process on loopback.
//
//   test::Process p({RELNWM_BINARY, "sim", "serve-dds", "--config", cfg}, dir.file("sim.err"));
//   ASSERT_TRUE(p.wait_for_line("sim serve-dds: world seed", 30s));
//   p.signal(SIGKILL);
#pragma once

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <string>
#include <vector>

namespace relnwm::test {

class Process {
 public:
  Process(std::vector<std::string> args, const std::string& stderr_file) : stderr_file_(stderr_file) {
    int out[2];
    if (pipe(out) != 0) return;
    pid_ = fork();
    if (pid_ == 0) {
      dup2(out[1], 1);
      const int err = open(stderr_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      dup2(err, 2);
      close(out[0]);
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(out[1]);
    out_ = out[0];
    fcntl(out_, F_SETFL, fcntl(out_, F_GETFL) | O_NONBLOCK);
  }
  ~Process() {
    if (running()) {
      signal(SIGKILL);
      wait(std::chrono::seconds(5));
    }
    if (out_ >= 0) close(out_);
  }
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;

  pid_t pid() const { return pid_; }
  bool running() const { return pid_ > 0 && !exited_; }
  void signal(int sig) const {
    if (running()) kill(pid_, sig);
  }
  /// Waits for the exit; its code (-signal when killed), or 999 on timeout.
  int wait(std::chrono::duration<double> timeout) {
    const auto end = std::chrono::steady_clock::now() + timeout;
    while (!exited_ && std::chrono::steady_clock::now() < end) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        exited_ = true;
        code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
        break;
      }
      usleep(5000);
    }
    pump();
    return exited_ ? code_ : 999;
  }

  /// Reads what stdout has now; the complete lines so far.
  const std::vector<std::string>& lines() {
    pump();
    return lines_;
  }
  /// Waits for a stdout line containing `text`; false on timeout or exit.
  bool wait_for_line(const std::string& text, std::chrono::duration<double> timeout, std::size_t from = 0) {
    const auto end = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      pump();
      for (std::size_t i = from; i < lines_.size(); ++i)
        if (lines_[i].find(text) != std::string::npos) return true;
      if (std::chrono::steady_clock::now() >= end) return false;
      int status = 0;
      if (!exited_ && waitpid(pid_, &status, WNOHANG) == pid_) {
        exited_ = true;
        code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
      }
      if (exited_) {
        pump();
        for (std::size_t i = from; i < lines_.size(); ++i)
          if (lines_[i].find(text) != std::string::npos) return true;
        return false;
      }
      pollfd p{out_, POLLIN, 0};
      ::poll(&p, 1, 50);
    }
  }
  const std::string& stderr_file() const { return stderr_file_; }

 private:
  void pump() {
    if (out_ < 0) return;
    char buf[65536];
    for (ssize_t n; (n = read(out_, buf, sizeof buf)) > 0;) partial_.append(buf, static_cast<std::size_t>(n));
    for (std::size_t nl; (nl = partial_.find('\n')) != std::string::npos;) {
      lines_.push_back(partial_.substr(0, nl));
      partial_.erase(0, nl + 1);
    }
  }
  std::string stderr_file_;
  pid_t pid_ = -1;
  int out_ = -1;
  bool exited_ = false;
  int code_ = 0;
  std::string partial_;
  std::vector<std::string> lines_;
};

}  // namespace relnwm::test
