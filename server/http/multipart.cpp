#include "server/http/multipart.hpp"

#include <algorithm>
#include <cctype>

#include "server/http/router.hpp"

namespace relnwm::server::http {
namespace {

std::string lower(std::string_view s) {
  std::string r(s);
  for (char& c : r) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return r;
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

// Splits `; key=value; key="quoted; value"` at the semicolons outside quotes.
std::vector<std::string_view> split_params(std::string_view s) {
  std::vector<std::string_view> out;
  bool quoted = false;
  std::size_t start = 0;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (quoted && s[i] == '\\') ++i;
    else if (s[i] == '"') quoted = !quoted;
    else if (s[i] == ';' && !quoted) out.push_back(s.substr(start, i - start)), start = i + 1;
  }
  out.push_back(s.substr(std::min(start, s.size())));
  return out;
}

// The value of `key` among `; key=value` parameters (quoted or not).
std::optional<std::string> parameter(std::string_view params, std::string_view key) {
  for (std::string_view item : split_params(params)) {
    item = trim(item);
    const auto eq = item.find('=');
    if (eq == std::string_view::npos || lower(trim(item.substr(0, eq))) != key) continue;
    std::string_view v = trim(item.substr(eq + 1));
    if (v.size() >= 2 && v.front() == '"' && v.back() == '"') {
      std::string out;
      for (std::size_t i = 1; i + 1 < v.size(); ++i) {
        if (v[i] == '\\' && i + 2 < v.size()) ++i;
        out += v[i];
      }
      return out;
    }
    return std::string(v);
  }
  return std::nullopt;
}

[[noreturn]] void bad(const std::string& detail) { throw HttpError(400, "malformed multipart body", detail); }

}  // namespace

std::optional<std::string> multipart_boundary(std::string_view content_type) {
  const auto semi = content_type.find(';');
  if (lower(trim(content_type.substr(0, semi))) != "multipart/form-data" || semi == std::string_view::npos)
    return std::nullopt;
  auto b = parameter(content_type.substr(semi + 1), "boundary");
  if (!b || b->empty() || b->size() > 70) return std::nullopt;  // RFC 2046: 1..70 characters
  return b;
}

std::vector<FormPart> parse_multipart(std::string_view body, std::string_view boundary, std::size_t max_parts) {
  const std::string delim = "--" + std::string(boundary);
  // The first delimiter may open the body or follow a preamble line.
  std::size_t pos = body.substr(0, delim.size()) == delim ? 0 : body.find("\r\n" + delim);
  if (pos == std::string_view::npos) bad("no boundary '" + std::string(boundary) + "' in the body");
  if (pos != 0) pos += 2;
  std::vector<FormPart> parts;
  const std::string next = "\r\n" + delim;
  for (;;) {
    pos += delim.size();
    if (body.substr(pos, 2) == "--") return parts;  // the closing delimiter
    if (parts.size() == max_parts) bad("more than " + std::to_string(max_parts) + " parts");
    // transport padding, then CRLF
    while (pos < body.size() && (body[pos] == ' ' || body[pos] == '\t')) ++pos;
    if (body.substr(pos, 2) != "\r\n") bad("a boundary line does not end with CRLF");
    pos += 2;
    const auto header_end = body.find("\r\n\r\n", pos);
    const auto end = body.find(next, pos);
    if (end == std::string_view::npos) bad("part " + std::to_string(parts.size() + 1) + " has no closing boundary");
    FormPart part;
    bool disposition = false;
    std::size_t data_start;
    if (body.substr(pos, 2) == "\r\n") {
      data_start = pos + 2;  // no headers
    } else {
      if (header_end == std::string_view::npos || header_end > end)
        bad("part " + std::to_string(parts.size() + 1) + " has no blank line after its headers");
      std::string_view headers = body.substr(pos, header_end - pos);
      while (!headers.empty()) {
        const auto eol = headers.find("\r\n");
        const std::string_view line = headers.substr(0, eol);
        headers = eol == std::string_view::npos ? std::string_view() : headers.substr(eol + 2);
        const auto colon = line.find(':');
        if (colon == std::string_view::npos) bad("a part header without ':'");
        const std::string key = lower(trim(line.substr(0, colon)));
        const std::string_view value = trim(line.substr(colon + 1));
        if (key == "content-disposition") {
          const auto semi = value.find(';');
          if (lower(trim(value.substr(0, semi))) != "form-data") bad("a part's Content-Disposition is not form-data");
          const std::string_view params = semi == std::string_view::npos ? std::string_view() : value.substr(semi + 1);
          auto name = parameter(params, "name");
          if (!name) bad("a part's Content-Disposition has no name");
          part.name = *name;
          part.filename = parameter(params, "filename");
          disposition = true;
        } else if (key == "content-type") {
          part.content_type = lower(trim(value.substr(0, value.find(';'))));
        }
      }
      if (!disposition) bad("part " + std::to_string(parts.size() + 1) + " has no Content-Disposition");
      data_start = header_end + 4;
    }
    part.data = body.substr(data_start, end - data_start);
    parts.push_back(std::move(part));
    pos = end + 2;
  }
}

}  // namespace relnwm::server::http
