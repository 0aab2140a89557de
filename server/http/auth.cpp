#include "server/http/auth.hpp"

#include <algorithm>
#include <cctype>
#include <random>

namespace relnwm::server::http {

bool constant_time_equal(std::string_view given, std::string_view expected) {
  if (expected.empty()) return false;
  // Every byte of `expected` is visited whatever `given` holds; volatile keeps the compiler from
  // turning the accumulation into an early exit.
  volatile unsigned char diff = given.size() == expected.size() ? 0 : 1;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const unsigned char g = i < given.size() ? static_cast<unsigned char>(given[i]) : 0;
    diff = diff | static_cast<unsigned char>(g ^ static_cast<unsigned char>(expected[i]));
  }
  return diff == 0;
}

namespace {
std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}
}  // namespace

std::optional<std::string_view> bearer_token(std::string_view authorization) {
  authorization = trim(authorization);
  constexpr std::string_view scheme = "bearer";
  if (authorization.size() <= scheme.size() || authorization[scheme.size()] != ' ') return std::nullopt;
  for (std::size_t i = 0; i < scheme.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(authorization[i])) != scheme[i]) return std::nullopt;
  auto token = trim(authorization.substr(scheme.size() + 1));
  if (token.empty()) return std::nullopt;
  return token;
}

std::optional<std::string_view> cookie_value(std::string_view header, std::string_view name) {
  while (!header.empty()) {
    const auto semi = header.find(';');
    auto pair = trim(header.substr(0, semi));
    const auto eq = pair.find('=');
    if (eq != std::string_view::npos && trim(pair.substr(0, eq)) == name) {
      auto v = trim(pair.substr(eq + 1));
      if (v.size() >= 2 && v.front() == '"' && v.back() == '"') v = v.substr(1, v.size() - 2);
      return v;
    }
    if (semi == std::string_view::npos) break;
    header.remove_prefix(semi + 1);
  }
  return std::nullopt;
}

std::string random_token() {
  std::random_device rd;
  static constexpr char hex[] = "0123456789abcdef";
  std::string s;
  for (int i = 0; i < 4; ++i) {
    std::uint32_t v = rd();
    for (int k = 0; k < 8; ++k, v >>= 4) s += hex[v & 15];
  }
  return s;
}

AuthThrottle::AuthThrottle(Clock::duration base, Clock::duration max, std::size_t max_entries,
                           Clock::duration forget_after)
    : base_(base), max_(max), max_entries_(std::max<std::size_t>(1, max_entries)), forget_after_(forget_after) {}

AuthThrottle::Clock::duration AuthThrottle::on_failure(const std::string& address, Clock::time_point now) {
  std::lock_guard lock(mutex_);
  auto it = entries_.find(address);
  if (it != entries_.end() && now - it->second.last > forget_after_) it->second.failures = 0;
  if (it == entries_.end()) {
    if (entries_.size() >= max_entries_) {
      for (auto e = entries_.begin(); e != entries_.end();)
        e = now - e->second.last > forget_after_ ? entries_.erase(e) : std::next(e);
      if (entries_.size() >= max_entries_)
        entries_.erase(std::min_element(entries_.begin(), entries_.end(), [](const auto& a, const auto& b) {
          return a.second.last < b.second.last;
        }));
    }
    it = entries_.emplace(address, Entry{}).first;
  }
  Entry& e = it->second;
  e.failures = std::min(e.failures + 1, 62);
  e.last = now;
  auto delay = base_;
  for (int i = 1; i < e.failures && delay < max_; ++i) delay *= 2;
  return std::min(delay, max_);
}

void AuthThrottle::on_success(const std::string& address) {
  std::lock_guard lock(mutex_);
  entries_.erase(address);
}

int AuthThrottle::failures(const std::string& address) const {
  std::lock_guard lock(mutex_);
  const auto it = entries_.find(address);
  return it == entries_.end() ? 0 : it->second.failures;
}

}  // namespace relnwm::server::http
