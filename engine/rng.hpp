// A portable random generator: the same numbers on every platform, compiler and standard library
// (std::normal_distribution is not). xoshiro256** seeded by SplitMix64; floats come from integer
// arithmetic and a single rounding, so no libm call or FMA contraction can change them.
#pragma once

#include <cstdint>
#include <string_view>

namespace relnwm::engine {

class Rng {
 public:
  /// `stream` separates independent sequences under one seed (one per tensor, say).
  explicit Rng(std::uint64_t seed, std::uint64_t stream = 0) {
    std::uint64_t x = seed ^ (stream * 0xD1B54A32D192ED03ull);
    for (auto& s : s_) s = splitmix64(x);
  }

  std::uint64_t next_u64() {
    const std::uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const std::uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }

  /// Uniform in [0, 1) with 24 random bits (exact in float).
  float uniform() { return static_cast<float>(next_u64() >> 40) * 0x1.0p-24f; }

  /// Uniform in [-1, 1) with 24 random bits.
  float uniform_pm1() {
    return static_cast<float>(static_cast<std::int64_t>(next_u64() >> 40) - (1ll << 23)) * 0x1.0p-23f;
  }

  /// Zero mean, unit variance, bounded by ±2√3: the Irwin-Hall sum of four uniforms, an
  /// approximate normal (a natural truncated normal for initialisation).
  float normal() {
    std::int64_t sum = 0;
    for (int i = 0; i < 4; ++i) sum += static_cast<std::int64_t>(next_u64() >> 40);
    // (sum - 2^25) has standard deviation 2^24/√3; 1.7320508075688772 is √3 to double precision.
    return static_cast<float>(static_cast<double>(sum - (1ll << 25)) * (1.7320508075688772 * 0x1.0p-24));
  }

  /// A stream id from a name (FNV-1a), for per-tensor streams.
  static std::uint64_t stream_of(std::string_view name) {
    std::uint64_t h = 0xcbf29ce484222325ull;
    for (unsigned char c : name) h = (h ^ c) * 0x100000001b3ull;
    return h;
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  static std::uint64_t splitmix64(std::uint64_t& x) {
    std::uint64_t z = (x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  std::uint64_t s_[4];
};

}  // namespace relnwm::engine
