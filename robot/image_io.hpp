// Image decoding at the boundary: files or bytes (JPEG, PNG, WebP, BMP, ...) -> RGB floats in [0, 1]
// for the engine. OpenCV stays inside image_io.cpp.
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace relnwm::robot {

/// An RGB image, interleaved [height, width, 3], values in [0, 1].
struct RgbImage {
  int width = 0;
  int height = 0;
  std::vector<float> data;
};

/// Decodes an image file. Grey images are expanded to RGB, alpha is dropped (as PIL's
/// convert("RGB")), 16-bit images are scaled by 1/65535. Throws relnwm::Error naming the file.
RgbImage load_image(const std::string& path);

/// Decodes encoded bytes; `source` names them in errors.
RgbImage decode_image(std::span<const std::uint8_t> bytes, const std::string& source);

/// Encodes 8-bit RGB as JPEG (quality 1..100).
std::vector<std::uint8_t> encode_jpeg(const RgbImage& image, int quality = 90);
/// The image as 8-bit RGB (each value clamped to [0, 1], rounded): what the JPEG streams encode.
std::vector<std::uint8_t> to_rgb8(const RgbImage& image);
/// Encodes 8-bit RGB (interleaved, top row first) as JPEG: the camera streams, without a float copy.
/// With `max_side`, shrunk first (area filter) so that its longer side is at most that; with a
/// `comment`, it is written as a COM segment (after the JFIF header; every decoder skips it).
std::vector<std::uint8_t> encode_jpeg_rgb8(int width, int height, std::span<const std::uint8_t> rgb, int quality = 80,
                                           int max_side = 0, std::string_view comment = {});
/// The first COM segment of a JPEG ("" when there is none before the image data, or it is not a JPEG).
std::string jpeg_comment(std::span<const std::uint8_t> jpeg);
/// `image` with its longer side at most max_side (area-averaged; the same image when it is smaller).
RgbImage shrink_to(const RgbImage& image, int max_side);
/// The image shrunk (area filter) so that its longer side is at most `max_side`, as JPEG; never enlarged.
std::vector<std::uint8_t> thumbnail_jpeg(const RgbImage& image, int max_side, int quality = 85);

/// Writes 8-bit RGB (interleaved, top row first) as a PNG file. Throws relnwm::Error naming it.
void write_png(const std::string& path, int width, int height, std::span<const std::uint8_t> rgb);

}  // namespace relnwm::robot
