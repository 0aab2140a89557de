#include "robot/camera_source.hpp"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <opencv2/videoio/registry.hpp>
#include <sstream>
#include <vector>

#include "engine/core/error.hpp"
#include "engine/core/log.hpp"

namespace relnwm::robot {

namespace {

using Clock = std::chrono::steady_clock;

enum class SourceKind { device_index, device_path, stream, gstreamer, file };

struct Source {
  SourceKind kind = SourceKind::file;
  std::string target;  // the path, URL or pipeline handed to OpenCV
  int index = -1;      // device_index only
};

bool all_digits(const std::string& s) {
  return !s.empty() && std::all_of(s.begin(), s.end(), [](unsigned char c) { return std::isdigit(c); });
}

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return "";
  return s.substr(b, s.find_last_not_of(" \t\r\n") - b + 1);
}

Source classify(const std::string& uri) {
  if (all_digits(uri)) return {SourceKind::device_index, "/dev/video" + uri, uri.size() <= 3 ? std::stoi(uri) : -1};
  if (uri.rfind("gst:", 0) == 0) return {SourceKind::gstreamer, trim(uri.substr(4))};
  if (uri.rfind("/dev/", 0) == 0) return {SourceKind::device_path, uri};
  if (uri.find("://") != std::string::npos) return {SourceKind::stream, uri};
  return {SourceKind::file, uri};
}

std::string seconds_text(double s) {
  std::ostringstream o;
  o << s;
  return o.str();
}

Clock::duration to_duration(double seconds) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

// FFmpeg is asked for by name so that a path is not also tried as a GStreamer URI and an image
// sequence (CAP_ANY does both and logs a warning for each, on every retry). Without FFmpeg in this
// OpenCV build, CAP_ANY is the fallback.
bool open_ffmpeg(cv::VideoCapture& cap, const std::string& target, double timeout_s) {
  if (!cv::videoio_registry::hasBackend(cv::CAP_FFMPEG)) return cap.open(target, cv::CAP_ANY);
  const int ms = std::max(1, static_cast<int>(timeout_s * 1000));
  return cap.open(target, cv::CAP_FFMPEG, {cv::CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv::CAP_PROP_READ_TIMEOUT_MSEC, ms});
}

/// Opens `src`; on failure returns false with the reason in `why`.
bool open_capture(cv::VideoCapture& cap, const Source& src, const CameraSourceConfig& cfg, std::string& why) {
  namespace fs = std::filesystem;
  std::error_code ec;
  try {
    switch (src.kind) {
      case SourceKind::device_index:
      case SourceKind::device_path: {
        // Checked first: an unplugged camera is the common case, and OpenCV would warn on every retry.
        if (!fs::exists(src.target, ec)) {
          why = "no such device " + src.target;
          return false;
        }
        if (!cv::videoio_registry::hasBackend(cv::CAP_V4L2)) {
          why = "this OpenCV has no V4L2 backend";
          return false;
        }
        const bool ok = src.kind == SourceKind::device_index ? cap.open(src.index, cv::CAP_V4L2)
                                                             : cap.open(src.target, cv::CAP_V4L2);
        if (!ok) {
          why = "V4L2 cannot open " + src.target + ": busy, no permission, or not a capture device";
          return false;
        }
        if (cfg.width > 0) {
          cap.set(cv::CAP_PROP_FRAME_WIDTH, cfg.width);
          cap.set(cv::CAP_PROP_FRAME_HEIGHT, cfg.height);
        }
        if (cfg.fps > 0) cap.set(cv::CAP_PROP_FPS, cfg.fps);
        return true;
      }
      case SourceKind::gstreamer:
        if (!cv::videoio_registry::hasBackend(cv::CAP_GSTREAMER)) {
          why = "this OpenCV has no GStreamer backend";
          return false;
        }
        if (!cap.open(src.target, cv::CAP_GSTREAMER)) {
          why = "GStreamer cannot start the pipeline: a missing element or plugin, or its source failed";
          return false;
        }
        return true;
      case SourceKind::stream:
        if (!open_ffmpeg(cap, src.target, cfg.io_timeout_s)) {
          why = "cannot connect or not a video stream";
          return false;
        }
        return true;
      case SourceKind::file:
        if (!fs::exists(src.target, ec)) {
          why = "no such file";
          return false;
        }
        if (fs::is_directory(src.target, ec)) {
          why = "is a directory";
          return false;
        }
        if (!open_ffmpeg(cap, src.target, cfg.io_timeout_s)) {
          why = "not a video OpenCV can decode";
          return false;
        }
        return true;
    }
  } catch (const cv::Exception& e) {
    why = e.msg;
    return false;
  }
  why = "unknown source kind";
  return false;
}

/// The centre square of `raw`, resized to `output_size` (0: the whole frame), as RGB 8-bit and float.
std::shared_ptr<StampedFrame> convert(const cv::Mat& raw, int output_size, double stamp) {
  cv::Mat bgr;
  switch (raw.channels()) {
    case 1: cv::cvtColor(raw, bgr, cv::COLOR_GRAY2BGR); break;
    case 3: bgr = raw; break;
    case 4: cv::cvtColor(raw, bgr, cv::COLOR_BGRA2BGR); break;
    default: throw Error("frame with " + std::to_string(raw.channels()) + " channels");
  }
  if (bgr.depth() == CV_16U) {
    bgr.convertTo(bgr, CV_8U, 1.0 / 257.0);
  } else if (bgr.depth() != CV_8U) {
    throw Error("frame with an unsupported pixel depth");
  }
  cv::Mat out = bgr;
  if (output_size > 0) {
    const int side = std::min(bgr.cols, bgr.rows);
    const cv::Mat square = bgr(cv::Rect((bgr.cols - side) / 2, (bgr.rows - side) / 2, side, side));
    if (side == output_size) {
      out = square;
    } else {
      // area averaging when shrinking (no aliasing), bilinear when enlarging
      cv::resize(square, out, cv::Size(output_size, output_size), 0, 0,
                 side > output_size ? cv::INTER_AREA : cv::INTER_LINEAR);
    }
  }
  cv::Mat rgb;
  cv::cvtColor(out, rgb, cv::COLOR_BGR2RGB);  // a new, continuous matrix
  auto frame = std::make_shared<StampedFrame>();
  frame->stamp = stamp;
  const std::size_t n = static_cast<std::size_t>(rgb.rows) * rgb.cols * 3;
  frame->rgb8.assign(rgb.data, rgb.data + n);
  frame->image.width = rgb.cols;
  frame->image.height = rgb.rows;
  frame->image.data.resize(n);
  constexpr float kScale = 1.0f / 255.0f;
  for (std::size_t i = 0; i < n; ++i) frame->image.data[i] = frame->rgb8[i] * kScale;
  return frame;
}

}  // namespace

