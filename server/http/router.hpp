// The router: routes are a method and a path pattern with `{name}` segments, a handler
// `Response(const Request&)`, a summary and an access level. Unknown paths: 404; a known path with
// another method: 405 with Allow. Errors are JSON {"error": ..., "detail": ...}. No Beast here.
#pragma once

#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace relnwm::server::http {

using Json = nlohmann::json;

/// Who may call a route.
enum class Access {
  open,     // anyone (health, static files)
  read,     // read-only: the token unless HttpConfig::open_read_routes
  control,  // always the token
};
std::string_view access_name(Access a);

/// One request as the handlers see it. Header names are lower case.
struct Request {
  std::string method;  // "GET", ...
  std::string target;  // as received, with the query
  std::string path;    // target without the query
  std::map<std::string, std::string> query;   // percent-decoded
  std::map<std::string, std::string> params;  // the pattern's {name} segments, percent-decoded
  std::map<std::string, std::string> headers;
  std::string body;
  std::string remote;  // the peer's address
  bool authenticated = false;  // with the control token or the view token
  bool control = false;        // with the control token

  const std::string* header(std::string_view lower_name) const;
};

struct Response {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::vector<std::pair<std::string, std::string>> headers;  // extra headers

  static Response json(const Json& j, int status = 200);
  static Response text(std::string body, std::string content_type = "text/plain; charset=utf-8", int status = 200);
  /// {"error": error, "detail": detail} with the status.
  static Response error(int status, std::string_view error, std::string_view detail = {});
};

/// Thrown by handlers for a client-visible error; the server answers Response::error(status, ...).
class HttpError : public std::runtime_error {
 public:
  HttpError(int status, std::string error, std::string detail = {})
      : std::runtime_error(error + (detail.empty() ? "" : ": " + detail)),
        status_(status), error_(std::move(error)), detail_(std::move(detail)) {}
  int status() const { return status_; }
  const std::string& error() const { return error_; }
  const std::string& detail() const { return detail_; }

 private:
  int status_;
  std::string error_;
  std::string detail_;
};

/// JSON from a client: at most kMaxJsonDepth levels of arrays and objects (a deeper document is
/// refused while parsing, before anything recursive — a copy, a merge, a dump — can exhaust the
/// stack), strict UTF-8 (nlohmann's parser refuses ill-formed strings). Throws Json::parse_error
/// (syntax, UTF-8) or throws JsonTooDeep.
constexpr int kMaxJsonDepth = 32;
struct JsonTooDeep : std::runtime_error {
  using std::runtime_error::runtime_error;
};
Json parse_untrusted_json(std::string_view text);

/// JSON text that never throws: a string that is not valid UTF-8 (from a device, a file name) is
/// written with U+FFFD in place of its ill-formed bytes instead of failing the whole message.
inline std::string dump_json(const Json& j) { return j.dump(-1, ' ', false, Json::error_handler_t::replace); }

/// Parses the request body with parse_untrusted_json; any failure is HttpError 400 "malformed JSON".
Json json_body(const Request& req);

/// The longest prefix of valid UTF-8 `s` of at most `max_bytes` bytes that ends on a code-point
/// boundary (a cut inside a character would make the string unprintable as JSON).
std::string utf8_prefix(std::string_view s, std::size_t max_bytes);

using Handler = std::function<Response(const Request&)>;

struct RouteInfo {
  std::string method;
  std::string pattern;
  std::string summary;
  Access access = Access::control;
};

class Router {
 public:
  /// Registers a route; a second route with the same method and pattern is a programming error.
  void add(std::string method, std::string pattern, Access access, std::string summary, Handler handler);

  struct Match {
    const RouteInfo* route = nullptr;       // null: no route for this method
    const Handler* handler = nullptr;
    std::map<std::string, std::string> params;
    std::vector<std::string> allowed;       // methods of the routes whose pattern matches the path
  };
  /// Finds the route for a method and path (HEAD falls back to GET).
  Match match(std::string_view method, std::string_view path) const;

  std::vector<RouteInfo> routes() const;

 private:
  struct Entry {
    RouteInfo info;
    std::vector<std::string> segments;
    Handler handler;
  };
  std::vector<Entry> entries_;
};

/// Percent-decodes `s` ('+' stays '+'); nullopt when an escape is malformed.
std::optional<std::string> percent_decode(std::string_view s);

}  // namespace relnwm::server::http
