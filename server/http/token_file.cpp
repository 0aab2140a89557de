#include "server/http/token_file.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "engine/core/error.hpp"
#include "server/http/auth.hpp"

namespace relnwm::server::http {

namespace fs = std::filesystem;

namespace {

std::string sys_error(const std::string& what) { return what + ": " + std::strerror(errno); }

// closes on scope exit
struct Fd {
  int fd = -1;
  ~Fd() {
    if (fd >= 0) ::close(fd);
  }
};

std::string read_token(const fs::path& file) {
  const std::string f = file.string();
  Fd in{::open(f.c_str(), O_RDONLY | O_NOFOLLOW | O_CLOEXEC | O_NONBLOCK)};
  if (in.fd < 0) {
    if (errno == ELOOP) throw Error(f + ": the token file is a symbolic link; refusing it (replace it with a regular file)");
    throw Error(sys_error(f + ": cannot read the control token"));
  }
  struct stat st {};
  if (::fstat(in.fd, &st) != 0) throw Error(sys_error(f + ": cannot stat the token file"));
  if (!S_ISREG(st.st_mode)) throw Error(f + ": the token file is not a regular file");
  if (st.st_uid != ::geteuid())
    throw Error(f + ": the token file belongs to another user (uid " + std::to_string(st.st_uid) +
                "); refusing it (chown it, or delete it for a new token)");
  if (st.st_mode & (S_IRWXG | S_IRWXO)) {
    char mode[8];
    std::snprintf(mode, sizeof mode, "%04o", static_cast<unsigned>(st.st_mode & 07777));
    throw Error(f + ": the token file is open to group or others (mode " + mode + "); refusing it (chmod 600 " + f +
                ", or delete it for a new token)");
  }
  if (st.st_size > static_cast<off_t>(kMaxTokenLength + 2))
    throw Error(f + ": the token file holds " + std::to_string(st.st_size) + " bytes, not a token (delete it for a new one)");
  std::string s(static_cast<std::size_t>(st.st_size), '\0');
  std::size_t got = 0;
  while (got < s.size()) {
    const ssize_t n = ::read(in.fd, s.data() + got, s.size() - got);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw Error(sys_error(f + ": cannot read the control token"));
    if (n == 0) break;
    got += static_cast<std::size_t>(n);
  }
  s.resize(got);
  if (!s.empty() && s.back() == '\n') s.pop_back();
  if (!s.empty() && s.back() == '\r') s.pop_back();
  if (s.empty()) throw Error(f + ": the token file is empty (delete it for a new token, or write one of at least " +
                             std::to_string(kMinTokenLength) + " characters into it)");
  try {
    check_token(s, f);
  } catch (const Error& e) {
    throw Error(std::string(e.what()) + " (delete the file for a new one)");
  }
  return s;
}

// makes the missing folders of `dir`, the last one 0700 (the others as create_directories does)
void make_private_dir(const fs::path& dir) {
  if (dir.empty() || fs::exists(dir)) return;
  if (dir.has_parent_path()) fs::create_directories(dir.parent_path());
  if (::mkdir(dir.c_str(), 0700) != 0 && errno != EEXIST) throw Error(sys_error(dir.string() + ": cannot make the token's folder"));
}

void write_all(int fd, const std::string& s, const std::string& what) {
  std::size_t put = 0;
  while (put < s.size()) {
    const ssize_t n = ::write(fd, s.data() + put, s.size() - put);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw Error(sys_error(what));
    put += static_cast<std::size_t>(n);
  }
}

}  // namespace

void check_token(std::string_view token, std::string_view source) {
  const std::string where(source);
  if (token.size() < kMinTokenLength)
    throw Error(where + ": the control token must be at least " + std::to_string(kMinTokenLength) + " characters (it has " +
                std::to_string(token.size()) + ")");
  if (token.size() > kMaxTokenLength)
    throw Error(where + ": the control token must be at most " + std::to_string(kMaxTokenLength) + " characters");
  for (const char c : token)
    if (c <= 0x20 || c >= 0x7f || c == '"' || c == ';' || c == ',' || c == '\\')
      throw Error(where + ": the control token must be printable ASCII without spaces, quotes, commas, semicolons or "
                          "backslashes");
}

FileToken load_or_create_token(const fs::path& file) {
  std::error_code ec;
  if (fs::symlink_status(file, ec).type() != fs::file_type::not_found) return {read_token(file), false};
  const fs::path dir = file.parent_path();
  make_private_dir(dir);
  const std::string token = random_token();
  std::string tmp = (dir.empty() ? fs::path(".") : dir) / ("." + file.filename().string() + ".XXXXXX");
  Fd out{::mkstemp(tmp.data())};  // O_CREAT | O_EXCL, mode 0600
  if (out.fd < 0) throw Error(sys_error(file.string() + ": cannot write the control token (temporary file in " + dir.string() + ")"));
  bool linked = false;
  try {
    write_all(out.fd, token + "\n", file.string() + ": cannot write the control token");
    if (::fsync(out.fd) != 0) throw Error(sys_error(file.string() + ": cannot fsync the control token"));
    if (::link(tmp.c_str(), file.c_str()) == 0) {
      linked = true;
    } else if (errno != EEXIST) {
      throw Error(sys_error(file.string() + ": cannot put the control token in place"));
    }
  } catch (...) {
    ::unlink(tmp.c_str());
    throw;
  }
  ::unlink(tmp.c_str());
  if (!linked) return {read_token(file), false};  // another start made it first
  Fd d{::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC)};
  if (d.fd >= 0) ::fsync(d.fd);  // the new name on disk
  return {token, true};
}

}  // namespace relnwm::server::http
