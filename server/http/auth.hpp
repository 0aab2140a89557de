// Authentication helpers: a constant-time token comparison, the Bearer header and cookie parsers,
// and the per-address throttle that delays the answers to clients that keep failing.
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

namespace relnwm::server::http {

/// True when `given` equals `expected`; the time taken depends only on expected's length, never on
/// where the two differ. An empty `expected` matches nothing.
bool constant_time_equal(std::string_view given, std::string_view expected);

/// The token of an `Authorization: Bearer <token>` header value (scheme case-insensitive).
std::optional<std::string_view> bearer_token(std::string_view authorization);

/// The value of cookie `name` in a `Cookie:` header value.
std::optional<std::string_view> cookie_value(std::string_view cookie_header, std::string_view name);

/// A random token of 32 hex digits (std::random_device).
std::string random_token();

/// Consecutive authentication failures per remote address. Each failure returns the delay to wait
/// before answering: base, 2·base, 4·base, ... up to max. A success forgets the address. Entries
/// expire `forget_after` after their last failure, and the table holds at most `max_entries`
/// addresses (the stalest goes first), so a flood of addresses cannot grow memory. Thread-safe.
class AuthThrottle {
 public:
  using Clock = std::chrono::steady_clock;
  AuthThrottle(Clock::duration base, Clock::duration max, std::size_t max_entries = 4096,
               Clock::duration forget_after = std::chrono::minutes(10));

  Clock::duration on_failure(const std::string& address, Clock::time_point now = Clock::now());
  void on_success(const std::string& address);
  int failures(const std::string& address) const;

 private:
  struct Entry {
    int failures = 0;
    Clock::time_point last;
  };
  Clock::duration base_, max_;
  std::size_t max_entries_;
  Clock::duration forget_after_;
  mutable std::mutex mutex_;
  std::map<std::string, Entry> entries_;
};

}  // namespace relnwm::server::http