void CameraSourceConfig::validate() const {
  if (trim(uri).empty())
    throw Error("uri: must name a camera (\"0\", \"/dev/video0\", a video file, rtsp://..., or gst:<pipeline>)");
  const Source src = classify(uri);
  if (src.kind == SourceKind::device_index && uri.size() > 3) throw Error("uri: device index " + uri + " is too large");
  if (src.kind == SourceKind::gstreamer) {
    if (src.target.empty()) throw Error("uri: 'gst:' needs a pipeline after it");
    const auto bang = src.target.rfind('!');
    const std::string last = trim(bang == std::string::npos ? src.target : src.target.substr(bang + 1));
    if (last.rfind("appsink", 0) != 0 || (last.size() > 7 && !std::isspace(static_cast<unsigned char>(last[7]))))
      throw Error("uri: a GStreamer pipeline must end in appsink (e.g. '... ! videoconvert ! appsink'), found '" + last + "'");
  }
  if (max_pixels < 1) throw Error("max_pixels: must be >= 1");
  if (width < 0 || height < 0 || width > 16384 || height > 16384)
    throw Error("width, height: must be in 0..16384");
  if ((width == 0) != (height == 0)) throw Error("width, height: give both or neither (0: the source's own size)");
  if (!(fps >= 0 && fps <= 1000)) throw Error("fps: must be in 0..1000 (0: the source's own rate)");
  if (output_size < 0 || output_size > 4096) throw Error("output_size: must be in 0..4096 (0: frames unchanged)");
  if (!(reconnect_s >= 0.01 && reconnect_s <= 3600)) throw Error("reconnect_s: must be in 0.01..3600");
  if (!(io_timeout_s >= 0.1 && io_timeout_s <= 600)) throw Error("io_timeout_s: must be in 0.1..600");
}

CameraSource::CameraSource(CameraSourceConfig config, std::chrono::steady_clock::time_point epoch)
    : config_(std::move(config)), epoch_(epoch) {
  try {
    config_.validate();
  } catch (const Error& e) {
    throw e.with_context("camera");
  }
}

CameraSource::~CameraSource() { stop(); }

void CameraSource::start() {
  if (thread_.joinable()) return;
  {
    std::lock_guard lock(mu_);
    stopping_ = false;
  }
  thread_ = std::thread([this] { run(); });
}

