#include "server/http/router.hpp"

#include <gtest/gtest.h>

#include "engine/core/error.hpp"

namespace relnwm::server::http {
namespace {

Response ok(const Request&) { return Response::json({{"ok", true}}); }

TEST(Router, MatchesLiteralsAndParameters) {
  Router r;
  r.add("GET", "/api/v1/goals", Access::read, "list", ok);
  r.add("GET", "/api/v1/goals/{id}", Access::read, "one", ok);
  r.add("DELETE", "/api/v1/goals/{id}", Access::control, "delete", ok);
  auto m = r.match("GET", "/api/v1/goals/a%20b");
  ASSERT_NE(m.route, nullptr);
  EXPECT_EQ(m.route->pattern, "/api/v1/goals/{id}");
  EXPECT_EQ(m.params.at("id"), "a b");
  m = r.match("DELETE", "/api/v1/goals/7");
  ASSERT_NE(m.route, nullptr);
  EXPECT_EQ(m.route->access, Access::control);
  EXPECT_EQ(r.match("GET", "/api/v1/goals").route->summary, "list");
}

TEST(Router, UnknownPathHasNoMethodsAndWrongMethodListsAllowed) {
  Router r;
  r.add("GET", "/a/{id}", Access::read, "", ok);
  r.add("PUT", "/a/{id}", Access::control, "", ok);
  auto m = r.match("GET", "/b");
  EXPECT_EQ(m.route, nullptr);
  EXPECT_TRUE(m.allowed.empty());
  EXPECT_TRUE(r.match("GET", "/a").allowed.empty());
  EXPECT_TRUE(r.match("GET", "/a/1/2").allowed.empty());
  EXPECT_TRUE(r.match("GET", "/a/1/").allowed.empty());
  m = r.match("POST", "/a/1");
  EXPECT_EQ(m.route, nullptr);
  EXPECT_EQ(m.allowed, (std::vector<std::string>{"GET", "PUT", "HEAD"}));
}

TEST(Router, HeadFallsBackToGet) {
  Router r;
  r.add("GET", "/x", Access::open, "", ok);
  auto m = r.match("HEAD", "/x");
  ASSERT_NE(m.route, nullptr);
  EXPECT_EQ(m.route->method, "GET");
}

TEST(Router, RejectsDuplicatesAndBadPatterns) {
  Router r;
  r.add("GET", "/x", Access::open, "", ok);
  EXPECT_THROW(r.add("GET", "/x", Access::open, "", ok), Error);
  EXPECT_THROW(r.add("GET", "x", Access::open, "", ok), Error);
  EXPECT_NO_THROW(r.add("POST", "/x", Access::open, "", ok));
}

TEST(Router, PercentDecode) {
  EXPECT_EQ(percent_decode("a%2Fb%2e").value(), "a/b.");
  EXPECT_EQ(percent_decode("a+b").value(), "a+b");
  EXPECT_FALSE(percent_decode("%"));
  EXPECT_FALSE(percent_decode("%2"));
  EXPECT_FALSE(percent_decode("%zz"));
}

TEST(Response, ErrorIsJsonWithErrorAndDetail) {
  const auto r = Response::error(404, "not found", "GET /x \xff");
  EXPECT_EQ(r.status, 404);
  EXPECT_EQ(r.content_type, "application/json");
  const auto j = Json::parse(r.body);
  EXPECT_EQ(j["error"], "not found");
  EXPECT_TRUE(j["detail"].is_string());
}

TEST(JsonBody, MalformedIsHttpError400) {
  Request req;
  req.body = "{\"a\": 1";
  try {
    json_body(req);
    FAIL();
  } catch (const HttpError& e) {
    EXPECT_EQ(e.status(), 400);
    EXPECT_EQ(e.error(), "malformed JSON");
  }
  req.body = "{\"a\": 1}";
  EXPECT_EQ(json_body(req)["a"], 1);
}

// Deep nesting is refused while parsing (a recursive copy or merge of it would exhaust the stack);
// ill-formed UTF-8 is a syntax error.
TEST(JsonBody, NestingDeeperThanTheLimitAndIllFormedUtf8AreRefused) {
  auto nested = [](int depth) { return std::string(depth, '[') + std::string(depth, ']'); };
  EXPECT_NO_THROW(parse_untrusted_json(nested(kMaxJsonDepth)));
  EXPECT_THROW(parse_untrusted_json(nested(kMaxJsonDepth + 1)), JsonTooDeep);
  EXPECT_THROW(parse_untrusted_json(nested(200000)), JsonTooDeep);  // would overflow a recursive copy
  EXPECT_THROW(parse_untrusted_json("{\"a\": " + nested(100) + "}"), JsonTooDeep);
  Request req;
  req.body = "{\"id\": " + nested(100000) + "}";
  try {
    json_body(req);
    FAIL();
  } catch (const HttpError& e) {
    EXPECT_EQ(e.status(), 400);
    EXPECT_NE(e.detail().find("nested deeper than 32"), std::string::npos) << e.detail();
  }
  EXPECT_THROW(parse_untrusted_json("\"\xc3\x28\""), Json::parse_error);
}

// every message the server writes goes through dump_json: ill-formed bytes (a device name, a file
// name) become U+FFFD instead of an exception on the streams thread
TEST(DumpJson, IllFormedUtf8IsReplacedNotThrown) {
  const Json j = {{"source", std::string("cam\xff\xfe" "0")}};
  EXPECT_THROW(j.dump(), Json::type_error);
  std::string text;
  ASSERT_NO_THROW(text = dump_json(j));
  EXPECT_EQ(Json::parse(text)["source"].get<std::string>(), std::string("cam\xef\xbf\xbd\xef\xbf\xbd" "0"));
}

TEST(Utf8Prefix, CutsBetweenCharacters) {
  const std::string e_acute = "\xc3\xa9", euro = "\xe2\x82\xac";
  EXPECT_EQ(utf8_prefix(std::string(63, 'a') + e_acute, 64), std::string(63, 'a'));  // not half of the é
  EXPECT_EQ(utf8_prefix(std::string(62, 'a') + e_acute, 64), std::string(62, 'a') + e_acute);
  EXPECT_EQ(utf8_prefix("ab" + euro, 4), "ab");
  EXPECT_EQ(utf8_prefix("ab" + euro, 5), "ab" + euro);
  EXPECT_EQ(utf8_prefix("abc", 64), "abc");
  // whatever the cut, the result dumps as JSON
  const std::string mixed = "x" + euro + e_acute + euro + "y";
  for (std::size_t n = 0; n <= mixed.size(); ++n) EXPECT_NO_THROW(Json(utf8_prefix(mixed, n)).dump()) << n;
}

}  // namespace
}  // namespace relnwm::server::http
