#include "server/http/token_file.hpp"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <fstream>

#include "tests/test_util.hpp"

namespace relnwm::server::http {
namespace {

namespace fs = std::filesystem;

fs::perms mode_of(const fs::path& p) { return fs::status(p).permissions() & fs::perms::all; }

TEST(TokenFile, MadeOnceInAPrivateFolderAndReadBack) {
  test::TempDir d;
  const fs::path file = d.path() / "state" / "relnwm" / "token";
  const FileToken made = load_or_create_token(file);
  EXPECT_TRUE(made.generated);
  EXPECT_EQ(made.token.size(), 32u);
  EXPECT_EQ(mode_of(file), fs::perms::owner_read | fs::perms::owner_write);
  EXPECT_EQ(mode_of(file.parent_path()), fs::perms::owner_all);
  std::size_t entries = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(file.parent_path())) ++entries;
  EXPECT_EQ(entries, 1u) << "no temporary file is left beside the token";
  const FileToken again = load_or_create_token(file);
  EXPECT_FALSE(again.generated);
  EXPECT_EQ(again.token, made.token);
}

TEST(TokenFile, ACorruptOrExposedFileIsRefusedWithTheRemedy) {
  test::TempDir d;
  const auto write = [&](const std::string& name, const std::string& content, fs::perms mode) {
    const fs::path p = d.path() / name;
    std::ofstream(p) << content;
    fs::permissions(p, mode, fs::perm_options::replace);
    return p;
  };
  const auto rw = fs::perms::owner_read | fs::perms::owner_write;
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("empty", "", rw)), Error, "is empty (delete it");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("newline", "\n", rw)), Error, "is empty");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("short", "abc\n", rw)), Error, "at least 16 characters");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("space", "0123456789 abcdef\n", rw)), Error, "printable ASCII");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("binary", std::string("0123456789abcdef\0x", 18), rw)), Error, "printable ASCII");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("big", std::string(5000, 'a'), rw)), Error, "not a token");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(write("open", "0123456789abcdef0123\n", rw | fs::perms::group_read)), Error, "open to group or others (mode 0640); refusing it (chmod 600");
  EXPECT_EQ(load_or_create_token(write("ok", "0123456789abcdef0123\r\n", rw)).token, "0123456789abcdef0123");
  fs::create_symlink(d.path() / "ok", d.path() / "link");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(d.path() / "link"), Error, "symbolic link");
  fs::create_directory(d.path() / "dir");
  fs::permissions(d.path() / "dir", fs::perms::owner_all, fs::perm_options::replace);
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(d.path() / "dir"), Error, "not a regular file");
  // a dangling link is not "absent": nothing is written through it
  fs::create_symlink(d.path() / "nowhere", d.path() / "dangling");
  RELNWM_EXPECT_THROW_MESSAGE(load_or_create_token(d.path() / "dangling"), Error, "symbolic link");
  EXPECT_FALSE(fs::exists(d.path() / "nowhere"));
}

TEST(CheckToken, LengthAndCharacters) {
  EXPECT_NO_THROW(check_token("0123456789abcdef", "--token"));
  RELNWM_EXPECT_THROW_MESSAGE(check_token("0123456789abcde", "--token"), Error, "--token: the control token must be at least 16");
  RELNWM_EXPECT_THROW_MESSAGE(check_token(std::string(300, 'a'), "RELNWM_TOKEN"), Error, "RELNWM_TOKEN: the control token must be at most");
  RELNWM_EXPECT_THROW_MESSAGE(check_token("0123456789abcdef\"", "x"), Error, "printable ASCII");
  RELNWM_EXPECT_THROW_MESSAGE(check_token("0123456789abcdef;", "x"), Error, "printable ASCII");
  RELNWM_EXPECT_THROW_MESSAGE(check_token("0123456789abcdé", "x"), Error, "printable ASCII");
}

}  // namespace
}  // namespace relnwm::server::http
