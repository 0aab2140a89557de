// libFuzzer target for what the server does with JSON from clients (server/http/router.cpp): parse
// with the depth limit, then the recursive operations the server applies — copy, merge_patch (the
// plan's config part), dump (replies, the state) and the UTF-8 cut of names. Either it parses and
// every operation succeeds, or it throws Json::exception / JsonTooDeep at the parse.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "server/http/router.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  namespace http = relnwm::server::http;
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  http::Json j;
  try {
    j = http::parse_untrusted_json(text);
  } catch (const http::Json::exception&) {
    return 0;
  } catch (const http::JsonTooDeep&) {
    return 0;
  }
  http::Json copy = j;
  http::Json base = {{"samples", 120}, {"init_std", {0.5, 0.5, 0.3}}};
  if (j.is_object()) base.merge_patch(j);
  (void)http::dump_json(copy);
  (void)http::dump_json(base);
  const std::string cut = http::utf8_prefix(text, 64);
  if (cut.size() > 64) __builtin_trap();
  (void)http::dump_json(http::Json(cut));
  return 0;
}
