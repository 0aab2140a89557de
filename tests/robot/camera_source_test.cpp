// Tests for robot/camera_source.cpp, against real MJPG .avi files written here with cv::VideoWriter.
#include "robot/camera_source.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <functional>
#include <iostream>
#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>
#include <thread>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include "engine/core/config.hpp"
#include "engine/core/log.hpp"
#include "tests/test_util.hpp"

namespace relnwm::robot {
namespace {

using Clock = std::chrono::steady_clock;

/// Writes an MJPG .avi of `frames` frames drawn by `paint`, then moves it into place whole, so
/// that a source retrying on `path` never sees half a file.
void write_avi(const std::string& path, int width, int height, double fps, int frames,
               const std::function<void(int, cv::Mat&)>& paint) {
  const auto tmp = std::filesystem::path(path).parent_path() / ("writing-" + std::filesystem::path(path).filename().string());
  cv::VideoWriter writer(tmp.string(), cv::CAP_FFMPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps,
                         cv::Size(width, height));
  ASSERT_TRUE(writer.isOpened()) << "OpenCV cannot write MJPG .avi here";
  for (int i = 0; i < frames; ++i) {
    cv::Mat m(height, width, CV_8UC3);
    paint(i, m);
    writer.write(m);
  }
  writer.release();
  std::filesystem::rename(tmp, path);
}

// Frame i is one colour, RGB (255, 10 + 20 i, 40): red says the channels are RGB, green says which frame.
cv::Scalar frame_colour_bgr(int i) { return {40, 10.0 + 20 * i, 255}; }
void paint_numbered(int i, cv::Mat& m) { m.setTo(frame_colour_bgr(i)); }

const float* pixel(const StampedFrame& f, int x, int y) {
  return &f.image.data[(static_cast<std::size_t>(y) * f.image.width + x) * 3];
}

/// The frame number painted by paint_numbered, read from the centre pixel; -1 when it is not such a frame.
int frame_number(const StampedFrame& f) {
  const float* p = pixel(f, f.image.width / 2, f.image.height / 2);
  if (std::abs(p[0] - 1.0f) > 0.04f || std::abs(p[2] - 40 / 255.0f) > 0.04f) return -1;
  const double i = (p[1] * 255.0 - 10.0) / 20.0;
  return std::abs(i - std::round(i)) < 0.25 ? static_cast<int>(std::round(i)) : -1;
}

/// Polls `done` every millisecond until it holds or `timeout_s` passes.
bool poll(const std::function<bool()>& done, double timeout_s = 10.0) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
  while (!done()) {
    if (Clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return true;
}

std::size_t count(const std::string& text, const std::string& what) {
  std::size_t n = 0;
  for (auto at = text.find(what); at != std::string::npos; at = text.find(what, at + 1)) ++n;
  return n;
}

CameraSourceConfig file_config(const std::string& path) {
  CameraSourceConfig cfg;
  cfg.uri = path;
  cfg.output_size = 0;
  cfg.reconnect_s = 0.05;
  return cfg;
}

TEST(CameraSource, FileFramesArriveAsRgbPacedAndStamped) {
  test::TempDir dir;
  const auto path = dir.file("numbered.avi");
  write_avi(path, 64, 48, 25, 10, paint_numbered);
  const auto epoch = Clock::now();
  CameraSource camera(file_config(path), epoch);
  EXPECT_EQ(camera.latest(), nullptr);
  const double started = seconds_since(epoch);
  camera.start();

  // every frame as it comes: the number it shows and its stamp
  std::vector<std::pair<int, double>> seen;
  std::shared_ptr<const StampedFrame> last;
  ASSERT_TRUE(poll([&] {
    auto f = camera.latest();
    if (f && f != last) {
      last = f;
      seen.emplace_back(frame_number(*f), f->stamp);
    }
    return seen.size() >= 6;
  })) << "frames seen: " << seen.size() << ", error: " << camera.error();
  const double now = seconds_since(epoch);

  ASSERT_EQ(last->image.width, 64);
  ASSERT_EQ(last->image.height, 48);
  ASSERT_EQ(last->image.data.size(), 64u * 48 * 3);
  ASSERT_EQ(last->rgb8.size(), 64u * 48 * 3);
  for (std::size_t i = 0; i < last->rgb8.size(); ++i)
    ASSERT_FLOAT_EQ(last->image.data[i], last->rgb8[i] / 255.0f) << "at " << i;
  for (const auto& [number, stamp] : seen) {
    EXPECT_GE(number, 0) << "not a numbered frame (BGR not converted?)";
    EXPECT_LE(number, 9);
    EXPECT_GE(stamp, started);
    EXPECT_LE(stamp, now);
  }
  // frames advance one by one in order (the poll may miss one) until the file loops
  for (std::size_t i = 1; i < seen.size(); ++i) {
    const int step = (seen[i].first - seen[i - 1].first + 10) % 10;
    EXPECT_TRUE(step >= 1 && step <= 3) << "frame " << seen[i - 1].first << " then " << seen[i].first;
    EXPECT_GT(seen[i].second, seen[i - 1].second);
  }
  // paced at the file's 25 fps, not decoded as fast as possible (10 frames would take ~2 ms)
  const double span = seen.back().second - seen.front().second;
  const int frames = (seen.back().first - seen.front().first + 10) % 10;
  EXPECT_GE(span, 0.5 * frames / 25.0) << "frames " << frames << " in " << span << " s";
  EXPECT_EQ(camera.opens(), 1);
  EXPECT_EQ(camera.error(), "");
}

TEST(CameraSource, CropsTheCentreSquareAndResizes) {
  // 96x64: red | white | black | blue, 16 | 32 | 32 | 16 columns; the centre 64x64 square is white | black
  test::TempDir dir;
  const auto path = dir.file("bands.avi");
  write_avi(path, 96, 64, 25, 3, [](int, cv::Mat& m) {
    m(cv::Rect(0, 0, 16, 64)).setTo(cv::Scalar(0, 0, 255));
    m(cv::Rect(16, 0, 32, 64)).setTo(cv::Scalar(255, 255, 255));
    m(cv::Rect(48, 0, 32, 64)).setTo(cv::Scalar(0, 0, 0));
    m(cv::Rect(80, 0, 16, 64)).setTo(cv::Scalar(255, 0, 0));
  });

  auto cfg = file_config(path);
  cfg.output_size = 32;
  CameraSource cropped(cfg, Clock::now());
  cropped.start();
  ASSERT_TRUE(poll([&] { return cropped.latest() != nullptr; })) << cropped.error();
  const auto f = cropped.latest();
  ASSERT_EQ(f->image.width, 32);
  ASSERT_EQ(f->image.height, 32);
  ASSERT_EQ(f->rgb8.size(), 32u * 32 * 3);
  for (int y : {2, 16, 29}) {
    for (int c = 0; c < 3; ++c) {
      EXPECT_GT(pixel(*f, 1, y)[c], 0.85f) << "left edge, row " << y << ", channel " << c << ": the red band is not cropped away";
      EXPECT_GT(pixel(*f, 12, y)[c], 0.85f) << "row " << y;
      EXPECT_LT(pixel(*f, 19, y)[c], 0.15f) << "row " << y;
      EXPECT_LT(pixel(*f, 30, y)[c], 0.15f) << "right edge, row " << y << ": the blue band is not cropped away";
    }
  }

  CameraSource whole(file_config(path), Clock::now());  // output_size 0: unchanged
  whole.start();
  ASSERT_TRUE(poll([&] { return whole.latest() != nullptr; })) << whole.error();
  const auto g = whole.latest();
  ASSERT_EQ(g->image.width, 96);
  ASSERT_EQ(g->image.height, 64);
  const float* red = pixel(*g, 4, 32);
  const float* blue = pixel(*g, 91, 32);
  EXPECT_GT(red[0], 0.85f);
  EXPECT_LT(red[2], 0.15f);
  EXPECT_LT(blue[0], 0.15f);
  EXPECT_GT(blue[2], 0.85f);
}

TEST(CameraSource, LoopsAFileWithoutReopeningAtTheRequestedRate) {
  test::TempDir dir;
  const auto path = dir.file("short.avi");
  write_avi(path, 32, 32, 25, 6, paint_numbered);
  auto cfg = file_config(path);
  cfg.fps = 100;  // faster than the file's own 25
  CameraSource camera(cfg, Clock::now());
  camera.start();
  int previous = -1, wraps = 0;
  std::shared_ptr<const StampedFrame> last;
  ASSERT_TRUE(poll([&] {
    auto f = camera.latest();
    if (f && f != last) {
      last = f;
      const int n = frame_number(*f);
      if (previous >= 3 && n >= 0 && n <= 1) ++wraps;
      previous = n;
    }
    return wraps >= 2;
  })) << "wraps: " << wraps << ", error: " << camera.error();
  EXPECT_EQ(camera.opens(), 1);
  EXPECT_EQ(camera.error(), "");
}

TEST(CameraSource, FileWithoutLoopEndsAndSaysSo) {
  test::TempDir dir;
  const auto path = dir.file("once.avi");
  write_avi(path, 32, 32, 25, 5, paint_numbered);
  auto cfg = file_config(path);
  cfg.fps = 100;
  cfg.loop = false;
  CameraSource camera(cfg, Clock::now());
  camera.start();
  ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
  EXPECT_EQ(camera.error(), "camera " + path + ": end of file");
  ASSERT_NE(camera.latest(), nullptr);
  EXPECT_EQ(frame_number(*camera.latest()), 4);
  // it stays ended: no reopen after several reconnect periods (an absence, so a fixed wait)
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(camera.opens(), 1);
  EXPECT_EQ(frame_number(*camera.latest()), 4);
  EXPECT_EQ(camera.error(), "camera " + path + ": end of file");
}

TEST(CameraSource, MissingFileIsRetriedUntilItAppearsAndLoggedOnce) {
  test::TempDir dir;
  const auto path = dir.file("later.avi");
  const auto level = log::level();
  log::set_level(log::Level::info);
  testing::internal::CaptureStderr();
  CameraSource camera(file_config(path), Clock::now());
  camera.start();
  ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
  EXPECT_EQ(camera.error(), "camera " + path + ": cannot open (no such file); retrying every 0.05 s");
  EXPECT_EQ(camera.latest(), nullptr);
  EXPECT_EQ(camera.opens(), 0);
  // lets several retries pass (what is tested is that they are not logged one by one)
  std::this_thread::sleep_for(std::chrono::milliseconds(400));
  EXPECT_EQ(camera.opens(), 0);

  write_avi(path, 32, 32, 25, 4, paint_numbered);
  ASSERT_TRUE(poll([&] { return camera.latest() != nullptr; })) << camera.error();
  EXPECT_EQ(camera.error(), "");
  EXPECT_EQ(camera.opens(), 1);
  EXPECT_GE(frame_number(*camera.latest()), 0);
  camera.stop();
  const std::string out = testing::internal::GetCapturedStderr();
  log::set_level(level);
  EXPECT_EQ(count(out, "event=camera_error"), 1u) << out;
  EXPECT_EQ(count(out, "event=camera_opened"), 1u) << out;
  EXPECT_EQ(count(out, "event=camera_recovered"), 1u) << out;
  EXPECT_NE(out.find("no such file"), std::string::npos) << out;
}

TEST(CameraSource, StopReturnsPromptlyDuringARetryWaitAndStartsAgain) {
  test::TempDir dir;
  const auto path = dir.file("absent.avi");
  auto cfg = file_config(path);
  cfg.reconnect_s = 30;
  CameraSource camera(cfg, Clock::now());
  camera.start();
  ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
  EXPECT_NE(camera.error().find("retrying every 30 s"), std::string::npos) << camera.error();
  const auto t0 = Clock::now();
  camera.stop();
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 0.5);

  write_avi(path, 32, 32, 25, 4, paint_numbered);
  camera.start();  // opens at once, not after the 30 s wait
  ASSERT_TRUE(poll([&] { return camera.latest() != nullptr; }, 5.0)) << camera.error();
  EXPECT_EQ(camera.opens(), 1);
}

TEST(CameraSource, MissingDeviceRefusedStreamAndBadPipelineAreNamed) {
  CameraSourceConfig cfg;
  cfg.reconnect_s = 30;
  cfg.uri = "97";  // /dev/video97
  {
    CameraSource camera(cfg, Clock::now());
    camera.start();
    ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
    EXPECT_EQ(camera.error(), "camera 97: cannot open (no such device /dev/video97); retrying every 30 s");
  }
  cfg.uri = "/dev/video97";
  {
    CameraSource camera(cfg, Clock::now());
    camera.start();
    ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
    EXPECT_EQ(camera.error(), "camera /dev/video97: cannot open (no such device /dev/video97); retrying every 30 s");
  }
  cfg.uri = "rtsp://127.0.0.1:1/front";  // nothing listens on port 1: refused at once
  {
    CameraSource camera(cfg, Clock::now());
    camera.start();
    ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
    EXPECT_EQ(camera.error(), "camera rtsp://127.0.0.1:1/front: cannot open (cannot connect or not a video stream); retrying every 30 s");
  }
  cfg.uri = "gst:nosuchelement_relnwm ! appsink";
  {
    CameraSource camera(cfg, Clock::now());
    camera.start();
    ASSERT_TRUE(poll([&] { return !camera.error().empty(); }));
    EXPECT_EQ(camera.error().rfind("camera gst:nosuchelement_relnwm ! appsink: cannot open (", 0), 0u) << camera.error();
    EXPECT_NE(camera.error().find("GStreamer"), std::string::npos) << camera.error();
    EXPECT_EQ(camera.opens(), 0);
  }
}

TEST(CameraSource, GStreamerPipelineDeliversFrames) {
  // videotestsrc and appsink come with gstreamer1.0-plugins-base (docker/install-deps.sh)
  CameraSourceConfig cfg;
  cfg.uri = "gst:videotestsrc pattern=red is-live=true ! video/x-raw,width=80,height=60,framerate=30/1 ! videoconvert ! "
            "video/x-raw,format=BGR ! appsink drop=true max-buffers=1";
  cfg.output_size = 32;
  CameraSource camera(cfg, std::chrono::steady_clock::now());
  camera.start();
  ASSERT_TRUE(poll([&] { return camera.latest() != nullptr; })) << camera.error();
  const auto f = camera.latest();
  EXPECT_EQ(f->image.width, 32);
  EXPECT_EQ(f->image.height, 32);
  const float* p = pixel(*f, 16, 16);  // red, in RGB order
  EXPECT_GT(p[0], 0.9f);
  EXPECT_LT(p[1], 0.1f);
  EXPECT_LT(p[2], 0.1f);
  const double first = f->stamp;
  ASSERT_TRUE(poll([&] { return camera.latest()->stamp > first + 0.1; }));  // live: frames keep coming
  camera.stop();
}

TEST(CameraSource, StopDuringABlockingOpenWaitsAtMostTheIoTimeout) {
  // a TCP port that accepts connections but never answers: the RTSP open waits for a reply
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  ASSERT_EQ(::listen(fd, 4), 0);
  socklen_t len = sizeof addr;
  ASSERT_EQ(::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len), 0);

