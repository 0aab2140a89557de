// Tests for robot/image_io.cpp
#include "robot/image_io.hpp"

#include <gtest/gtest.h>

#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "tests/test_util.hpp"

namespace relnwm::robot {
namespace {

const std::string kRoom = std::string(RELNWM_TEST_DATA_DIR) + "/room.png";

std::vector<std::uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

TEST(ImageIo, DecodesPngAsRgbInUnitRange) {
  const auto img = load_image(kRoom);
  ASSERT_EQ(img.width, 640);
  ASSERT_EQ(img.height, 480);
  ASSERT_EQ(img.data.size(), 640u * 480 * 3);
  // the left wall is blue-grey (0.55, 0.66, 0.74): red < green < blue, so channels are RGB, not BGR
  const float* px = &img.data[(240 * 640 + 20) * 3];
  EXPECT_NEAR(px[0], 0.55f, 0.02f);
  EXPECT_NEAR(px[1], 0.66f, 0.02f);
  EXPECT_NEAR(px[2], 0.74f, 0.02f);
  for (float v : img.data) ASSERT_TRUE(v >= 0.0f && v <= 1.0f);
}

TEST(ImageIo, JpegRoundTrip) {
  const auto img = load_image(kRoom);
  const auto jpg = encode_jpeg(img, 95);
  ASSERT_GT(jpg.size(), 100u);
  EXPECT_EQ(jpg[0], 0xFF);
  EXPECT_EQ(jpg[1], 0xD8);
  const auto back = decode_image(jpg, "mem.jpg");
  EXPECT_EQ(back.width, 640);
  double mean_err = 0;  // JPEG's chroma subsampling blurs sharp colour edges, so compare on average
  for (std::size_t i = 0; i < img.data.size(); ++i) mean_err += std::abs(img.data[i] - back.data[i]);
  EXPECT_LT(mean_err / img.data.size(), 0.01);
}

TEST(ImageIo, StreamJpegsCarryAReadableCommentAndShrink) {
  const auto img = load_image(kRoom);
  const auto rgb = to_rgb8(img);
  const auto plain = encode_jpeg_rgb8(img.width, img.height, rgb, 80);
  EXPECT_EQ(jpeg_comment(plain), "");
  const std::string meta = R"({"seq":7,"t":12.5,"quality":30})";
  const auto small = encode_jpeg_rgb8(img.width, img.height, rgb, 30, 320, meta);
  EXPECT_EQ(jpeg_comment(small), meta);
  EXPECT_LT(small.size(), plain.size() / 2);
  const auto back = decode_image(small, "small.jpg");  // a decoder skips the comment
  EXPECT_EQ(back.width, 320);
  EXPECT_EQ(back.height, 240);
  cv::Mat m = cv::imdecode(cv::Mat(1, static_cast<int>(small.size()), CV_8U, const_cast<std::uint8_t*>(small.data())), cv::IMREAD_COLOR);
  EXPECT_EQ(m.cols, 320);
  // the comment follows the JFIF header, which stays first
  ASSERT_GT(small.size(), 12u);
  EXPECT_EQ(small[2], 0xFF);
  EXPECT_EQ(small[3], 0xE0);
  EXPECT_EQ(jpeg_comment(std::span(small).first(30)), "") << "a cut segment is no comment";
  EXPECT_EQ(jpeg_comment(std::vector<std::uint8_t>{1, 2, 3, 4, 5}), "");
}

TEST(ImageIo, GreyAndAlphaBecomeRgb) {
  cv::Mat grey(8, 8, CV_8UC1, cv::Scalar(128)), bgra(8, 8, CV_8UC4, cv::Scalar(255, 0, 0, 10));
  std::vector<std::uint8_t> a, b;
  cv::imencode(".png", grey, a);
  cv::imencode(".png", bgra, b);
  const auto g = decode_image(a, "grey.png");
  EXPECT_NEAR(g.data[0], 128 / 255.0f, 1e-6);
  EXPECT_EQ(g.data[0], g.data[2]);
  const auto c = decode_image(b, "bgra.png");  // pure blue, alpha dropped as PIL's convert("RGB")
  EXPECT_EQ(c.data[0], 0.0f);
  EXPECT_EQ(c.data[2], 1.0f);
  cv::Mat deep(4, 4, CV_16UC3, cv::Scalar(65535, 0, 0));
  std::vector<std::uint8_t> d;
  cv::imencode(".png", deep, d);
  EXPECT_EQ(decode_image(d, "deep.png").data[2], 1.0f);
}

TEST(ImageIo, BadBytesAreClearErrors) {
  auto bytes = read_bytes(kRoom);
  bytes.resize(bytes.size() / 3);
  RELNWM_EXPECT_THROW_MESSAGE(decode_image(bytes, "cut.png"), Error, "cut.png");
  const std::vector<std::uint8_t> text = {'h', 'e', 'l', 'l', 'o'};
  RELNWM_EXPECT_THROW_MESSAGE(decode_image(text, "hello.txt"), Error, "hello.txt: not a decodable image");
  RELNWM_EXPECT_THROW_MESSAGE(decode_image({}, "empty"), Error, "empty: empty image");
  RELNWM_EXPECT_THROW_MESSAGE(load_image("/nonexistent/x.png"), Error, "/nonexistent/x.png: cannot open");
}

TEST(ImageIo, PngWritesRgbLosslessly) {
  test::TempDir dir;
  std::vector<std::uint8_t> rgb(3 * 2 * 3);
  for (std::size_t i = 0; i < rgb.size(); ++i) rgb[i] = static_cast<std::uint8_t>(i * 13);
  write_png(dir.file("x.png"), 3, 2, rgb);
  const auto back = load_image(dir.file("x.png"));
  ASSERT_EQ(back.width, 3);
  ASSERT_EQ(back.height, 2);
  for (std::size_t i = 0; i < rgb.size(); ++i) EXPECT_NEAR(back.data[i] * 255.0f, rgb[i], 1e-3) << i;
  RELNWM_EXPECT_THROW_MESSAGE(write_png(dir.file("bad.png"), 4, 2, rgb), Error, "bad.png: write_png: malformed");
  RELNWM_EXPECT_THROW_MESSAGE(write_png("/nonexistent/x.png", 3, 2, rgb), Error, "/nonexistent/x.png");
}

}  // namespace
}  // namespace relnwm::robot
