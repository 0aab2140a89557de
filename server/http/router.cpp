#include "server/http/router.hpp"

#include <algorithm>

#include "engine/core/error.hpp"

namespace relnwm::server::http {

std::string_view access_name(Access a) {
  switch (a) {
    case Access::open: return "open";
    case Access::read: return "read";
    case Access::control: return "control";
  }
  return "?";
}

const std::string* Request::header(std::string_view lower_name) const {
  const auto it = headers.find(std::string(lower_name));
  return it == headers.end() ? nullptr : &it->second;
}

Response Response::json(const Json& j, int status) {
  Response r;
  r.status = status;
  r.body = dump_json(j);
  return r;
}

Response Response::text(std::string body, std::string content_type, int status) {
  Response r;
  r.status = status;
  r.content_type = std::move(content_type);
  r.body = std::move(body);
  return r;
}

Response Response::error(int status, std::string_view error, std::string_view detail) {
  // Details may quote client input; dump() escapes it and replaces invalid UTF-8.
  Json j = {{"error", std::string(error)}, {"detail", std::string(detail)}};
  Response r;
  r.status = status;
  r.body = dump_json(j);
  return r;
}

Json parse_untrusted_json(std::string_view text) {
  // the callback sees every value start with its depth: refuse the first one nested too deep
  const Json::parser_callback_t limit = [](int depth, Json::parse_event_t event, Json&) {
    if ((event == Json::parse_event_t::object_start || event == Json::parse_event_t::array_start) && depth >= kMaxJsonDepth)
      throw JsonTooDeep("JSON nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
    return true;
  };
  return Json::parse(text, limit);
}

Json json_body(const Request& req) {
  try {
    return parse_untrusted_json(req.body);
  } catch (const Json::exception& e) {
    throw HttpError(400, "malformed JSON", e.what());
  } catch (const JsonTooDeep& e) {
    throw HttpError(400, "malformed JSON", e.what());
  }
}

std::string utf8_prefix(std::string_view s, std::size_t max_bytes) {
  if (s.size() <= max_bytes) return std::string(s);
  std::size_t n = max_bytes;
  while (n > 0 && (static_cast<unsigned char>(s[n]) & 0xC0) == 0x80) --n;  // s[n] continues a character: cut before it
  return std::string(s.substr(0, n));
}

namespace {

std::vector<std::string> split_path(std::string_view path) {
  std::vector<std::string> out;
  std::size_t i = 0;
  while (i <= path.size()) {
    const auto j = path.find('/', i);
    const auto end = j == std::string_view::npos ? path.size() : j;
    if (end > i) out.emplace_back(path.substr(i, end - i));
    if (j == std::string_view::npos) break;
    i = j + 1;
  }
  return out;
}

bool is_param(const std::string& seg) { return seg.size() > 2 && seg.front() == '{' && seg.back() == '}'; }

}  // namespace

std::optional<std::string> percent_decode(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  auto hex = [](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  };
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] != '%') {
      out += s[i];
      continue;
    }
    if (i + 2 >= s.size()) return std::nullopt;
    const int hi = hex(s[i + 1]), lo = hex(s[i + 2]);
    if (hi < 0 || lo < 0) return std::nullopt;
    out += static_cast<char>(hi * 16 + lo);
    i += 2;
  }
  return out;
}

void Router::add(std::string method, std::string pattern, Access access, std::string summary, Handler handler) {
  if (pattern.empty() || pattern.front() != '/') throw Error("route '" + pattern + "': must start with '/'");
  for (const auto& e : entries_)
    if (e.info.method == method && e.info.pattern == pattern)
      throw Error("route " + method + " " + pattern + ": registered twice");
  Entry e;
  e.segments = split_path(pattern);
  e.info = RouteInfo{std::move(method), std::move(pattern), std::move(summary), access};
  e.handler = std::move(handler);
  entries_.push_back(std::move(e));
}

Router::Match Router::match(std::string_view method, std::string_view path) const {
  Match m;
  const auto segs = split_path(path);
  // A trailing slash is another path ("/healthz/" is not "/healthz").
  const bool trailing = path.size() > 1 && path.back() == '/';
  const Entry* get_fallback = nullptr;
  std::map<std::string, std::string> get_params;
  for (const auto& e : entries_) {
    if (e.segments.size() != segs.size() || trailing) continue;
    std::map<std::string, std::string> params;
    bool ok = true;
    for (std::size_t i = 0; i < segs.size() && ok; ++i) {
      if (is_param(e.segments[i])) {
        auto v = percent_decode(segs[i]);
        if (!v || v->empty()) ok = false;
        else params[e.segments[i].substr(1, e.segments[i].size() - 2)] = std::move(*v);
      } else {
        ok = e.segments[i] == segs[i];
      }
    }
    if (!ok) continue;
    if (std::find(m.allowed.begin(), m.allowed.end(), e.info.method) == m.allowed.end())
      m.allowed.push_back(e.info.method);
    if (!m.route && e.info.method == method) {
      m.route = &e.info;
      m.handler = &e.handler;
      m.params = params;
    }
    if (!get_fallback && e.info.method == "GET") {
      get_fallback = &e;
      get_params = params;
    }
  }
  if (get_fallback && std::find(m.allowed.begin(), m.allowed.end(), "HEAD") == m.allowed.end())
    m.allowed.push_back("HEAD");
  if (!m.route && method == "HEAD" && get_fallback) {
    m.route = &get_fallback->info;
    m.handler = &get_fallback->handler;
    m.params = std::move(get_params);
  }
  return m;
}

std::vector<RouteInfo> Router::routes() const {
  std::vector<RouteInfo> out;
  for (const auto& e : entries_) out.push_back(e.info);
  return out;
}

}  // namespace relnwm::server::http
