// The OpenAPI 3 document of the registered routes (GET /api/v1/openapi.json), generated from the
// router so that it cannot fall out of step with the code.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "server/http/router.hpp"

namespace relnwm::server::http {

/// Paths, methods, summaries, path parameters and whether the bearer token is needed (with
/// `open_read_routes` the read routes need none).
nlohmann::json openapi_document(const Router& router, bool open_read_routes, const std::string& version);

}  // namespace relnwm::server::http
