// libFuzzer target for server/http/multipart.cpp: for any body (the first line is the boundary)
// the parser either returns at most max_parts parts that lie inside the body or throws HttpError.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "server/http/multipart.hpp"
#include "server/http/router.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view in(reinterpret_cast<const char*>(data), size);
  const auto eol = in.find('\n');
  if (eol == std::string_view::npos || eol == 0 || eol > 70) return 0;
  const std::string_view boundary = in.substr(0, eol), body = in.substr(eol + 1);
  try {
    const auto parts = relnwm::server::http::parse_multipart(body, boundary, 8);
    if (parts.size() > 8) __builtin_trap();
    for (const auto& p : parts)
      if (p.data.data() < body.data() || p.data.data() + p.data.size() > body.data() + body.size()) __builtin_trap();
  } catch (const relnwm::server::http::HttpError& e) {
    if (e.status() != 400) __builtin_trap();
  }
  return 0;
}
