#include "robot/image_io.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "engine/core/error.hpp"

namespace relnwm::robot {

namespace {

RgbImage to_rgb(const cv::Mat& m, const std::string& source) {
  cv::Mat rgb;
  switch (m.channels()) {
    case 1: cv::cvtColor(m, rgb, cv::COLOR_GRAY2RGB); break;
    case 3: cv::cvtColor(m, rgb, cv::COLOR_BGR2RGB); break;
    case 4: cv::cvtColor(m, rgb, cv::COLOR_BGRA2RGB); break;
    default: throw Error(source + ": unsupported image with " + std::to_string(m.channels()) + " channels");
  }
  double scale = 0;
  switch (rgb.depth()) {
    case CV_8U: scale = 1.0 / 255.0; break;
    case CV_16U: scale = 1.0 / 65535.0; break;
    case CV_32F: scale = 1.0; break;
    default: throw Error(source + ": unsupported pixel depth");
  }
  cv::Mat f;
  rgb.convertTo(f, CV_32FC3, scale);
  RgbImage out;
  out.width = f.cols;
  out.height = f.rows;
  out.data.resize(static_cast<std::size_t>(f.rows) * f.cols * 3);
  for (int y = 0; y < f.rows; ++y) {
    const float* row = f.ptr<float>(y);
    std::copy(row, row + f.cols * 3, out.data.begin() + static_cast<std::ptrdiff_t>(y) * f.cols * 3);
  }
  return out;
}

}  // namespace

RgbImage decode_image(std::span<const std::uint8_t> bytes, const std::string& source) {
  if (bytes.empty()) throw Error(source + ": empty image");
  const cv::Mat buf(1, static_cast<int>(bytes.size()), CV_8U, const_cast<std::uint8_t*>(bytes.data()));
  cv::Mat m;
  try {
    m = cv::imdecode(buf, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    throw Error(source + ": cannot decode image: " + e.msg);
  }
  if (m.empty()) throw Error(source + ": not a decodable image (truncated, or not JPEG/PNG/WebP/BMP/TIFF)");
  return to_rgb(m, source);
}

RgbImage load_image(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open");
  std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  return decode_image(bytes, path);
}

std::vector<std::uint8_t> encode_jpeg(const RgbImage& image, int quality) {
  if (image.width < 1 || image.height < 1 ||
      image.data.size() != static_cast<std::size_t>(image.width) * image.height * 3)
    throw Error("encode_jpeg: malformed image");
  cv::Mat f(image.height, image.width, CV_32FC3, const_cast<float*>(image.data.data()));
  cv::Mat u8, bgr;
  f.convertTo(u8, CV_8UC3, 255.0);
  cv::cvtColor(u8, bgr, cv::COLOR_RGB2BGR);
  std::vector<std::uint8_t> out;
  if (!cv::imencode(".jpg", bgr, out, {cv::IMWRITE_JPEG_QUALITY, quality})) throw Error("encode_jpeg: encoder failed");
  return out;
}

std::vector<std::uint8_t> encode_jpeg_rgb8(int width, int height, std::span<const std::uint8_t> rgb, int quality, int max_side,
                                           std::string_view comment) {
  if (width < 1 || height < 1 || rgb.size() != static_cast<std::size_t>(width) * height * 3)
    throw Error("encode_jpeg_rgb8: " + std::to_string(rgb.size()) + " bytes are not a " + std::to_string(width) + "x" +
                std::to_string(height) + " RGB image");
  if (comment.size() > 65533) throw Error("encode_jpeg_rgb8: a comment of " + std::to_string(comment.size()) + " bytes (at most 65533)");
  const cv::Mat u8(height, width, CV_8UC3, const_cast<std::uint8_t*>(rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(u8, bgr, cv::COLOR_RGB2BGR);
  if (max_side > 0 && std::max(width, height) > max_side) {
    const double scale = static_cast<double>(max_side) / std::max(width, height);
    cv::Mat small;
    cv::resize(bgr, small, cv::Size(std::max(1, static_cast<int>(width * scale + 0.5)), std::max(1, static_cast<int>(height * scale + 0.5))),
               0, 0, cv::INTER_AREA);
    bgr = small;
  }
  std::vector<std::uint8_t> out;
  if (!cv::imencode(".jpg", bgr, out, {cv::IMWRITE_JPEG_QUALITY, quality})) throw Error("encode_jpeg_rgb8: encoder failed");
  if (comment.empty()) return out;
  // after SOI and, where there is one, the JFIF APP0 segment (JFIF wants it first)
  std::size_t at = 2;
  if (out.size() > 6 && out[2] == 0xFF && out[3] == 0xE0) at = 4 + (static_cast<std::size_t>(out[4]) << 8 | out[5]);
  const std::size_t len = comment.size() + 2;
  std::vector<std::uint8_t> com = {0xFF, 0xFE, static_cast<std::uint8_t>(len >> 8), static_cast<std::uint8_t>(len & 0xFF)};
  com.insert(com.end(), comment.begin(), comment.end());
  out.insert(out.begin() + static_cast<std::ptrdiff_t>(at), com.begin(), com.end());
  return out;
}

std::string jpeg_comment(std::span<const std::uint8_t> j) {
  if (j.size() < 4 || j[0] != 0xFF || j[1] != 0xD8) return {};
  std::size_t i = 2;
  while (i + 4 <= j.size() && j[i] == 0xFF) {
    const std::uint8_t marker = j[i + 1];
    const std::size_t len = static_cast<std::size_t>(j[i + 2]) << 8 | j[i + 3];
    if (marker == 0xDA || len < 2 || i + 2 + len > j.size()) return {};  // the image data, or a cut segment
    if (marker == 0xFE) return {reinterpret_cast<const char*>(j.data() + i + 4), len - 2};
    i += 2 + len;
  }
  return {};
}

RgbImage shrink_to(const RgbImage& image, int max_side) {
  if (image.width < 1 || image.height < 1 || max_side < 1 ||
      image.data.size() != static_cast<std::size_t>(image.width) * image.height * 3)
    throw Error("shrink_to: malformed image or size");
  if (std::max(image.width, image.height) <= max_side) return image;
  const double scale = static_cast<double>(max_side) / std::max(image.width, image.height);
  const cv::Mat f(image.height, image.width, CV_32FC3, const_cast<float*>(image.data.data()));
  cv::Mat small;
  cv::resize(f, small, cv::Size(std::max(1, static_cast<int>(image.width * scale + 0.5)),
                                std::max(1, static_cast<int>(image.height * scale + 0.5))),
             0, 0, cv::INTER_AREA);
  RgbImage out{small.cols, small.rows, std::vector<float>(static_cast<std::size_t>(small.cols) * small.rows * 3)};
  std::memcpy(out.data.data(), small.ptr<float>(), out.data.size() * sizeof(float));
  return out;
}

std::vector<std::uint8_t> thumbnail_jpeg(const RgbImage& image, int max_side, int quality) {
  if (max_side < 1) throw Error("thumbnail_jpeg: malformed image or size");
  return encode_jpeg(shrink_to(image, max_side), quality);
}

void write_png(const std::string& path, int width, int height, std::span<const std::uint8_t> rgb) {
  if (width < 1 || height < 1 || rgb.size() != static_cast<std::size_t>(width) * height * 3)
    throw Error(path + ": write_png: malformed image");
  const cv::Mat m(height, width, CV_8UC3, const_cast<std::uint8_t*>(rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(m, bgr, cv::COLOR_RGB2BGR);
  bool ok = false;
  try {
    ok = cv::imwrite(path, bgr);
  } catch (const cv::Exception& e) {
    throw Error(path + ": cannot write PNG: " + e.msg);
  }
  if (!ok) throw Error(path + ": cannot write PNG");
}

std::vector<std::uint8_t> to_rgb8(const RgbImage& image) {
  std::vector<std::uint8_t> out(image.data.size());
  for (std::size_t i = 0; i < out.size(); ++i)
    out[i] = static_cast<std::uint8_t>(std::lround(std::clamp(image.data[i], 0.0f, 1.0f) * 255.0f));
  return out;
}

}  // namespace relnwm::robot
