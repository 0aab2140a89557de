#include "server/http/config.hpp"

#include <gtest/gtest.h>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"

namespace relnwm::server::http {
namespace {

TEST(HttpConfig, DefaultsAreSafe) {
  const auto c = config::from_json<HttpConfig>(config::Json::object(), "http");
  EXPECT_EQ(c.bind_address, "127.0.0.1");
  EXPECT_EQ(c.threads, 2);
  EXPECT_EQ(c.body_limit, 10u * 1024 * 1024);
  EXPECT_FALSE(c.open_read_routes);
}

TEST(HttpConfig, LoadsAndRejectsUnknownKeys) {
  const auto c = config::from_json<HttpConfig>(
      config::Json{{"port", 0}, {"threads", 4}, {"allowed_origins", {"http://a"}}}, "http");
  EXPECT_EQ(c.port, 0);
  EXPECT_EQ(c.threads, 4);
  ASSERT_EQ(c.allowed_origins.size(), 1u);
  try {
    config::from_json<HttpConfig>(config::Json{{"prot", 1}}, "http");
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("http.prot: unknown key"), std::string::npos) << e.what();
  }
  EXPECT_THROW(config::from_json<HttpConfig>(config::Json{{"threads", 0}}, "http"), Error);
  EXPECT_THROW(config::from_json<HttpConfig>(config::Json{{"port", 70000}}, "http"), Error);
  EXPECT_THROW(config::from_json<HttpConfig>(config::Json{{"auth_delay_max_s", 0.01}}, "http"), Error);
}

TEST(HttpConfig, RoundTrips) {
  HttpConfig c;
  c.token = "t";
  c.static_dir = "web";
  const auto back = config::from_json<HttpConfig>(config::to_json(c), "http");
  EXPECT_EQ(back.token, "t");
  EXPECT_EQ(back.static_dir, "web");
}

}  // namespace
}  // namespace relnwm::server::http
