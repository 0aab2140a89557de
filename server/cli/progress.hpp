// Progress of a long command on stderr: a redrawn bar with rate and ETA on a terminal, a plain
// key=value log line every 10 s (and at the end) otherwise, so that logs of CI and background
// runs stay readable.
//
//   Progress p("dataset encode", trajectories.size(), "trajectories");
//   p.update(done, "frames=1234");   // cheap; draws at most a few times per second
//   p.finish("wrote 40 trajectories");
#pragma once

#include <chrono>
#include <string>

namespace relnwm::cli {

class Progress {
 public:
  /// `bar`: draw a bar (default: when stderr is a terminal).
  Progress(std::string label, long total, std::string unit, int bar = -1);
  void update(long done, const std::string& detail = "");
  void finish(const std::string& summary);

 private:
  void draw(long done, const std::string& detail, bool final);
  std::string label_, unit_;
  long total_;
  bool bar_;
  std::chrono::steady_clock::time_point start_, last_;
};

/// "1m05s", "42s", "2h03m".
std::string format_duration(double seconds);

}  // namespace relnwm::cli
