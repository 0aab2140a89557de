#include "robot/image_probe.hpp"

#include <algorithm>

#include "engine/core/error.hpp"

namespace relnwm::robot {

namespace {

struct Reader {
  std::span<const std::uint8_t> b;
  const std::string& source;
  void need(std::size_t end, const char* what) const {
    if (end > b.size()) throw Error(source + ": truncated " + what + " header");
  }
  std::uint32_t be16(std::size_t at) const { return (b[at] << 8) | b[at + 1]; }
  std::uint32_t be32(std::size_t at) const { return (be16(at) << 16) | be16(at + 2); }
  std::uint32_t le16(std::size_t at) const { return b[at] | (b[at + 1] << 8); }
  std::uint32_t le24(std::size_t at) const { return le16(at) | (b[at + 2] << 16); }
  std::uint32_t le32(std::size_t at) const { return le16(at) | (le16(at + 2) << 16); }
};

ImageHeader png(const Reader& r) {
  r.need(24, "PNG");
  if (r.b[12] != 'I' || r.b[13] != 'H' || r.b[14] != 'D' || r.b[15] != 'R') throw Error(r.source + ": PNG without IHDR first");
  return {"png", static_cast<int>(std::min<std::uint32_t>(r.be32(16), 1u << 30)),
          static_cast<int>(std::min<std::uint32_t>(r.be32(20), 1u << 30))};
}

ImageHeader jpeg(const Reader& r) {
  std::size_t at = 2;
  while (true) {
    r.need(at + 2, "JPEG");
    if (r.b[at] != 0xFF) throw Error(r.source + ": JPEG marker expected at byte " + std::to_string(at));
    const std::uint8_t marker = r.b[at + 1];
    if (marker == 0xFF) {  // fill byte
      ++at;
      continue;
    }
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {  // no length
      at += 2;
      continue;
    }
    if (marker == 0xD9 || marker == 0xDA) throw Error(r.source + ": JPEG without a frame header before its scan");
    r.need(at + 4, "JPEG");
    const std::size_t len = r.be16(at + 2);
    if (len < 2) throw Error(r.source + ": JPEG segment length " + std::to_string(len) + " at byte " + std::to_string(at));
    const bool sof = marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 && marker != 0xCC;
    if (sof) {
      r.need(at + 9, "JPEG frame");
      return {"jpeg", static_cast<int>(r.be16(at + 7)), static_cast<int>(r.be16(at + 5))};
    }
    at += 2 + len;
  }
}

ImageHeader webp(const Reader& r) {
  r.need(30, "WebP");
  const auto chunk = [&](const char* c) { return r.b[12] == c[0] && r.b[13] == c[1] && r.b[14] == c[2] && r.b[15] == c[3]; };
  if (chunk("VP8 ")) {  // lossy: frame tag (3), start code 9D 01 2A, 14-bit width and height
    if (r.b[23] != 0x9D || r.b[24] != 0x01 || r.b[25] != 0x2A) throw Error(r.source + ": WebP VP8 without its start code");
    return {"webp", static_cast<int>(r.le16(26) & 0x3FFF), static_cast<int>(r.le16(28) & 0x3FFF)};
  }
  if (chunk("VP8L")) {  // lossless: signature 0x2F, then 14-bit width-1 and height-1
    if (r.b[20] != 0x2F) throw Error(r.source + ": WebP VP8L without its signature");
    const std::uint32_t bits = r.le32(21);
    return {"webp", static_cast<int>((bits & 0x3FFF) + 1), static_cast<int>(((bits >> 14) & 0x3FFF) + 1)};
  }
  if (chunk("VP8X")) return {"webp", static_cast<int>(r.le24(24) + 1), static_cast<int>(r.le24(27) + 1)};
  throw Error(r.source + ": WebP with an unknown first chunk");
}

}  // namespace

ImageHeader probe_image(std::span<const std::uint8_t> bytes, const std::string& source) {
  const Reader r{bytes, source};
  if (bytes.empty()) throw Error(source + ": no bytes (an empty body is not an image)");
  ImageHeader h;
  static constexpr std::uint8_t kPng[] = {0x89, 'P', 'N', 'G', 0x0D, 0x0A, 0x1A, 0x0A};
  if (bytes.size() >= 8 && std::equal(kPng, kPng + 8, bytes.begin()))
    h = png(r);
  else if (bytes.size() >= 3 && bytes[0] == 0xFF && bytes[1] == 0xD8 && bytes[2] == 0xFF)
    h = jpeg(r);
  else if (bytes.size() >= 12 && std::equal(bytes.begin(), bytes.begin() + 4, "RIFF") &&
           std::equal(bytes.begin() + 8, bytes.begin() + 12, "WEBP"))
    h = webp(r);
  else
    throw Error(source + ": not a JPEG, PNG or WebP image");
  const std::size_t n = bytes.size();
  if (h.format == "jpeg") {
    std::size_t end = n;
    while (end > 2 && bytes[end - 1] == 0) --end;  // some writers pad after EOI
    h.complete = end >= 4 && bytes[end - 2] == 0xFF && bytes[end - 1] == 0xD9;
  } else if (h.format == "png") {
    static constexpr std::uint8_t kIend[] = {0, 0, 0, 0, 'I', 'E', 'N', 'D', 0xAE, 0x42, 0x60, 0x82};
    h.complete = n >= 12 && std::equal(kIend, kIend + 12, bytes.end() - 12);
  } else {
    h.complete = static_cast<std::size_t>(r.le32(4)) + 8 <= n;
  }
  if (h.width <= 0 || h.height <= 0)
    throw Error(source + ": " + h.format + " header gives a size of " + std::to_string(h.width) + "x" + std::to_string(h.height));
  return h;
}

}  // namespace relnwm::robot
