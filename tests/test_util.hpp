// Shared helpers for relnwm's tests.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <unistd.h>
#include <vector>

#include "engine/core/error.hpp"
#include "engine/rng.hpp"

namespace relnwm::test {

/// Expects `stmt` to throw an exception whose what() contains `substr`.
#define RELNWM_EXPECT_THROW_MESSAGE(stmt, ExType, substr)                                         \
  do {                                                                                            \
    try {                                                                                         \
      stmt;                                                                                       \
      ADD_FAILURE() << "expected " #ExType " containing '" << (substr) << "', nothing thrown";   \
    } catch (const ExType& e) {                                                                   \
      EXPECT_NE(std::string(e.what()).find(substr), std::string::npos)                            \
          << "message: " << e.what() << "\nexpected to contain: " << (substr);                    \
    }                                                                                             \
  } while (0)

inline std::vector<float> random_normal(std::size_t n, std::uint64_t seed, float scale = 1.0f) {
  engine::Rng rng(seed, 77);
  std::vector<float> v(n);
  for (auto& x : v) x = rng.normal() * scale;
  return v;
}

inline float max_abs_diff(std::span<const float> a, std::span<const float> b) {
  EXPECT_EQ(a.size(), b.size());
  float m = 0;
  for (std::size_t i = 0; i < std::min(a.size(), b.size()); ++i) m = std::max(m, std::abs(a[i] - b[i]));
  return m;
}

/// A fresh directory under the system temp dir, removed at destruction.
class TempDir {
 public:
  TempDir() {
    path_ = std::filesystem::temp_directory_path() /
            ("relnwm-test-" + std::to_string(::getpid()) + "-" + std::to_string(counter()++));
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  std::string file(const std::string& name) const { return (path_ / name).string(); }
  const std::filesystem::path& path() const { return path_; }

 private:
  static int& counter() {
    static int c = 0;
    return c;
  }
  std::filesystem::path path_;
};

}  // namespace relnwm::test
