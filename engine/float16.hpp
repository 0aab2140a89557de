// IEEE half (F16) and bfloat16 (BF16) <-> float conversions in portable integer arithmetic.
#pragma once

#include <bit>
#include <cstdint>

namespace relnwm::engine {

/// BF16 -> float: the 16 bits become the high half of the float (exact).
inline float bf16_to_f32(std::uint16_t h) { return std::bit_cast<float>(static_cast<std::uint32_t>(h) << 16); }

/// float -> BF16, rounding to nearest even; NaN stays NaN.
inline std::uint16_t f32_to_bf16(float f) {
  std::uint32_t u = std::bit_cast<std::uint32_t>(f);
  if ((u & 0x7fffffffu) > 0x7f800000u) return static_cast<std::uint16_t>((u >> 16) | 0x40u);
  u += 0x7fffu + ((u >> 16) & 1u);
  return static_cast<std::uint16_t>(u >> 16);
}

/// Rounds a float to the nearest BF16 value and back.
inline float round_to_bf16(float f) { return bf16_to_f32(f32_to_bf16(f)); }

/// F16 -> float (exact, subnormals and infinities included).
float f16_to_f32(std::uint16_t h);
/// float -> F16, rounding to nearest even; overflow gives infinity.
std::uint16_t f32_to_f16(float f);

}  // namespace relnwm::engine
