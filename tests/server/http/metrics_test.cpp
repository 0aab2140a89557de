#include "server/http/metrics.hpp"

#include <gtest/gtest.h>

#include <regex>
#include <sstream>

#include "engine/core/error.hpp"

namespace relnwm::server::http {

/// Checks the Prometheus text format line by line; returns the first bad line (empty: all good).
std::string first_bad_prometheus_line(const std::string& text);

namespace {

TEST(Metrics, RendersCountersGaugesAndHistograms) {
  MetricsRegistry r;
  r.counter("req_total", "requests", "code=\"2xx\"").inc(3);
  r.counter("req_total", "requests", "code=\"4xx\"").inc();
  r.gauge("clients", "clients").set(2);
  auto& h = r.histogram("lat_seconds", "latency", {0.1, 1});
  h.observe(0.05);
  h.observe(0.1);  // le is inclusive
  h.observe(5);
  const auto text = r.render();
  EXPECT_NE(text.find("# TYPE req_total counter\n"), std::string::npos);
  EXPECT_NE(text.find("req_total{code=\"2xx\"} 3\n"), std::string::npos);
  EXPECT_NE(text.find("req_total{code=\"4xx\"} 1\n"), std::string::npos);
  EXPECT_NE(text.find("clients 2\n"), std::string::npos);
  EXPECT_NE(text.find("lat_seconds_bucket{le=\"0.1\"} 2\n"), std::string::npos) << text;
  EXPECT_NE(text.find("lat_seconds_bucket{le=\"1\"} 2\n"), std::string::npos);
  EXPECT_NE(text.find("lat_seconds_bucket{le=\"+Inf\"} 3\n"), std::string::npos);
  EXPECT_NE(text.find("lat_seconds_count 3\n"), std::string::npos);
  EXPECT_EQ(first_bad_prometheus_line(text), "");
}

TEST(Metrics, SameSeriesIsTheSameObjectAndTypesCannotClash) {
  MetricsRegistry r;
  auto& a = r.counter("x_total", "x");
  auto& b = r.counter("x_total", "x");
  EXPECT_EQ(&a, &b);
  EXPECT_THROW(r.gauge("x_total", "x"), Error);
  EXPECT_THROW(r.counter("bad name", "x"), Error);
  EXPECT_THROW(r.histogram("h", "h", {1, 0.5}), Error);
}

}  // namespace

std::string first_bad_prometheus_line(const std::string& text) {
  static const std::regex comment(R"(# (HELP [a-zA-Z_:][a-zA-Z0-9_:]* .*|TYPE [a-zA-Z_:][a-zA-Z0-9_:]* (counter|gauge|histogram)))");
  static const std::regex sample(
      R"([a-zA-Z_:][a-zA-Z0-9_:]*(\{[a-zA-Z_][a-zA-Z0-9_]*="[^"]*"(,[a-zA-Z_][a-zA-Z0-9_]*="[^"]*")*\})? ([-+]?[0-9.eE+-]+|\+Inf|-Inf|NaN))");
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line))
    if (!std::regex_match(line, comment) && !std::regex_match(line, sample)) return line.empty() ? "<empty>" : line;
  return "";
}

}  // namespace relnwm::server::http
