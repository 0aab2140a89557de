// An image's format and size from its header bytes alone, before anything is decoded: uploads are
// checked against a pixel limit first, so a small file that claims 20000 x 20000 pixels (a
// decompression bomb) is refused without allocating for it. JPEG, PNG and WebP (the formats the
// HTTP API accepts).
//
//   const ImageHeader h = probe_image(bytes, "upload");   // throws relnwm::Error: not an image / truncated
//   if (std::int64_t(h.width) * h.height > max_pixels) ... 413/400
#pragma once

#include <cstdint>
#include <span>
#include <string>

namespace relnwm::robot {

struct ImageHeader {
  std::string format;  // "jpeg", "png", "webp"
  int width = 0;
  int height = 0;
  bool complete = false;  // the file ends as the format ends (JPEG EOI, PNG IEND, WebP's RIFF size):
                          // decoders fill a truncated image with grey instead of failing
  std::string mime() const { return "image/" + format; }
};

/// Reads the header of a JPEG (up to its first SOF marker), PNG (IHDR) or WebP (VP8, VP8L, VP8X).
/// Throws relnwm::Error naming `source` for anything else, a truncated header or a zero size.
ImageHeader probe_image(std::span<const std::uint8_t> bytes, const std::string& source);

}  // namespace relnwm::robot
