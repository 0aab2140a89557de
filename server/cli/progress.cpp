#include "server/cli/progress.hpp"

#include <unistd.h>

#include <algorithm>
#include <cstdio>

namespace relnwm::cli {

std::string format_duration(double s) {
  char buf[32];
  const long t = static_cast<long>(s + 0.5);
  if (t >= 3600)
    std::snprintf(buf, sizeof buf, "%ldh%02ldm", t / 3600, t / 60 % 60);
  else if (t >= 60)
    std::snprintf(buf, sizeof buf, "%ldm%02lds", t / 60, t % 60);
  else
    std::snprintf(buf, sizeof buf, "%lds", t);
  return buf;
}

Progress::Progress(std::string label, long total, std::string unit, int bar)
    : label_(std::move(label)), unit_(std::move(unit)), total_(std::max(total, 1L)),
      bar_(bar < 0 ? ::isatty(STDERR_FILENO) != 0 : bar != 0), start_(std::chrono::steady_clock::now()), last_(start_) {}

void Progress::update(long done, const std::string& detail) {
  const auto now = std::chrono::steady_clock::now();
  if (now - last_ < (bar_ ? std::chrono::milliseconds(200) : std::chrono::milliseconds(10000))) return;
  last_ = now;
  draw(done, detail, false);
}

void Progress::finish(const std::string& summary) {
  if (bar_) std::fputc('\n', stderr);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  std::fprintf(stderr, "%s: done in %s: %s\n", label_.c_str(), format_duration(s).c_str(), summary.c_str());
}

void Progress::draw(long done, const std::string& detail, bool) {
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  const double rate = s > 0 ? done / s : 0;
  const std::string eta = rate > 0 ? format_duration((total_ - done) / rate) : "?";
  const double frac = std::clamp(static_cast<double>(done) / total_, 0.0, 1.0);
  if (bar_) {
    constexpr int kWidth = 30;
    const int fill = static_cast<int>(frac * kWidth);
    std::fprintf(stderr, "\r%s [%s%s] %ld/%ld %s %s ETA %s   ", label_.c_str(), std::string(fill, '#').c_str(),
                 std::string(kWidth - fill, '.').c_str(), done, total_, unit_.c_str(), detail.c_str(), eta.c_str());
  } else {
    std::fprintf(stderr, "%s: progress done=%ld total=%ld unit=%s %s elapsed=%s eta=%s\n", label_.c_str(), done, total_,
                 unit_.c_str(), detail.c_str(), format_duration(s).c_str(), eta.c_str());
  }
  std::fflush(stderr);
}

}  // namespace relnwm::cli
