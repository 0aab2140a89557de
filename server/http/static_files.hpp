// Static files of the web UI: maps a request path onto a file under the root without ever leaving
// it (percent-decoding first, `..` rejected, symlinks resolved and checked), and names its
// content type. Only the known types are served.
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <string_view>

namespace relnwm::server::http {

/// The Content-Type for a file name's extension (.html .js .css .png .svg .json .ico); nullopt otherwise.
std::optional<std::string> content_type_for(std::string_view filename);

struct StaticLookup {
  enum class Result { found, not_found, bad_request };
  Result result = Result::not_found;
  std::filesystem::path file;  // found: the canonical path
  std::string content_type;   // found
};

/// Resolves `path` (the request target without its query) under `root`. `/` and paths ending in
/// `/` name index.html. A `..` segment or a malformed escape is a bad request; a file outside the
/// root (through a symlink), a directory, a missing file or an unknown type is not found.
StaticLookup resolve_static(const std::filesystem::path& root, std::string_view path);

}  // namespace relnwm::server::http
