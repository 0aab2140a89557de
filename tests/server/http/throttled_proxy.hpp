// A slow link for the tests: a TCP proxy on loopback whose server-to-client direction carries at
// most `bytes_per_s` (a token bucket of 4 KiB), the other direction unthrottled. A client that
// connects to port() reaches the server at `target_port` as if over a link of that rate; the bytes
// the link cannot carry yet wait where they would on a real one: in the sender's socket buffer and
// the queue before the bottleneck (the proxy's receive buffer).
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <vector>

namespace relnwm::test {

class ThrottledProxy {
 public:
  ThrottledProxy(int target_port, double bytes_per_s) : target_(target_port), rate_(bytes_per_s) {
    listen_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    if (listen_ < 0 || ::bind(listen_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(listen_, 8) != 0)
      throw std::runtime_error("ThrottledProxy: cannot listen");
    socklen_t len = sizeof a;
    ::getsockname(listen_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    acceptor_ = std::thread([this] { accept_loop(); });
  }
  ~ThrottledProxy() {
    stop_ = true;
    ::shutdown(listen_, SHUT_RDWR);
    ::close(listen_);
    acceptor_.join();
    {
      std::lock_guard g(mu_);
      for (int fd : fds_) ::shutdown(fd, SHUT_RDWR);
    }
    for (auto& t : pumps_) t.join();
    for (int fd : fds_) ::close(fd);
  }
  ThrottledProxy(const ThrottledProxy&) = delete;
  ThrottledProxy& operator=(const ThrottledProxy&) = delete;

  int port() const { return port_; }

 private:
  void accept_loop() {
    while (!stop_) {
      const int client = ::accept(listen_, nullptr, nullptr);
      if (client < 0) return;
      const int server = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      a.sin_port = htons(static_cast<std::uint16_t>(target_));
      if (::connect(server, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
        ::close(client);
        ::close(server);
        continue;
      }
      std::lock_guard g(mu_);
      fds_.push_back(client);
      fds_.push_back(server);
      pumps_.emplace_back([this, client, server] { pump(client, server, 0); });
      pumps_.emplace_back([this, client, server] { pump(server, client, rate_); });
    }
  }

  // Copies from `from` to `to`; with a rate, no faster than it (bytes leave as the bucket fills).
  void pump(int from, int to, double rate) {
    using Clock = std::chrono::steady_clock;
    constexpr double kBurst = 4096;
    std::vector<char> buf(16384);
    double tokens = kBurst;
    auto last = Clock::now();
    for (;;) {
      std::size_t want = buf.size();
      if (rate > 0) {
        const auto now = Clock::now();
        tokens = std::min(kBurst, tokens + rate * std::chrono::duration<double>(now - last).count());
        last = now;
        if (tokens < 1024) {
          std::this_thread::sleep_for(std::chrono::duration<double>((1024 - tokens) / rate));
          continue;
        }
        want = static_cast<std::size_t>(tokens);
      }
      const ssize_t n = ::recv(from, buf.data(), want, 0);
      if (n <= 0) break;
      if (rate > 0) tokens -= static_cast<double>(n);
      for (ssize_t off = 0; off < n;) {
        const ssize_t w = ::send(to, buf.data() + off, static_cast<std::size_t>(n - off), MSG_NOSIGNAL);
        if (w <= 0) return (void)::shutdown(from, SHUT_RDWR);
        off += w;
      }
    }
    ::shutdown(to, SHUT_WR);
  }

  int target_;
  double rate_;
  int listen_ = -1;
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::thread acceptor_;
  std::mutex mu_;
  std::vector<int> fds_;
  std::vector<std::thread> pumps_;
};

}  // namespace relnwm::test
