#include "server/http/static_files.hpp"

#include <system_error>
#include <vector>

#include "server/http/router.hpp"

namespace relnwm::server::http {

namespace fs = std::filesystem;

std::optional<std::string> content_type_for(std::string_view filename) {
  const auto dot = filename.rfind('.');
  if (dot == std::string_view::npos) return std::nullopt;
  std::string ext(filename.substr(dot + 1));
  for (auto& c : ext) c = static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
  if (ext == "html") return "text/html; charset=utf-8";
  if (ext == "js") return "text/javascript; charset=utf-8";
  if (ext == "css") return "text/css; charset=utf-8";
  if (ext == "png") return "image/png";
  if (ext == "svg") return "image/svg+xml";
  if (ext == "json") return "application/json";
  if (ext == "ico") return "image/x-icon";
  return std::nullopt;
}

StaticLookup resolve_static(const fs::path& root, std::string_view path) {
  using R = StaticLookup::Result;
  StaticLookup out;
  if (path.empty() || path.front() != '/') {
    out.result = R::bad_request;
    return out;
  }
  // Decode once, then judge the decoded segments: "%2e%2e" is "..", and "%2f" a separator.
  const auto decoded = percent_decode(path);
  if (!decoded || decoded->find('\0') != std::string::npos || decoded->find('\\') != std::string::npos) {
    out.result = R::bad_request;
    return out;
  }
  std::vector<std::string> segs;
  std::size_t i = 0;
  while (i <= decoded->size()) {
    auto j = decoded->find('/', i);
    if (j == std::string::npos) j = decoded->size();
    const std::string seg = decoded->substr(i, j - i);
    if (seg == "..") {
      out.result = R::bad_request;
      return out;
    }
    if (!seg.empty() && seg != ".") segs.push_back(seg);
    i = j + 1;
  }
  if (decoded->back() == '/') segs.push_back("index.html");
  std::error_code ec;
  const fs::path canon_root = fs::canonical(root, ec);
  if (ec) return out;
  fs::path p = canon_root;
  for (const auto& s : segs) p /= s;
  const fs::path canon = fs::canonical(p, ec);  // resolves every symlink on the way
  if (ec) return out;
  // Inside the root: the root's components are a prefix of the file's.
  auto r = canon_root.begin();
  auto c = canon.begin();
  for (; r != canon_root.end(); ++r, ++c)
    if (c == canon.end() || *r != *c) return out;
  if (!fs::is_regular_file(canon, ec)) return out;
  const auto type = content_type_for(canon.filename().string());
  if (!type) return out;
  out.result = R::found;
  out.file = canon;
  out.content_type = *type;
  return out;
}

}  // namespace relnwm::server::http