void CameraSource::stop() {
  {
    std::lock_guard lock(mu_);
    stopping_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

std::shared_ptr<const StampedFrame> CameraSource::latest() const {
  std::lock_guard lock(mu_);
  return frame_;
}

std::string CameraSource::error() const {
  std::lock_guard lock(mu_);
  return error_;
}

bool CameraSource::wait_until(std::chrono::steady_clock::time_point deadline) {
  std::unique_lock lock(mu_);
  wake_.wait_until(lock, deadline, [this] { return stopping_; });
  return !stopping_;
}

void CameraSource::set_error(const std::string& message) {
  {
    std::lock_guard lock(mu_);
    if (error_ == message) return;  // one line per change, not per retry
    error_ = message;
  }
  log::warn("camera_error").kv("uri", config_.uri).kv("error", message);
}

void CameraSource::publish(std::shared_ptr<const StampedFrame> frame) {
  bool recovered = false;
  {
    std::lock_guard lock(mu_);
    frame_ = std::move(frame);
    recovered = !error_.empty();
    error_.clear();
  }
  if (recovered) log::info("camera_recovered").kv("uri", config_.uri).kv("opens", opens_.load());
}

void CameraSource::run() {
  const Source src = classify(config_.uri);
  const bool is_file = src.kind == SourceKind::file;
  const std::string name = "camera " + config_.uri;
  const std::string retrying = "; retrying every " + seconds_text(config_.reconnect_s) + " s";
  const auto reconnect = to_duration(config_.reconnect_s);
  auto stopping = [this] {
    std::lock_guard lock(mu_);
    return stopping_;
  };
  // A source that opens but fails at once would log an open every reconnect_s: such reopens are
  // logged at debug level, the failure itself once (set_error).
  bool last_open_delivered = true;
  try {
    while (!stopping()) {
      cv::VideoCapture cap;
      std::string why;
      if (!open_capture(cap, src, config_, why)) {
        set_error(name + ": cannot open (" + why + ")" + retrying);
        if (!wait_until(Clock::now() + reconnect)) return;
        continue;
      }
      const int opens = ++opens_;
      const double source_fps = cap.get(cv::CAP_PROP_FPS);
      {
        log::Line line(last_open_delivered ? log::Level::info : log::Level::debug, "camera_opened");
        line.kv("uri", config_.uri).kv("backend", cap.getBackendName()).kv("opens", opens)
            .kv("width", cap.get(cv::CAP_PROP_FRAME_WIDTH)).kv("height", cap.get(cv::CAP_PROP_FRAME_HEIGHT))
            .kv("fps", source_fps);
        if (config_.width > 0 && !is_file) line.kv("requested_width", config_.width).kv("requested_height", config_.height);
      }
      last_open_delivered = false;

      // Files are paced at their own rate (a device or a stream paces itself): one frame per period
      // on a fixed schedule, restarted after a stall rather than caught up in a burst.
      const double file_fps = config_.fps > 0 ? config_.fps : (source_fps > 0 && source_fps <= 1000 ? source_fps : 30.0);
      const auto period = to_duration(1.0 / file_fps);
      auto due = Clock::now();
      long frames_since_rewind = 0;
      std::string failure;
      while (true) {
        if (is_file) {
          if (!wait_until(due)) return;
          due += period;
          if (due < Clock::now() - period) due = Clock::now();
        } else if (stopping()) {
          return;
        }
        bool grabbed = false;
        double stamp = 0;
        cv::Mat raw;
        try {
          grabbed = cap.grab();
          stamp = seconds_since(epoch_);
          if (grabbed && (!cap.retrieve(raw) || raw.empty())) {
            failure = "cannot decode a frame";
            break;
          }
        } catch (const cv::Exception& e) {
          failure = "read failed (" + e.msg + ")";
          break;
        }
        if (!grabbed) {
          if (!is_file) {
            failure = "read failed (the stream ended or the device stopped)";
            break;
          }
          if (frames_since_rewind == 0) {
            failure = "no frame could be decoded";
            break;
          }
          if (!config_.loop) {
            set_error(name + ": end of file");
            std::unique_lock lock(mu_);
            wake_.wait(lock, [this] { return stopping_; });
            return;
          }
          bool rewound = false;
          try {
            rewound = cap.set(cv::CAP_PROP_POS_FRAMES, 0);
          } catch (const cv::Exception&) {
          }
          if (!rewound) {
            failure = "cannot rewind at the end of the file";
            break;
          }
          frames_since_rewind = 0;
          continue;
        }
        if (static_cast<std::int64_t>(raw.cols) * raw.rows > config_.max_pixels) {
          failure = "a frame of " + std::to_string(raw.cols) + "x" + std::to_string(raw.rows) + " exceeds max_pixels (" +
                    std::to_string(config_.max_pixels) + ")";
          break;
        }
        std::shared_ptr<StampedFrame> frame;
        try {
          frame = convert(raw, config_.output_size, stamp);
        } catch (const std::exception& e) {
          failure = std::string("cannot convert a frame (") + e.what() + ")";
          break;
        }
        ++frames_since_rewind;
        last_open_delivered = true;
        publish(std::move(frame));
      }
      cap.release();
      set_error(name + ": " + failure + retrying);
      if (!wait_until(Clock::now() + reconnect)) return;
    }
  } catch (const std::exception& e) {
    // a thread must not end in std::terminate; the navigator sees the error and the frames stop
    set_error(name + ": capture thread ended (" + e.what() + ")");
    log::error("camera_thread_ended").kv("uri", config_.uri).kv("error", e.what());
  }
}

}  // namespace relnwm::robot
