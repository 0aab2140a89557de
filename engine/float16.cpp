#include "engine/float16.hpp"

namespace relnwm::engine {

float f16_to_f32(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t exponent = (h >> 10) & 0x1fu;
  std::uint32_t mantissa = h & 0x3ffu;
  if (exponent == 0x1f) {  // infinity, or NaN with its payload kept in the high mantissa bits
    return std::bit_cast<float>(sign | 0x7f800000u | (mantissa << 13));
  }
  if (exponent == 0) {
    if (mantissa == 0) return std::bit_cast<float>(sign);
    // Every F16 subnormal is a normal float: shift the leading one up to the implicit-bit
    // position, lowering the exponent once per shift.
    std::uint32_t e = 127 - 15 + 1;
    while ((mantissa & 0x400u) == 0) {
      mantissa <<= 1;
      --e;
    }
    return std::bit_cast<float>(sign | (e << 23) | ((mantissa & 0x3ffu) << 13));
  }
  return std::bit_cast<float>(sign | ((exponent + 127 - 15) << 23) | (mantissa << 13));
}

std::uint16_t f32_to_f16(float f) {
  const std::uint32_t u = std::bit_cast<std::uint32_t>(f);
  const auto sign = static_cast<std::uint16_t>((u >> 16) & 0x8000u);
  const std::uint32_t a = u & 0x7fffffffu;
  if (a > 0x7f800000u) {  // NaN: force the quiet bit so that a payload lost in the shift stays NaN
    return static_cast<std::uint16_t>(sign | 0x7e00u | ((a >> 13) & 0x3ffu));
  }
  // 65520 is halfway between the largest F16 (65504, odd mantissa) and 65536, so it and
  // everything above rounds to infinity.
  if (a >= 0x477ff000u) return static_cast<std::uint16_t>(sign | 0x7c00u);
  if (a >= 0x38800000u) {  // F16 normal range, >= 2^-14
    // Rebias the exponent, then round the 13 dropped bits to nearest even; a carry out of the
    // mantissa correctly bumps the exponent.
    const std::uint32_t rebiased = a - ((127u - 15u) << 23);
    const std::uint32_t rounded = rebiased + 0xfffu + ((rebiased >> 13) & 1u);
    return static_cast<std::uint16_t>(sign | (rounded >> 13));
  }
  // F16 subnormal or zero: the result is round(|f| * 2^24). |f| = m * 2^(e - 150), so shift the
  // 24-bit significand m right by 126 - e (>= 14 here).
  const std::uint32_t e = a >> 23;
  const std::uint32_t shift = 126 - e;
  if (shift > 24) return sign;  // below half the smallest subnormal (float subnormals included)
  const std::uint32_t m = (a & 0x7fffffu) | 0x800000u;
  std::uint32_t q = m >> shift;
  const std::uint32_t rest = m & ((1u << shift) - 1);
  const std::uint32_t half = 1u << (shift - 1);
  if (rest > half || (rest == half && (q & 1u) != 0)) ++q;  // q == 0x400 is the smallest normal
  return static_cast<std::uint16_t>(sign | q);
}

}  // namespace relnwm::engine
