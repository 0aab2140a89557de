// multipart/form-data bodies (RFC 7578): the parts of a goal upload from an HTML form and of
// POST /api/v1/plan. Beast has none (web-server-facts.md §3.6); the whole body is in memory
// already (bounded by the body limit), so this only splits it. Parts refer into the body.
#pragma once
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace relnwm::server::http {

struct FormPart {
  std::string name;                  // Content-Disposition name=
  std::optional<std::string> filename;
  std::string content_type;          // the part's Content-Type (lower case; empty if none)
  std::string_view data;             // into the body
};

/// The boundary of a `multipart/form-data; boundary=...` Content-Type; nullopt for any other type.
std::optional<std::string> multipart_boundary(std::string_view content_type);

/// Splits a multipart body of at most `max_parts` parts. Throws HttpError 400 naming the problem (no
/// closing delimiter, a part without Content-Disposition, more parts than max_parts, ...).
std::vector<FormPart> parse_multipart(std::string_view body, std::string_view boundary, std::size_t max_parts = 16);

}  // namespace relnwm::server::http
