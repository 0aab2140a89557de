// HTTPS and WSS: the real server with a self-signed certificate made by the openssl tool for the
// test, real Beast TLS clients over loopback.
#include <utility>  // before Boost.Asio 1.74 (std::exchange in C++20 mode)

#include <gtest/gtest.h>

#include <boost/asio/ssl.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <cstdlib>

#include "engine/core/error.hpp"
#include "server/http/server.hpp"
#include "tests/server/http/test_client.hpp"
#include "tests/test_util.hpp"

namespace relnwm::server::http {
namespace {

namespace ssl = boost::asio::ssl;
namespace net = boost::asio;
namespace beast = boost::beast;
namespace bhttp = beast::http;
namespace websocket = beast::websocket;

constexpr const char* kToken = "tls-test-token-0123456789";

class Tls : public ::testing::Test {
 protected:
  void SetUp() override {
    cert_ = dir_.file("cert.pem");
    key_ = dir_.file("key.pem");
    const std::string cmd = "openssl req -x509 -newkey rsa:2048 -nodes -subj /CN=localhost -days 1 -keyout " + key_ +
                            " -out " + cert_ + " >/dev/null 2>&1";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << "the openssl tool made no certificate";
    cfg_.port = 0;
    cfg_.token = kToken;
    cfg_.tls_cert_file = cert_;
    cfg_.tls_key_file = key_;
  }
  ssl::context client_ctx() {
    ssl::context ctx(ssl::context::tls_client);
    ctx.load_verify_file(cert_);  // trust exactly the test's certificate
    ctx.set_verify_mode(ssl::verify_peer);
    return ctx;
  }
  test::TempDir dir_;
  std::string cert_, key_;
  HttpConfig cfg_;
};

TEST_F(Tls, HttpsAndWss) {
  HttpServer server(cfg_);
  server.start();
  net::io_context ioc;
  auto ctx = client_ctx();
  {  // HTTPS
    beast::ssl_stream<beast::tcp_stream> s(ioc, ctx);
    beast::get_lowest_layer(s).connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(server.port())});
    s.handshake(ssl::stream_base::client);
    bhttp::request<bhttp::string_body> req{bhttp::verb::get, "/healthz", 11};
    req.set(bhttp::field::host, "localhost");
    bhttp::write(s, req);
    beast::flat_buffer b;
    bhttp::response<bhttp::string_body> res;
    bhttp::read(s, b, res);
    EXPECT_EQ(res.result_int(), 200u);
    EXPECT_EQ(test::Json::parse(res.body())["status"], "ok");
  }
  {  // WSS: auth, then a broadcast
    websocket::stream<beast::ssl_stream<beast::tcp_stream>> ws(ioc, ctx);
    beast::get_lowest_layer(ws).connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(server.port())});
    ws.next_layer().handshake(ssl::stream_base::client);
    ws.handshake("localhost", "/ws");
    ws.write(net::buffer(test::Json{{"token", kToken}}.dump()));
    beast::flat_buffer b;
    ws.read(b);
    EXPECT_EQ(test::Json::parse(beast::buffers_to_string(b.data()))["ok"], true);
    b.clear();
    server.broadcast(Channel::state, R"({"type":"state","over":"tls"})");
    ws.read(b);
    EXPECT_EQ(test::Json::parse(beast::buffers_to_string(b.data()))["over"], "tls");
    ws.close(websocket::close_code::normal);
  }
  {  // plain HTTP to the TLS port gets no HTTP answer, and the server goes on
    test::HttpConn c(server.port());
    EXPECT_ANY_THROW(c.request("GET", "/healthz"));
  }
  beast::ssl_stream<beast::tcp_stream> s(ioc, ctx);
  beast::get_lowest_layer(s).connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(server.port())});
  EXPECT_NO_THROW(s.handshake(ssl::stream_base::client));
  server.stop();
}

TEST_F(Tls, BadCertificateFilesAreNamed) {
  cfg_.tls_cert_file = dir_.file("missing.pem");
  try {
    HttpServer server(cfg_);
    FAIL() << "a missing certificate was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("missing.pem"), std::string::npos) << e.what();
  }
  cfg_.tls_cert_file = cert_;
  cfg_.tls_key_file.clear();
  EXPECT_THROW(HttpServer{cfg_}, Error);  // a certificate without its key
}

}  // namespace
}  // namespace relnwm::server::http
