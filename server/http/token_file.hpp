// The control token at rest: checked wherever it comes from, and kept in a file that is made once,
// atomically, readable by its owner only (docs/api.md §Token).
//
//   check_token(t, "--token");                       // throws relnwm::Error with the source and a remedy
//   auto [token, generated] = load_or_create_token("/var/lib/relnwm/token");
#pragma once

#include <cstddef>
#include <filesystem>
#include <string>
#include <string_view>

namespace relnwm::server::http {

inline constexpr std::size_t kMinTokenLength = 16;
inline constexpr std::size_t kMaxTokenLength = 256;

/// Throws relnwm::Error naming `source` unless `token` is kMinTokenLength..kMaxTokenLength
/// printable ASCII characters without spaces (what a Bearer header and a cookie carry unquoted).
void check_token(std::string_view token, std::string_view source);

struct FileToken {
  std::string token;
  bool generated = false;  // made by this call (the caller shows it once, on a terminal only)
};

/// The token in `file`, or a new random one written there. Reading refuses a symbolic link, a file
/// that is not a regular file, one owned by another user or readable by group or others, and an
/// empty or malformed one, each with the remedy in the message. Writing: the folder made 0700 where
/// it is new, the token written to a temporary file of mode 0600 (O_EXCL) in the same folder,
/// fsync'ed, then linked into place (a file that appeared meanwhile — another start — wins and is
/// read), so a crash leaves either no token file or a whole one.
FileToken load_or_create_token(const std::filesystem::path& file);

}  // namespace relnwm::server::http
