// Image headers without decoding (robot/image_probe.cpp): real files from OpenCV's encoders, a
// decompression bomb's header, and every truncation and non-image refused with a clear error.
#include "robot/image_probe.hpp"

#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "engine/core/error.hpp"

namespace relnwm::robot {
namespace {

std::vector<std::uint8_t> encode(const std::string& ext, std::vector<int> params = {}) {
  cv::Mat img(21, 37, CV_8UC3, cv::Scalar(10, 120, 200));
  std::vector<std::uint8_t> out;
  EXPECT_TRUE(cv::imencode(ext, img, out, params)) << ext;
  return out;
}

TEST(ImageProbe, ReadsTheSizeOfEveryAcceptedFormat) {
  for (const auto& [ext, params, format] :
       {std::tuple{std::string(".jpg"), std::vector<int>{}, "jpeg"}, {".png", {}, "png"},
        {".webp", {cv::IMWRITE_WEBP_QUALITY, 80}, "webp"}, {".webp", {cv::IMWRITE_WEBP_QUALITY, 101}, "webp"}}) {
    const auto bytes = encode(ext, params);
    const auto h = probe_image(bytes, "test" + ext);
    EXPECT_EQ(h.format, format) << ext;
    EXPECT_EQ(h.width, 37) << ext;
    EXPECT_EQ(h.height, 21) << ext;
    EXPECT_TRUE(h.complete) << ext;
    const std::vector<std::uint8_t> cut(bytes.begin(), bytes.end() - 5);
    EXPECT_FALSE(probe_image(cut, "cut" + ext).complete) << ext;
  }
  EXPECT_EQ(probe_image(encode(".png"), "x").mime(), "image/png");
}

TEST(ImageProbe, ABombIsMeasuredNotDecoded) {
  // a PNG signature and an IHDR claiming 20000 x 20000: 33 bytes
  std::vector<std::uint8_t> b = {0x89, 'P', 'N', 'G', 0x0D, 0x0A, 0x1A, 0x0A, 0, 0, 0, 13, 'I', 'H', 'D', 'R',
                                 0, 0, 0x4E, 0x20, 0, 0, 0x4E, 0x20, 8, 2, 0, 0, 0, 0, 0, 0, 0};
  const auto h = probe_image(b, "bomb.png");
  EXPECT_EQ(h.width, 20000);
  EXPECT_EQ(h.height, 20000);
}

TEST(ImageProbe, RefusesTruncationsAndNonImages) {
  // every prefix shorter than the header (PNG: IHDR ends at 24, WebP's first chunk header at 30,
  // JPEG's first frame header comes after its tables); what follows the header is the decoder's
  for (const auto& [ext, header] : {std::pair{std::string(".jpg"), 30}, {".png", 24}, {".webp", 30}}) {
    const auto bytes = encode(ext);
    for (std::size_t n = 0; n < static_cast<std::size_t>(header) && n < bytes.size(); ++n) {
      const std::vector<std::uint8_t> cut(bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(n));
      try {
        (void)probe_image(cut, "cut" + ext);
        ADD_FAILURE() << ext << " cut at " << n << " was accepted";
      } catch (const Error& e) {
        EXPECT_NE(std::string(e.what()).find("cut" + ext), std::string::npos);
      }
    }
  }
  const std::string text = "hello, not an image";
  EXPECT_THROW(probe_image({reinterpret_cast<const std::uint8_t*>(text.data()), text.size()}, "t"), Error);
  try {
    (void)probe_image({}, "empty");
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("no bytes"), std::string::npos);
  }
  // a JPEG whose first segment claims a length of 1
  const std::vector<std::uint8_t> bad = {0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x01, 0, 0, 0, 0};
  EXPECT_THROW(probe_image(bad, "bad.jpg"), Error);
}

}  // namespace
}  // namespace relnwm::robot
