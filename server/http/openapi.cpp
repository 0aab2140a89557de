#include "server/http/openapi.hpp"

#include <algorithm>
#include <cctype>

namespace relnwm::server::http {

nlohmann::json openapi_document(const Router& router, bool open_read_routes, const std::string& version) {
  using Json = nlohmann::json;
  Json paths = Json::object();
  for (const auto& r : router.routes()) {
    std::string method = r.method;
    std::transform(method.begin(), method.end(), method.begin(), [](unsigned char c) { return std::tolower(c); });
    Json op = {{"summary", r.summary}, {"x-relnwm-access", std::string(access_name(r.access))}};
    const bool needs_token = r.access == Access::control || (r.access == Access::read && !open_read_routes);
    op["security"] = needs_token ? Json::array({{{"bearer", Json::array()}}}) : Json::array();
    Json params = Json::array();
    for (std::size_t i = r.pattern.find('{'); i != std::string::npos; i = r.pattern.find('{', i + 1)) {
      const auto j = r.pattern.find('}', i);
      if (j == std::string::npos) break;
      params.push_back({{"name", r.pattern.substr(i + 1, j - i - 1)},
                        {"in", "path"},
                        {"required", true},
                        {"schema", {{"type", "string"}}}});
    }
    if (!params.empty()) op["parameters"] = params;
    Json responses = {{"200", {{"description", "success"}}}};
    if (needs_token) responses["401"] = {{"description", "missing or wrong token"}};
    responses["default"] = {{"description", "error: {\"error\": ..., \"detail\": ...}"}};
    op["responses"] = responses;
    paths[r.pattern][method] = op;
  }
  return {{"openapi", "3.0.3"},
          {"info", {{"title", "relnwm"}, {"version", version}}},
          {"paths", paths},
          {"components", {{"securitySchemes", {{"bearer", {{"type", "http"}, {"scheme", "bearer"}}}}}}}};
}

}  // namespace relnwm::server::http
