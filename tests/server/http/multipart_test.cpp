#include "server/http/multipart.hpp"

#include <gtest/gtest.h>

#include "server/http/router.hpp"

namespace relnwm::server::http {
namespace {

TEST(Multipart, BoundaryFromContentType) {
  EXPECT_EQ(multipart_boundary("multipart/form-data; boundary=abc123"), "abc123");
  EXPECT_EQ(multipart_boundary("Multipart/Form-Data;boundary=\"a b;c\""), "a b;c");
  EXPECT_EQ(multipart_boundary("multipart/form-data; charset=utf-8; boundary=----x"), "----x");
  EXPECT_FALSE(multipart_boundary("image/jpeg"));
  EXPECT_FALSE(multipart_boundary("multipart/form-data"));
  EXPECT_FALSE(multipart_boundary("multipart/form-data; boundary="));
  EXPECT_FALSE(multipart_boundary("multipart/mixed; boundary=abc"));
}

TEST(Multipart, SplitsPartsAsABrowserSendsThem) {
  // what Chromium sends for a FormData with a file and a text field (binary bytes included)
  std::string file("\xff\xd8\xff\xe0 binary\r\n--not-a-boundary\r\n\x00\x01", 30);
  const std::string body = "------WebKitFormBoundaryX\r\n"
                           "Content-Disposition: form-data; name=\"image\"; filename=\"goal.jpg\"\r\n"
                           "Content-Type: image/JPEG\r\n\r\n" + file + "\r\n"
                           "------WebKitFormBoundaryX\r\n"
                           "Content-Disposition: form-data; name=\"config\"\r\n\r\n"
                           "{\"samples\": 8}\r\n"
                           "------WebKitFormBoundaryX--\r\n";
  const auto parts = parse_multipart(body, "----WebKitFormBoundaryX");
  ASSERT_EQ(parts.size(), 2u);
  EXPECT_EQ(parts[0].name, "image");
  EXPECT_EQ(parts[0].filename, "goal.jpg");
  EXPECT_EQ(parts[0].content_type, "image/jpeg");
  EXPECT_EQ(parts[0].data, file);
  EXPECT_EQ(parts[1].name, "config");
  EXPECT_FALSE(parts[1].filename);
  EXPECT_EQ(parts[1].data, "{\"samples\": 8}");
}

TEST(Multipart, PreambleAndRepeatedNames) {
  const std::string body = "preamble\r\n--b\r\nContent-Disposition: form-data; name=context\r\n\r\nA\r\n"
                           "--b\r\nContent-Disposition: form-data; name=context\r\n\r\nB\r\n--b--";
  const auto parts = parse_multipart(body, "b");
  ASSERT_EQ(parts.size(), 2u);
  EXPECT_EQ(parts[0].data, "A");
  EXPECT_EQ(parts[1].data, "B");
  EXPECT_EQ(parts[1].name, "context");
}

TEST(Multipart, MalformedBodiesAre400NamingTheProblem) {
  auto status = [](const std::string& body) {
    try {
      parse_multipart(body, "b");
    } catch (const HttpError& e) {
      EXPECT_FALSE(e.detail().empty());
      return e.status();
    }
    return 200;
  };
  EXPECT_EQ(status(""), 400);                                                                 // no boundary
  EXPECT_EQ(status("--b\r\nContent-Disposition: form-data; name=a\r\n\r\nA"), 400);           // never closed
  EXPECT_EQ(status("--b\r\nContent-Type: text/plain\r\n\r\nA\r\n--b--"), 400);                 // no disposition
  EXPECT_EQ(status("--b\r\nContent-Disposition: attachment; name=a\r\n\r\nA\r\n--b--"), 400);  // not form-data
  EXPECT_EQ(status("--b\r\nContent-Disposition: form-data\r\n\r\nA\r\n--b--"), 400);          // no name
  EXPECT_EQ(status("--bXX\r\n"), 400);
  EXPECT_EQ(status("--b--"), 200);  // no parts at all is well-formed
}

}  // namespace
}  // namespace relnwm::server::http
