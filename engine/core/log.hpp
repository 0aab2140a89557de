// A small logger: one line per event on stderr, `level=info event=... key=value ...`, so that
// humans can read it and scripts can parse it. Thread-safe; the level is process-wide.
#pragma once

#include <sstream>
#include <string>
#include <string_view>

namespace relnwm::log {

enum class Level { debug = 0, info = 1, warn = 2, error = 3, off = 4 };

void set_level(Level level);
Level level();
/// Parses "debug" | "info" | "warn" | "error" | "off"; throws relnwm::Error otherwise.
Level parse_level(std::string_view name);

/// Writes one finished line. Values containing spaces or quotes are quoted.
void write(Level level, std::string_view event, std::string_view fields);

/// Builds the key=value fields of one line: `log::info("model_loaded").kv("tensors", 211);`
class Line {
 public:
  Line(Level level, std::string_view event) : level_(level), event_(event) {}
  Line(const Line&) = delete;
  Line& operator=(const Line&) = delete;
  ~Line();

  template <class T>
  Line& kv(std::string_view key, const T& value) {
    if (level_ < level()) return *this;
    std::ostringstream s;
    s << value;
    append(key, s.str());
    return *this;
  }

 private:
  void append(std::string_view key, const std::string& value);
  Level level_;
  std::string event_;
  std::string fields_;
};

inline Line debug(std::string_view event) { return {Level::debug, event}; }
inline Line info(std::string_view event) { return {Level::info, event}; }
inline Line warn(std::string_view event) { return {Level::warn, event}; }
inline Line error(std::string_view event) { return {Level::error, event}; }

}  // namespace relnwm::log
