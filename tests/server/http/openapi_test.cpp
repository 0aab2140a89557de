#include "server/http/openapi.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cctype>

#include "server/http/server.hpp"

namespace relnwm::server::http {
namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

// The document is generated from the router, so every registered route (built-ins and the ones
// other code adds) is in it with its summary and security.
TEST(OpenApi, ListsEveryRegisteredRoute) {
  HttpServer server(HttpConfig{});
  auto ok = [](const Request&) { return Response::json({}); };
  server.router().add("POST", "/api/v1/goal", Access::control, "set the goal", ok);
  server.router().add("GET", "/api/v1/goals/{id}", Access::read, "one goal", ok);
  const auto doc = openapi_document(server.router(), false, "1");
  EXPECT_EQ(doc["openapi"], "3.0.3");
  const auto routes = server.router().routes();
  EXPECT_GE(routes.size(), 6u);
  std::size_t ops = 0;
  for (const auto& [path, methods] : doc["paths"].items()) ops += methods.size();
  EXPECT_EQ(ops, routes.size());
  for (const auto& r : routes) {
    ASSERT_TRUE(doc["paths"].contains(r.pattern)) << r.pattern;
    const auto& op = doc["paths"][r.pattern][lower(r.method)];
    ASSERT_TRUE(op.is_object()) << r.method << " " << r.pattern;
    EXPECT_EQ(op["summary"], r.summary);
    EXPECT_EQ(op["security"].empty(), r.access == Access::open) << r.pattern;
  }
  const auto& p = doc["paths"]["/api/v1/goals/{id}"]["get"]["parameters"];
  ASSERT_EQ(p.size(), 1u);
  EXPECT_EQ(p[0]["name"], "id");
  EXPECT_EQ(p[0]["in"], "path");
}

TEST(OpenApi, OpenReadRoutesNeedNoToken) {
  Router r;
  r.add("GET", "/s", Access::read, "state", [](const Request&) { return Response::json({}); });
  r.add("POST", "/c", Access::control, "cmd", [](const Request&) { return Response::json({}); });
  const auto doc = openapi_document(r, true, "1");
  EXPECT_TRUE(doc["paths"]["/s"]["get"]["security"].empty());
  EXPECT_FALSE(doc["paths"]["/c"]["post"]["security"].empty());
}

}  // namespace
}  // namespace relnwm::server::http
