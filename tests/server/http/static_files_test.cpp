#include "server/http/static_files.hpp"

#include <gtest/gtest.h>

#include <fstream>

namespace relnwm::server::http {
namespace {

namespace fs = std::filesystem;
using R = StaticLookup::Result;

class StaticFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    base_ = fs::temp_directory_path() / ("relnwm_static_" + std::to_string(::getpid()) + "_" +
                                         ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(base_);
    root_ = base_ / "web";
    fs::create_directories(root_ / "js");
    for (const char* f : {"index.html", "js/app.js", "style.css", "a.png", "b.svg", "c.json", "favicon.ico", "notes.txt"})
      std::ofstream(root_ / f) << f;
    std::ofstream(base_ / "secret.html") << "SECRET";
    fs::create_symlink(base_ / "secret.html", root_ / "link.html");
    fs::create_directories(root_ / "dir.html");
  }
  void TearDown() override { fs::remove_all(base_); }
  fs::path base_, root_;
};

TEST_F(StaticFiles, ContentTypes) {
  EXPECT_EQ(content_type_for("a.html").value(), "text/html; charset=utf-8");
  EXPECT_EQ(content_type_for("a.JS").value(), "text/javascript; charset=utf-8");
  EXPECT_EQ(content_type_for("a.css").value(), "text/css; charset=utf-8");
  EXPECT_EQ(content_type_for("a.png").value(), "image/png");
  EXPECT_EQ(content_type_for("a.svg").value(), "image/svg+xml");
  EXPECT_EQ(content_type_for("a.json").value(), "application/json");
  EXPECT_EQ(content_type_for("a.ico").value(), "image/x-icon");
  EXPECT_FALSE(content_type_for("a.txt"));
  EXPECT_FALSE(content_type_for("Makefile"));
}

TEST_F(StaticFiles, ResolvesFilesAndIndex) {
  auto r = resolve_static(root_, "/");
  ASSERT_EQ(r.result, R::found);
  EXPECT_EQ(r.file.filename(), "index.html");
  r = resolve_static(root_, "/js/app.js");
  ASSERT_EQ(r.result, R::found);
  EXPECT_EQ(r.content_type, "text/javascript; charset=utf-8");
  EXPECT_EQ(resolve_static(root_, "/js//./app.js").result, R::found);
  EXPECT_EQ(resolve_static(root_, "/js/app%2ejs").result, R::found);
  EXPECT_EQ(resolve_static(root_, "/notes.txt").result, R::not_found);  // unknown type
  EXPECT_EQ(resolve_static(root_, "/missing.html").result, R::not_found);
  EXPECT_EQ(resolve_static(root_, "/dir.html").result, R::not_found);   // a directory
  EXPECT_EQ(resolve_static(root_, "/js/").result, R::not_found);        // no index there
}

TEST_F(StaticFiles, NeverLeavesTheRoot) {
  for (const char* p : {"/../secret.html", "/%2e%2e/secret.html", "/a/../../secret.html", "/%2E%2E%2Fsecret.html",
                        "/js/..%2f..%2fsecret.html", "/..", "/%", "/a%00.html", "/..\\secret.html", "relative"})
    EXPECT_EQ(resolve_static(root_, p).result, R::bad_request) << p;
  EXPECT_EQ(resolve_static(root_, "/link.html").result, R::not_found);  // a symlink out of the root
  EXPECT_EQ(resolve_static(root_ / "js", "/../index.html").result, R::bad_request);
}

}  // namespace
}  // namespace relnwm::server::http
