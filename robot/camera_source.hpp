// A camera through OpenCV's video I/O (runtime mode `g1`, ARCHITECTURE.md): a V4L2 device, a video
// file, an RTSP/HTTP stream or a GStreamer pipeline. One thread owns the capture, reopens it after
// any failure, and publishes each frame, centre-cropped and resized for the encoder, as the latest
// value (newest wins, nothing queues). OpenCV stays inside camera_source.cpp.
//
//   CameraSourceConfig cfg;                  // from JSON: config::from_json<CameraSourceConfig>(j, "camera")
//   cfg.uri = "/dev/video0";
//   CameraSource camera(cfg, epoch);         // epoch: the link's clock (robot/frame.hpp)
//   camera.start();
//   if (auto f = camera.latest()) ...;       // null until the first frame
//   if (!camera.error().empty()) ...;        // "camera /dev/video0: cannot open (no such device /dev/video0); retrying every 1 s"
//
// Which backend opens what:
//   "0", "1", ...           V4L2 device by index (/dev/video<N>)
//   "/dev/…"                V4L2 device by path (/dev/video0, or a stable /dev/v4l/by-id/… link)
//   "rtsp://…", "http://…"  FFmpeg (any "scheme://"); a live stream, read as fast as it comes
//   "gst:<pipeline>"        GStreamer; the pipeline must end in `appsink` (BGR, e.g. `… ! videoconvert ! appsink`)
//   anything else           a video file, FFmpeg; paced at its own frame rate, looped at its end
//
// Blocking: stop() wakes a reconnect wait or a file's pacing wait at once, but cannot interrupt an
// OpenCV call in progress. For FFmpeg sources (files, rtsp://, http://) opens and reads time out after
// `io_timeout_s`, which bounds how long stop() can take. A V4L2 open returns at once; a read from a
// stalled V4L2 device waits up to OpenCV's select timeout (10 s; the environment variable
// OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT=<s> shortens it). A GStreamer pipeline must bound its own waits
// (rtspsrc `timeout`/`tcp-timeout`, …).
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "robot/frame.hpp"

namespace relnwm::robot {

struct CameraSourceConfig {
  std::string uri;
  int width = 0;
  int height = 0;
  double fps = 0;
  int output_size = 224;
  double reconnect_s = 1.0;
  bool loop = true;
  double io_timeout_s = 5.0;
  std::int64_t max_pixels = 16'777'216;  // a larger decoded frame is dropped (a source that misbehaves)

  template <class V>
  void visit(V& v) {
    v("uri", uri, "\"0\" or \"/dev/video0\" (V4L2), a video file, rtsp:// or http:// (FFmpeg), or \"gst:<pipeline ending in appsink>\"");
    v("width", width, "requested capture width of a V4L2 device (pixels; 0: the device's own; with height)");
    v("height", height, "requested capture height of a V4L2 device (pixels; 0: the device's own; with width)");
    v("fps", fps, "requested rate of a V4L2 device; a file's playback rate (0: the device's or the file's own)");
    v("output_size", output_size, "frames are centre-cropped to a square and resized to this side (the encoder's input; 0: unchanged)");
    v("reconnect_s", reconnect_s, "after a failure (cannot open, read fails, end of a stream) wait this long, then reopen (s)");
    v("loop", loop, "a video file starts again at its end (false: it stays ended and error() says so)");
    v("io_timeout_s", io_timeout_s, "longest an FFmpeg open or read may block (files, rtsp://, http://; s)");
    v("max_pixels", max_pixels, "a decoded frame of more pixels (width x height) is dropped and the source reopened");
  }
  /// Throws relnwm::Error naming the field that is wrong.
  void validate() const;
};

/// The newest camera frame, kept fresh by a thread of its own that reconnects after failures.
/// latest(), error() and opens() may be called from any thread and never wait for the capture;
/// start() and stop() belong to the owner (one thread).
class CameraSource {
 public:
  /// Throws relnwm::Error when the config is invalid. Nothing is opened before start().
  CameraSource(CameraSourceConfig config, std::chrono::steady_clock::time_point epoch);
  ~CameraSource();  // stops
  CameraSource(const CameraSource&) = delete;
  CameraSource& operator=(const CameraSource&) = delete;

  /// Starts the capture thread (no-op while running). A stopped source may be started again.
  void start();
  /// Stops and joins the capture thread; see "Blocking" above for how long that can take.
  void stop();

  /// The newest frame: RGB, output_size² (or the source's size), stamped with seconds_since(epoch)
  /// at the moment it was grabbed. Null until the first frame.
  std::shared_ptr<const StampedFrame> latest() const;
  /// "" while frames flow (and before the first failure); otherwise what failed and where, e.g.
  /// "camera clip.avi: end of file" or "camera rtsp://cam/1: read failed; retrying every 1 s".
  std::string error() const;
  /// Successful opens so far (1 + reconnects); a looping file's rewind is not a reopen.
  int opens() const { return opens_.load(); }
  const CameraSourceConfig& config() const { return config_; }

 private:
  void run();
  /// Waits until `deadline` or stop(); returns false when stopping.
  bool wait_until(std::chrono::steady_clock::time_point deadline);
  void set_error(const std::string& message);
  void publish(std::shared_ptr<const StampedFrame> frame);

  CameraSourceConfig config_;
  std::chrono::steady_clock::time_point epoch_;
  std::thread thread_;
  std::atomic<int> opens_{0};
  mutable std::mutex mu_;  // guards the four below
  std::condition_variable wake_;
  bool stopping_ = false;
  std::shared_ptr<const StampedFrame> frame_;
  std::string error_;
};

}  // namespace relnwm::robot