  CameraSourceConfig cfg;
  cfg.uri = "rtsp://127.0.0.1:" + std::to_string(ntohs(addr.sin_port)) + "/silent";
  cfg.io_timeout_s = 1.0;
  cfg.reconnect_s = 30;
  CameraSource camera(cfg, Clock::now());
  camera.start();
  // the source has connected and now waits inside OpenCV's open for an answer that never comes
  pollfd pfd{fd, POLLIN, 0};
  ASSERT_EQ(::poll(&pfd, 1, 10000), 1) << "the source never connected";
  const int conn = ::accept(fd, nullptr, nullptr);
  ASSERT_GE(conn, 0);
  const auto t0 = Clock::now();
  camera.stop();
  const double stop_s = std::chrono::duration<double>(Clock::now() - t0).count();
  EXPECT_LT(stop_s, 3.0) << "io_timeout_s (1 s) did not bound the blocking open (FFmpeg's own default is 30 s)";
  EXPECT_NE(camera.error().find("cannot open"), std::string::npos) << camera.error();
  std::cout << "stop() during a blocking RTSP open took " << stop_s << " s (io_timeout_s = 1)\n";
  ::close(conn);
  ::close(fd);
}

TEST(CameraSourceConfig, LoadsFromJsonAndRejectsWhatIsWrong) {
  const auto cfg = config::from_json<CameraSourceConfig>(
      config::parse(R"({"uri": "rtsp://cam/1", "width": 640, "height": 480, "fps": 15, "output_size": 0,
                        "reconnect_s": 2, "loop": false, "io_timeout_s": 3})", "test"),
      "camera");
  EXPECT_EQ(cfg.uri, "rtsp://cam/1");
  EXPECT_EQ(cfg.width, 640);
  EXPECT_EQ(cfg.height, 480);
  EXPECT_EQ(cfg.fps, 15);
  EXPECT_EQ(cfg.output_size, 0);
  EXPECT_EQ(cfg.reconnect_s, 2);
  EXPECT_FALSE(cfg.loop);
  EXPECT_EQ(cfg.io_timeout_s, 3);
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<CameraSourceConfig>(config::parse(R"({"url": "0"})", "test"), "camera"),
                              Error, "camera.url: unknown key");
  RELNWM_EXPECT_THROW_MESSAGE(config::from_json<CameraSourceConfig>(config::parse(R"({})", "test"), "camera"), Error,
                              "camera: uri: must name a camera");

  const std::vector<std::pair<std::function<void(CameraSourceConfig&)>, std::string>> bad = {
      {[](auto& c) { c.uri = ""; }, "uri: must name a camera"},
      {[](auto& c) { c.uri = "  "; }, "uri: must name a camera"},
      {[](auto& c) { c.uri = "12345"; }, "uri: device index 12345 is too large"},
      {[](auto& c) { c.uri = "99999999999999999999"; }, "uri: device index 99999999999999999999 is too large"},
      {[](auto& c) { c.uri = "gst:"; }, "uri: 'gst:' needs a pipeline"},
      {[](auto& c) { c.uri = "gst:videotestsrc ! autovideosink"; }, "uri: a GStreamer pipeline must end in appsink"},
      {[](auto& c) { c.uri = "gst:videotestsrc ! appsinkx"; }, "uri: a GStreamer pipeline must end in appsink"},
      {[](auto& c) { c.width = -1; c.height = 480; }, "width, height: must be in 0..16384"},
      {[](auto& c) { c.width = 640; }, "width, height: give both or neither"},
      {[](auto& c) { c.fps = -1; }, "fps: must be in 0..1000"},
      {[](auto& c) { c.output_size = -1; }, "output_size: must be in 0..4096"},
      {[](auto& c) { c.reconnect_s = 0; }, "reconnect_s: must be in 0.01..3600"},
      {[](auto& c) { c.io_timeout_s = 0; }, "io_timeout_s: must be in 0.1..600"},
  };
  for (const auto& [mutate, message] : bad) {
    CameraSourceConfig c;
    c.uri = "0";
    mutate(c);
    RELNWM_EXPECT_THROW_MESSAGE(c.validate(), Error, message);
    RELNWM_EXPECT_THROW_MESSAGE(CameraSource(c, Clock::now()), Error, "camera: " + message);
  }
  for (const std::string uri : {"0", "/dev/v4l/by-id/usb-cam-video-index0", "clip.mp4", "rtsp://10.0.0.2:8554/front",
                                "gst:v4l2src ! videoconvert ! appsink drop=true max-buffers=1"}) {
    CameraSourceConfig c;
    c.uri = uri;
    EXPECT_NO_THROW(c.validate()) << uri;
  }
}

}  // namespace
}  // namespace relnwm::robot
