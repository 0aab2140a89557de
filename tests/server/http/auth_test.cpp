#include "server/http/auth.hpp"

#include <gtest/gtest.h>

namespace relnwm::server::http {
namespace {

using namespace std::chrono_literals;

TEST(ConstantTimeEqual, EqualityOnly) {
  EXPECT_TRUE(constant_time_equal("secret", "secret"));
  EXPECT_FALSE(constant_time_equal("secreT", "secret"));
  EXPECT_FALSE(constant_time_equal("Secret", "secret"));
  EXPECT_FALSE(constant_time_equal("secre", "secret"));      // a prefix
  EXPECT_FALSE(constant_time_equal("secret1", "secret"));    // longer
  EXPECT_FALSE(constant_time_equal("", "secret"));
  EXPECT_FALSE(constant_time_equal("", ""));                 // an empty token matches nothing
  EXPECT_FALSE(constant_time_equal("x", ""));
  EXPECT_FALSE(constant_time_equal(std::string("sec\0ret", 7), "secret"));
  const std::string nul("a\0b", 3);
  EXPECT_TRUE(constant_time_equal(nul, nul));
}

TEST(BearerToken, ParsesTheScheme) {
  EXPECT_EQ(bearer_token("Bearer abc").value(), "abc");
  EXPECT_EQ(bearer_token("bearer  abc ").value(), "abc");
  EXPECT_FALSE(bearer_token("Basic abc"));
  EXPECT_FALSE(bearer_token("Bearer"));
  EXPECT_FALSE(bearer_token("Bearer "));
  EXPECT_FALSE(bearer_token("Bearerabc"));
}

TEST(CookieValue, FindsTheNamedCookie) {
  EXPECT_EQ(cookie_value("a=1; relnwm_token=xyz; b=2", "relnwm_token").value(), "xyz");
  EXPECT_EQ(cookie_value("relnwm_token=\"q\"", "relnwm_token").value(), "q");
  EXPECT_FALSE(cookie_value("a=1; xrelnwm_token=2", "relnwm_token"));
  EXPECT_FALSE(cookie_value("", "relnwm_token"));
}

TEST(RandomToken, Is32HexDigitsAndDiffers) {
  const auto a = random_token(), b = random_token();
  EXPECT_EQ(a.size(), 32u);
  EXPECT_EQ(a.find_first_not_of("0123456789abcdef"), std::string::npos);
  EXPECT_NE(a, b);
}

TEST(AuthThrottle, DelayDoublesUpToTheCapAndSuccessForgets) {
  AuthThrottle t(100ms, 350ms);
  EXPECT_EQ(t.on_failure("a"), 100ms);
  EXPECT_EQ(t.on_failure("a"), 200ms);
  EXPECT_EQ(t.on_failure("a"), 350ms);
  EXPECT_EQ(t.on_failure("a"), 350ms);
  EXPECT_EQ(t.on_failure("b"), 100ms);  // per address
  EXPECT_EQ(t.failures("a"), 4);
  t.on_success("a");
  EXPECT_EQ(t.failures("a"), 0);
  EXPECT_EQ(t.on_failure("a"), 100ms);
}

TEST(AuthThrottle, ForgetsAfterAWhileAndStaysBounded) {
  AuthThrottle t(10ms, 1s, 3, 1min);
  const auto t0 = AuthThrottle::Clock::now();
  t.on_failure("a", t0);
  EXPECT_EQ(t.on_failure("a", t0 + 2min), 10ms);  // the old failure has expired
  for (int i = 0; i < 100; ++i) t.on_failure("x" + std::to_string(i), t0 + 3min + i * 1ms);
  int kept = 0;
  for (int i = 0; i < 100; ++i) kept += t.failures("x" + std::to_string(i)) > 0;
  EXPECT_EQ(kept, 3);
  EXPECT_EQ(t.failures("x99"), 1);  // the newest stay
}

}  // namespace
}  // namespace relnwm::server::http
