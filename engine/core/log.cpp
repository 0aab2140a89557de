#include "engine/core/log.hpp"

#include <atomic>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <mutex>

#include "engine/core/error.hpp"

namespace relnwm::log {
namespace {
std::atomic<Level> g_level{Level::info};
std::mutex g_mutex;

const char* level_name(Level l) {
  switch (l) {
    case Level::debug: return "debug";
    case Level::info: return "info";
    case Level::warn: return "warn";
    case Level::error: return "error";
    case Level::off: return "off";
  }
  return "?";
}
}  // namespace

void set_level(Level level) { g_level.store(level); }
Level level() { return g_level.load(); }

Level parse_level(std::string_view name) {
  for (Level l : {Level::debug, Level::info, Level::warn, Level::error, Level::off})
    if (name == level_name(l)) return l;
  throw Error("unknown log level '" + std::string(name) + "' (expected debug, info, warn, error or off)");
}

void write(Level lvl, std::string_view event, std::string_view fields) {
  if (lvl < level()) return;
  using namespace std::chrono;
  const auto now = system_clock::now();
  const std::time_t t = system_clock::to_time_t(now);
  const int ms = static_cast<int>(duration_cast<milliseconds>(now.time_since_epoch()).count() % 1000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char stamp[32];
  std::strftime(stamp, sizeof stamp, "%Y-%m-%dT%H:%M:%S", &tm);
  std::lock_guard lock(g_mutex);
  std::fprintf(stderr, "ts=%s.%03dZ level=%s event=%.*s%.*s\n", stamp, ms, level_name(lvl),
               static_cast<int>(event.size()), event.data(), static_cast<int>(fields.size()),
               fields.data());
}

Line::~Line() { write(level_, event_, fields_); }

void Line::append(std::string_view key, const std::string& value) {
  fields_ += ' ';
  fields_ += key;
  fields_ += '=';
  const bool quote = value.empty() || value.find_first_of(" \"=\t") != std::string::npos;
  if (!quote) {
    fields_ += value;
    return;
  }
  fields_ += '"';
  for (char c : value) {
    if (c == '"' || c == '\\') fields_ += '\\';
    fields_ += c;
  }
  fields_ += '"';
}

}  // namespace relnwm::log
