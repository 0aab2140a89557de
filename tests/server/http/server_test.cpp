// The real server on 127.0.0.1, an ephemeral port, and real Beast clients over loopback.
#include "server/http/server.hpp"
#include "tests/server/http/test_client.hpp"

#include <gtest/gtest.h>

#include "engine/core/fault_barrier.hpp"
#include <netinet/in.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <future>
#include <thread>

namespace relnwm::server::http {

std::string first_bad_prometheus_line(const std::string& text);  // metrics_test.cpp

namespace {

namespace beast = boost::beast;
namespace bhttp = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
namespace fs = std::filesystem;
using tcp = net::ip::tcp;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr const char* kToken = "test-token-0123456789";

using test::Headers;
using test::HttpConn;
using test::poll;
using test::Reply;
using test::seconds_since;
using test::WsClient;

Reply get(int port, const std::string& target, bool token) { return test::get(port, target, token ? kToken : ""); }
Reply get(int port, const std::string& target) { return test::get(port, target, ""); }

class Server : public ::testing::Test {
 protected:
  void SetUp() override {
    base_ = fs::temp_directory_path() / ("relnwm_http_" + std::to_string(::getpid()) + "_" +
                                         ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(base_);
    fs::create_directories(base_ / "web" / "js");
    std::ofstream(base_ / "web" / "index.html") << "<!doctype html><title>relnwm</title>";
    std::ofstream(base_ / "web" / "js" / "app.js") << "console.log(1);";
    std::ofstream(base_ / "web" / "style.css") << "body{}";
    std::ofstream(base_ / "web" / "icon.svg") << "<svg/>";
    std::ofstream(base_ / "web" / "notes.txt") << "notes";
    std::ofstream(base_ / "secret.html") << "SECRET";
    std::ofstream(base_ / "CMakeLists.txt") << "SECRET";
    fs::create_symlink(base_ / "secret.html", base_ / "web" / "link.html");
    cfg_.port = 0;
    cfg_.token = kToken;
    cfg_.static_dir = (base_ / "web").string();
    cfg_.auth_delay_s = 0.05;
    cfg_.auth_delay_max_s = 1;
  }
  void TearDown() override {
    server_.reset();
    fs::remove_all(base_);
  }
  void start() {
    server_ = std::make_unique<HttpServer>(cfg_);
    server_->router().add("POST", "/api/v1/echo", Access::control, "echo a JSON body",
                          [](const Request& r) { return Response::json({{"got", json_body(r)}}); });
    server_->router().add("GET", "/api/v1/items/{id}", Access::read, "one item",
                          [](const Request& r) { return Response::json({{"id", r.params.at("id")}}); });
    server_->on_ws_message([this](ClientId c, std::string_view m, Scope) {
      server_->send_reply(c, Json{{"type", "reply"}, {"echo", std::string(m)}}.dump());
    });
    if (!fox_.empty()) server_->foxglove_channels(fox_);
    server_->start();
    port_ = server_->port();
    ASSERT_GT(port_, 0);
  }
  void expect_healthy() {
    const auto r = get(port_, "/healthz");
    EXPECT_EQ(r.status, 200);
  }
  std::vector<std::pair<std::string, std::string>> auth() const {
    return {{"Authorization", std::string("Bearer ") + kToken}};
  }
  std::optional<WsClientStats> stats(ClientId id) {
    for (const auto& s : server_->ws_clients())
      if (s.id == id) return s;
    return std::nullopt;
  }

  fs::path base_;
  HttpConfig cfg_;
  std::vector<FoxgloveChannel> fox_;
  std::unique_ptr<HttpServer> server_;
  int port_ = 0;
};

TEST_F(Server, Healthz) {
  start();
  const auto r = get(port_, "/healthz");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers.at("content-type"), "application/json");
  EXPECT_EQ(r.json(), (Json{{"status", "ok"}}));
}

TEST_F(Server, KeepAliveAndHead) {
  start();
  HttpConn c(port_);
  EXPECT_EQ(c.request("GET", "/healthz").status, 200);
  const auto h = c.request("HEAD", "/healthz");
  EXPECT_EQ(h.status, 200);
  EXPECT_TRUE(h.body.empty());
  EXPECT_EQ(h.headers.at("content-length"), "15");
  EXPECT_EQ(c.request("GET", "/api/v1/items/a%2Fb", "", auth()).json()["id"], "a/b");
}

TEST_F(Server, UnknownRouteIs404AndWrongMethodIs405) {
  start();
  HttpConn c(port_);
  auto r = c.request("GET", "/api/v1/nothing");
  EXPECT_EQ(r.status, 404);
  EXPECT_EQ(r.json()["error"], "not found");
  EXPECT_TRUE(r.json().contains("detail"));
  r = c.request("DELETE", "/api/v1/nothing");
  EXPECT_EQ(r.status, 404);
  r = c.request("POST", "/healthz");
  EXPECT_EQ(r.status, 405);
  EXPECT_EQ(r.headers.at("allow"), "GET, HEAD");
  EXPECT_EQ(r.json()["error"], "method not allowed");
  r = c.request("GET", "/ws");
  EXPECT_EQ(r.status, 426);
  EXPECT_EQ(c.request("GET", "/healthz").status, 200);  // the same connection goes on
}

TEST_F(Server, OversizedBodyIs413) {
  start();
  HttpConn c(port_);
  // Only the header: the limit is judged from Content-Length before any body byte.
  c.write_raw("POST /api/v1/echo HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer " + std::string(kToken) +
              "\r\nContent-Type: application/json\r\nContent-Length: " + std::to_string(cfg_.body_limit + 1) +
              "\r\n\r\n{");
  const auto r = c.read();
  EXPECT_EQ(r.status, 413);
  EXPECT_EQ(r.json()["error"], "payload too large");
  expect_healthy();
}

// Authentication before the body (issue 16): a request without the token, with a wrong one, or for
// no route is answered from its header alone: no body byte is read and no 100 Continue goes out,
// so unauthenticated clients cannot make the server buffer bodies. The connection ends after it.
TEST_F(Server, ARequestWithoutTheTokenIsRefusedBeforeItsBody) {
  cfg_.read_timeout_s = 60;  // were the body awaited, no answer would come for a minute
  start();
  const std::string big = std::to_string(cfg_.body_limit - 1);
  struct Case {
    const char* name;
    std::string header;
    int status;
  } cases[] = {
      {"no token", "POST /api/v1/echo HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: " + big + "\r\n\r\n", 401},
      {"no token, Expect: 100-continue",
       "POST /api/v1/echo HTTP/1.1\r\nHost: 127.0.0.1\r\nExpect: 100-continue\r\nContent-Length: " + big + "\r\n\r\n", 401},
      {"wrong token", "POST /api/v1/echo HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer wrong-token-0123456789\r\nContent-Length: " + big +
                          "\r\n\r\n", 401},
      {"no such route", "POST /api/v1/nothing HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: " + big + "\r\n\r\n", 404},
      {"wrong method", "PUT /api/v1/echo HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: " + big + "\r\n\r\n", 405},
  };
  for (const auto& c : cases) {
    HttpConn conn(port_);
    conn.write_raw(c.header + "{\"partial\": ");
    const auto t0 = Clock::now();
    const Reply r = conn.read();  // the first answer: a 100 Continue would come first and fail this
    EXPECT_EQ(r.status, c.status) << c.name;
    EXPECT_LT(seconds_since(t0), 5.0) << c.name;
    EXPECT_EQ(r.headers.count("connection") ? r.headers.at("connection") : "", "close") << c.name;
  }
  // with the token, the body is awaited and read as before (100 Continue first when asked)
  HttpConn conn(port_);
  conn.write_raw("POST /api/v1/echo HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer " + std::string(kToken) +
                 "\r\nExpect: 100-continue\r\nContent-Type: application/json\r\nContent-Length: 7\r\n\r\n");
  EXPECT_EQ(conn.read(true).status, 100);
  conn.write_raw("{\"a\":1}");
  const Reply ok = conn.read();
  EXPECT_EQ(ok.status, 200);
  EXPECT_EQ(ok.json()["got"]["a"], 1);
  expect_healthy();
}

TEST_F(Server, BodyAtTheLimitIsRead) {
  cfg_.body_limit = 4096;
  start();
  HttpConn c(port_);
  const std::string big = "\"" + std::string(4094, 'x') + "\"";
  EXPECT_EQ(c.request("POST", "/api/v1/echo", big, auth()).status, 200);
  EXPECT_EQ(c.request("POST", "/api/v1/echo", big + " ", auth()).status, 413);
  expect_healthy();
}

TEST_F(Server, MalformedJsonIs400) {
  start();
  HttpConn c(port_);
  auto r = c.request("POST", "/api/v1/echo", "{\"goal\": ", auth());
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(r.json()["error"], "malformed JSON");
  r = c.request("POST", "/api/v1/echo", "{\"goal\": 1}", auth());
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.json()["got"]["goal"], 1);
}

TEST_F(Server, GarbageIs400AndTheServerGoesOn) {
  start();
  {
    HttpConn c(port_);
    c.write_raw("NOT HTTP AT ALL\r\n\r\n");
    EXPECT_EQ(c.read().status, 400);
  }
  {
    HttpConn c(port_);
    c.write_raw("GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX: " + std::string(9000, 'a') + "\r\n\r\n");
    EXPECT_EQ(c.read().status, 431);
  }
  expect_healthy();
}

// An exception that escapes a handler into the I/O thread (here one that is not a std::exception,
// which the router's catch does not take) ends that connection, is handed to the owner's fault
// handler (which stops the robot) and counted; the thread and the server go on (issue 16).
TEST_F(Server, AThrowThatEscapesAHandlerEndsItsConnectionNotTheServer) {
  cfg_.threads = 1;  // the one I/O thread must survive it
  std::atomic<int> heard{0};
  std::string what;
  std::mutex m;
  server_ = std::make_unique<HttpServer>(cfg_);
  server_->router().add("GET", "/api/v1/boom", Access::read, "throws", [](const Request&) -> Response { throw 42; });
  server_->on_fault([&](const std::string& w) {
    std::lock_guard g(m);
    what = w;
    ++heard;
  });
  server_->start();
  port_ = server_->port();
  const std::uint64_t faults = thread_faults();
  for (int i = 0; i < 3; ++i) {
    HttpConn c(port_);
    try {
      c.request("GET", "/api/v1/boom", "", auth());
    } catch (const std::exception&) {  // the connection is cut: no answer
    }
    expect_healthy();
  }
  EXPECT_EQ(heard.load(), 3);
  EXPECT_EQ(thread_faults(), faults + 3);
  std::lock_guard g(m);
  EXPECT_EQ(what, "an exception that is not a std::exception");
}

// DNS rebinding (issue 16): a page of another site whose name resolves here reaches the server
// with that name in Host. Only IP literals, localhost, this machine's names and allowed_hosts pass.
TEST_F(Server, AHostOfAnotherNameIsRefused) {
  cfg_.allowed_hosts = {"robot.lan"};
  start();
  const auto status = [&](const std::string& host) {
    HttpConn c(port_);
    c.write_raw("GET /healthz HTTP/1.1\r\nHost: " + host + "\r\n\r\n");
    return c.read().status;
  };
  EXPECT_EQ(status("attacker.example"), 403);
  EXPECT_EQ(status("attacker.example:" + std::to_string(port_)), 403);
  EXPECT_EQ(status("127.0.0.1.attacker.example"), 403);
  EXPECT_EQ(status("127.0.0.1:" + std::to_string(port_)), 200);
  EXPECT_EQ(status("[::1]:" + std::to_string(port_)), 200);
  EXPECT_EQ(status("LocalHost"), 200);
  EXPECT_EQ(status("robot.lan:8080"), 200);
  char name[256] = {};
  ASSERT_EQ(::gethostname(name, sizeof name - 1), 0);
  EXPECT_EQ(status(name), 200);
  HttpConn c(port_);
  c.write_raw("GET /healthz HTTP/1.1\r\nHost: evil.example\r\n\r\n");
  const Reply r = c.read();
  EXPECT_NE(r.json()["detail"].get<std::string>().find("http.allowed_hosts"), std::string::npos) << r.body;
  // WebSocket upgrades too
  EXPECT_THROW({ WsClient rebound(port_, {{"Host", "attacker.example"}}); }, std::exception);
}

TEST_F(Server, NoResponseMayBeFramed) {
  start();
  for (const char* target : {"/healthz", "/index.html", "/api/v1/nothing"}) {
    const Reply r = get(port_, target);
    EXPECT_EQ(r.headers.at("x-frame-options"), "DENY") << target;
    EXPECT_EQ(r.headers.at("content-security-policy"), "frame-ancestors 'none'") << target;
  }
}

// Under open_read_routes an acting open route (the e-stop) must not be reachable by a page of
// another site: its form POST is a simple request that no preflight guards.
TEST_F(Server, AnOpenRouteThatActsRefusesOtherSites) {
  cfg_.open_read_routes = true;
  std::atomic<int> stops{0};
  server_ = std::make_unique<HttpServer>(cfg_);
  server_->router().add("POST", "/api/v1/estop", Access::read, "e-stop", [&](const Request&) {
    ++stops;
    return Response::json({{"ok", true}});
  });
  server_->start();
  port_ = server_->port();
  const std::string own = "http://127.0.0.1:" + std::to_string(port_);
  HttpConn c(port_);
  EXPECT_EQ(c.request("POST", "/api/v1/estop", "", {{"Origin", "https://attacker.example"}}).status, 403);
  EXPECT_EQ(c.request("POST", "/api/v1/estop", "", {{"Sec-Fetch-Site", "cross-site"}}).status, 403);
  EXPECT_EQ(stops.load(), 0);
  EXPECT_EQ(c.request("POST", "/api/v1/estop", "", {{"Host", "127.0.0.1:" + std::to_string(port_)}, {"Origin", own}, {"Sec-Fetch-Site", "same-origin"}}).status,
            200);
  EXPECT_EQ(c.request("POST", "/api/v1/estop", "").status, 200);  // curl, scripts: no Origin
  EXPECT_EQ(c.request("POST", "/api/v1/estop", "", {{"Origin", "https://attacker.example"}, {"Authorization", std::string("Bearer ") + kToken}}).status,
            200);  // with the token the origin does not matter
  EXPECT_EQ(stops.load(), 3);
}

TEST_F(Server, ConnectionsAndWebSocketClientsAreCapped) {
  cfg_.max_connections = 3;
  cfg_.max_ws_clients = 2;
  start();
  {
    HttpConn c1(port_), c2(port_), c3(port_);
    for (HttpConn* c : {&c1, &c2, &c3}) EXPECT_EQ(c->request("GET", "/healthz").status, 200);
    HttpConn c4(port_);  // one more: refused at once
    Reply r;
    try {
      r = c4.read();
    } catch (const std::exception&) {
    }
    EXPECT_EQ(r.status, 503);
  }
  ASSERT_TRUE(poll([&] { return get(port_, "/healthz").status == 200; }, 5s)) << "room again once they closed";
  WsClient a(port_), b(port_);
  EXPECT_THROW({ WsClient third(port_); }, std::exception);  // the third WebSocket client: 503
}

// Out of file descriptors, accept fails at once for every pending connection: the listener backs
// off instead of spinning a core (issue 16).
TEST_F(Server, AcceptFailuresBackOffInsteadOfSpinning) {
  cfg_.threads = 1;
  start();
  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_NOFILE, &old), 0);
  int open_fds = 0;
  for (const auto& e : fs::directory_iterator("/proc/self/fd")) (void)e, ++open_fds;
  rlimit low = old;
  low.rlim_cur = static_cast<rlim_t>(open_fds + 8);
  ASSERT_EQ(::setrlimit(RLIMIT_NOFILE, &low), 0);
  std::vector<int> clients;
  for (;;) {  // every descriptor left goes to a client; the server's accept then has none
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    if (fd < 0) break;
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<unsigned short>(port_));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
    clients.push_back(fd);
  }
  const auto cpu = [] {
    rusage u{};
    ::getrusage(RUSAGE_SELF, &u);
    return u.ru_utime.tv_sec + u.ru_stime.tv_sec + 1e-6 * (u.ru_utime.tv_usec + u.ru_stime.tv_usec);
  };
  const double c0 = cpu();
  std::this_thread::sleep_for(1s);
  const double used = cpu() - c0;
  for (int fd : clients) ::close(fd);
  ::setrlimit(RLIMIT_NOFILE, &old);
  EXPECT_LT(used, 0.3) << "CPU seconds in 1 s while accept fails";
  EXPECT_TRUE(poll([&] { return get(port_, "/healthz").status == 200; }, 5s)) << "serving again";
}

TEST_F(Server, TokenRequiredByDefault) {
  start();
  auto r = get(port_, "/metrics");
  EXPECT_EQ(r.status, 401);
  EXPECT_EQ(r.headers.at("www-authenticate"), "Bearer");
  EXPECT_EQ(r.json()["error"], "unauthorized");
  EXPECT_EQ(get(port_, "/api/v1/openapi.json").status, 401);
  EXPECT_EQ(get(port_, "/api/v1/items/1").status, 401);
  EXPECT_EQ(get(port_, "/metrics", true).status, 200);
  EXPECT_EQ(get(port_, "/").status, 200);  // static files are open
}

TEST_F(Server, OpenReadRoutes) {
  cfg_.open_read_routes = true;
  start();
  EXPECT_EQ(get(port_, "/metrics").status, 200);
  EXPECT_EQ(get(port_, "/api/v1/items/1").status, 200);
  HttpConn c(port_);
  EXPECT_EQ(c.request("POST", "/api/v1/echo", "{}").status, 401);  // control routes still need it
}

TEST_F(Server, WrongTokensAreSlowedDownWithoutBlockingOthers) {
  start();
  const std::vector<std::pair<std::string, std::string>> wrong = {{"Authorization", "Bearer nope"}};
  auto attempt = [&] {
    HttpConn c(port_);
    const auto t0 = Clock::now();
    EXPECT_EQ(c.request("GET", "/metrics", "", wrong).status, 401);
    return seconds_since(t0);
  };
  const double first = attempt();   // 0.05 s
  const double second = attempt();  // 0.1 s
  EXPECT_GE(first, 0.045);
  EXPECT_GE(second, 0.095);
  EXPECT_GT(second, first);
  attempt();  // 0.2 s
  // The fourth (0.4 s) waits on a timer: meanwhile the I/O threads answer others at once.
  auto slow = std::async(std::launch::async, attempt);
  const auto t0 = Clock::now();
  for (int i = 0; i < 5; ++i) expect_healthy();
  EXPECT_LT(seconds_since(t0), 0.3);
  EXPECT_GE(slow.get(), 0.39);
  // The right token resets the count.
  EXPECT_EQ(get(port_, "/metrics", true).status, 200);
  EXPECT_LT(attempt(), 0.095);
}

TEST_F(Server, StaticFilesAndTypes) {
  start();
  auto r = get(port_, "/");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers.at("content-type"), "text/html; charset=utf-8");
  EXPECT_NE(r.body.find("relnwm"), std::string::npos);
  EXPECT_EQ(get(port_, "/js/app.js").headers.at("content-type"), "text/javascript; charset=utf-8");
  EXPECT_EQ(get(port_, "/style.css").headers.at("content-type"), "text/css; charset=utf-8");
  EXPECT_EQ(get(port_, "/icon.svg").headers.at("content-type"), "image/svg+xml");
  EXPECT_EQ(get(port_, "/index.html?v=2").status, 200);
  EXPECT_EQ(get(port_, "/notes.txt").status, 404);
  EXPECT_EQ(get(port_, "/missing.js").status, 404);
  EXPECT_EQ(get(port_, "/missing.js").json()["error"], "not found");
}

TEST_F(Server, StaticFilesNeverLeaveTheRoot) {
  start();
  for (const char* target : {"/../CMakeLists.txt", "/../secret.html", "/%2e%2e/secret.html", "/%2e%2e/x",
                             "/a/../../secret.html", "/a/../../x", "/%2E%2E%2Fsecret.html", "/js/..%2f..%2fsecret.html",
                             "/link.html", "/..%5csecret.html", "//../secret.html", "/%00"}) {
    const auto r = get(port_, target);
    EXPECT_TRUE(r.status == 404 || r.status == 400) << target << " -> " << r.status;
    EXPECT_EQ(r.body.find("SECRET"), std::string::npos) << target;
    EXPECT_TRUE(r.json().contains("error")) << target;
  }
  expect_healthy();
}

TEST_F(Server, OpenApiListsEveryRoute) {
  start();
  const auto r = get(port_, "/api/v1/openapi.json", true);
  ASSERT_EQ(r.status, 200);
  const auto doc = r.json();
  for (const auto& route : server_->router().routes()) {
    std::string m = route.method;
    for (auto& ch : m) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    EXPECT_TRUE(doc["paths"].contains(route.pattern) && doc["paths"][route.pattern].contains(m))
        << route.method << " " << route.pattern;
  }
  EXPECT_TRUE(doc["paths"].contains("/api/v1/echo"));
}

TEST_F(Server, MetricsTextParses) {
  start();
  server_->metrics().counter("relnwm_test_events_total", "events of the test").inc(7);
  expect_healthy();
  get(port_, "/nothing");
  const auto r = get(port_, "/metrics", true);
  ASSERT_EQ(r.status, 200);
  EXPECT_EQ(r.headers.at("content-type"), "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(first_bad_prometheus_line(r.body), "");
  EXPECT_NE(r.body.find("relnwm_http_requests_total{code=\"2xx\"} "), std::string::npos);
  EXPECT_NE(r.body.find("relnwm_http_requests_total{code=\"4xx\"} 1\n"), std::string::npos) << r.body;
  EXPECT_NE(r.body.find("relnwm_ws_clients 0\n"), std::string::npos);
  EXPECT_NE(r.body.find("relnwm_ws_dropped_messages_total{channel=\"camera\"} 0\n"), std::string::npos);
  EXPECT_NE(r.body.find("relnwm_http_request_duration_seconds_bucket{le=\"+Inf\"}"), std::string::npos);
  EXPECT_NE(r.body.find("relnwm_test_events_total 7\n"), std::string::npos);
}

TEST_F(Server, WsAuthByFirstMessageThenCommands) {
  start();
  WsClient c(port_);
  c.send(Json{{"token", kToken}}.dump());
  const auto a = Json::parse(c.read().data);
  EXPECT_EQ(a["type"], "auth");
  EXPECT_EQ(a["ok"], true);
  c.send("{\"op\":\"ping\"}");
  const auto r = Json::parse(c.read().data);
  EXPECT_EQ(r["type"], "reply");
  EXPECT_EQ(r["echo"], "{\"op\":\"ping\"}");
}

TEST_F(Server, WsAuthByCookie) {
  start();
  WsClient c(port_, {{"Cookie", std::string("theme=dark; relnwm_token=") + kToken}});
  EXPECT_EQ(Json::parse(c.read().data)["type"], "auth");
  EXPECT_THROW(WsClient(port_, {{"Cookie", "relnwm_token=wrong"}}), beast::system_error);
}

TEST_F(Server, WsUnauthenticatedMessagesClose) {
  start();
  {
    WsClient c(port_);
    c.send("{\"op\":\"goal\"}");  // anything but the token message
    EXPECT_EQ(c.read_until_closed(), 1008);
  }
  {
    WsClient c(port_);
    c.send(Json{{"token", "wrong"}}.dump());
    EXPECT_EQ(c.read_until_closed(), 1008);
  }
  {
    WsClient c(port_);
    c.send("not json");
    EXPECT_EQ(c.read_until_closed(), 1008);
  }
  {  // an unauthenticated client gets no broadcasts
    WsClient c(port_);
    ASSERT_TRUE(poll([&] { return server_->ws_clients().size() == 1; }));
    server_->broadcast(Channel::state, "{\"s\":1}");
    c.send(Json{{"token", kToken}}.dump());
    EXPECT_EQ(Json::parse(c.read().data)["type"], "auth");
  }
  expect_healthy();
}

TEST_F(Server, WsOriginIsChecked) {
  start();
  try {
    WsClient c(port_, {{"Origin", "http://evil.example"}});
    FAIL() << "handshake accepted";
  } catch (const beast::system_error& e) {
    EXPECT_EQ(e.code(), websocket::error::upgrade_declined);
  }
  WsClient own(port_, {{"Origin", "http://127.0.0.1:" + std::to_string(port_)}});
  ASSERT_EQ(own.authenticate(kToken)["type"], "auth");
  WsClient script(port_);  // no Origin: a script, not a browser
  ASSERT_EQ(script.authenticate(kToken)["type"], "auth");
  expect_healthy();
}

TEST_F(Server, WsAllowListedOrigin) {
  cfg_.allowed_origins = {"http://operator.local:3000"};
  start();
  WsClient c(port_, {{"Origin", "http://operator.local:3000"}});
  ASSERT_EQ(c.authenticate(kToken)["type"], "auth");
}

// Keep-alive pings go through the session's write queue: with pings every 0.25 s while large and
// small messages stream, every message arrives whole (Beast's own pings could interleave with a
// write in flight), and a client that stops answering is closed after two idle periods. (0.1 s
// was too short on a loaded 2-core CI machine: the reader, behind 200 kB messages, answered the
// ping after more than two periods and was rightly cut.)
TEST_F(Server, WsKeepAlivePingsNeverCorruptMessages) {
  cfg_.ws_idle_timeout_s = 0.25;
  start();
  WsClient c(port_);
  ASSERT_EQ(c.authenticate(kToken)["type"], "auth");
  c.start_reader();
  for (int i = 0; i < 300; ++i) {
    const std::string pad((i % 3 == 0) ? 200000 : 10, 'x');
    server_->broadcast(i % 2 ? Channel::state : Channel::plan, Json{{"type", "m"}, {"i", i}, {"pad", pad}}.dump());
    if (i % 50 == 0) std::this_thread::sleep_for(100ms);  // let pings fall between and inside messages
  }
  std::this_thread::sleep_for(300ms);  // at least one ping after the stream
  server_->broadcast(Channel::state, Json{{"type", "m"}, {"i", 299}}.dump());
  ASSERT_TRUE(c.wait_for([](const auto& ms) { return !ms.empty() && Json::parse(ms.back().data).value("i", -1) >= 299; },
                         10s))
      << (c.closed() ? "the server cut the answering client" : "the last message never came");
  for (const auto& m : c.messages()) {
    const Json j = Json::parse(m.data, nullptr, false);
    ASSERT_FALSE(j.is_discarded()) << "a corrupted message";
  }
  EXPECT_GT(c.pings(), 0);
  WsClient silent(port_);  // authenticates, then never reads: no pongs
  ASSERT_EQ(silent.authenticate(kToken)["type"], "auth");
  ASSERT_TRUE(poll([&] { return server_->ws_clients().size() == 1; }, 5000ms)) << "the silent client is still connected";
  server_->broadcast(Channel::state, R"({"type":"m","i":1000})");  // the answering one is still served
  EXPECT_TRUE(c.wait_for([](const auto& ms) { return Json::parse(ms.back().data).value("i", -1) == 1000; }, 5000ms));
}

TEST_F(Server, WsReadOnlyViewersWithOpenReadRoutes) {
  cfg_.open_read_routes = true;
  start();
  WsClient viewer(port_);
  const Json hello = Json::parse(viewer.read().data);
  EXPECT_EQ(hello["type"], "auth");
  EXPECT_EQ(hello["ok"], false);
  EXPECT_EQ(hello["read_only"], true);
  viewer.send(R"({"type": "command", "op": "start"})");  // commands need the token: an error, not a close
  EXPECT_EQ(Json::parse(viewer.read().data)["error"], "read-only");
  server_->broadcast(Channel::state, R"({"type":"state","n":1})");
  EXPECT_EQ(Json::parse(viewer.read().data)["n"], 1);
  ASSERT_EQ(viewer.authenticate(kToken)["ok"], true);  // a token later upgrades it
  viewer.send("hello");
  EXPECT_EQ(Json::parse(viewer.read().data)["type"], "reply");
}

TEST_F(Server, WsWithoutOpenReadRoutesGetsNothingBeforeAuth) {
  start();
  WsClient c(port_);
  server_->broadcast(Channel::state, R"({"type":"state"})");
  c.send(R"({"type": "command"})");
  EXPECT_EQ(c.read_until_closed(), 1008);
}

// A raw WebSocket upgrade request (no client library's checks): the status the server answers.
int upgrade_status(int port, const std::string& target, Headers extra) {
  HttpConn c(port);
  Headers h = {{"Upgrade", "websocket"}, {"Connection", "Upgrade"}, {"Sec-WebSocket-Key", "dGhlIHNhbXBsZSBub25jZQ=="},
               {"Sec-WebSocket-Version", "13"}};
  h.insert(h.end(), extra.begin(), extra.end());
  return c.request("GET", target, "", h).status;
}

// The Foxglove WebSocket protocol at /foxglove (foxglove.websocket.v1, as its specification
// says): the subprotocol echoed, serverInfo then advertise, subscriptions by the client's ids,
// MessageData framing (op 1, u32 subscription id, u64 log time, little-endian), unsubscribe, error
// statuses; the token with the upgrade; /ws and /foxglove never see each other's messages.
TEST_F(Server, FoxgloveSubscribeFramingUnsubscribeAndErrors) {
  const std::string schema = R"({"type":"object","properties":{"n":{"type":"integer"}},"required":["n"]})";
  fox_ = {{"/a", "relnwm.A", schema}, {"/b", "relnwm.B", schema}};
  start();
  const Headers v1 = {{"Sec-WebSocket-Protocol", "foxglove.websocket.v1"}};
  EXPECT_EQ(upgrade_status(port_, "/foxglove?token=" + std::string(kToken), {}), 400) << "no subprotocol";
  EXPECT_EQ(upgrade_status(port_, "/foxglove", v1), 401) << "no token";
  EXPECT_EQ(upgrade_status(port_, "/foxglove?token=wrong-token-wrong-token", v1), 401);
  EXPECT_EQ(upgrade_status(port_, "/foxglove?token=" + std::string(kToken), v1), 101);
  EXPECT_EQ(get(port_, "/foxglove").status, 426);

  WsClient fox(port_, {{"Sec-WebSocket-Protocol", "json, foxglove.websocket.v1"}, {"Origin", "https://app.foxglove.dev"}},
               "/foxglove?token=" + std::string(kToken));
  EXPECT_EQ(fox.response()[beast::http::field::sec_websocket_protocol], "foxglove.websocket.v1");
  const Json info = Json::parse(fox.read().data);
  EXPECT_EQ(info["op"], "serverInfo");
  EXPECT_EQ(info["name"], "relnwm");
  EXPECT_TRUE(info["capabilities"].is_array() && info["capabilities"].empty());
  EXPECT_FALSE(info["sessionId"].get<std::string>().empty());
  const Json adv = Json::parse(fox.read().data);
  ASSERT_EQ(adv["op"], "advertise");
  ASSERT_EQ(adv["channels"].size(), 2u);
  EXPECT_EQ(adv["channels"][1]["id"], 2);
  EXPECT_EQ(adv["channels"][1]["topic"], "/b");
  EXPECT_EQ(adv["channels"][1]["encoding"], "json");
  EXPECT_EQ(adv["channels"][1]["schemaName"], "relnwm.B");
  EXPECT_EQ(adv["channels"][1]["schemaEncoding"], "jsonschema");
  EXPECT_EQ(adv["channels"][1]["schema"], schema);
  fox.start_reader();
  WsClient ui(port_);
  ASSERT_EQ(ui.authenticate(kToken)["ok"], true);
  ui.start_reader();

  EXPECT_FALSE(server_->foxglove_wanted(2));
  fox.send(R"({"op":"subscribe","subscriptions":[{"id":7,"channelId":2}]})");
  ASSERT_TRUE(poll([&] { return server_->foxglove_wanted(2); }));
  EXPECT_FALSE(server_->foxglove_wanted(1));
  const std::uint64_t ns = 1766300000123456789ull;
  server_->foxglove_publish(1, ns, std::make_shared<const FixedForms>(R"({"n":1})"));
  server_->foxglove_publish(2, ns, std::make_shared<const FixedForms>(R"({"n":2})"));
  server_->broadcast(Channel::state, R"({"type":"state"})");
  auto binaries = [](const std::vector<WsClient::Msg>& ms) {
    int n = 0;
    for (const auto& m : ms) n += m.binary;
    return n;
  };
  ASSERT_TRUE(fox.wait_for([&](const auto& ms) { return binaries(ms) >= 1; }));
  ASSERT_TRUE(ui.wait_for([](const auto& ms) { return !ms.empty(); }));
  std::this_thread::sleep_for(200ms);  // nothing else arrives
  std::string frame;
  for (const auto& m : fox.messages()) {
    if (m.binary) frame = m.data;
    EXPECT_TRUE(m.binary) << "a /ws broadcast reached the Foxglove client: " << m.data;
  }
  ASSERT_EQ(binaries(fox.messages()), 1) << "only the subscribed channel";
  ASSERT_EQ(frame.size(), 13u + 7);
  auto le = [&](std::size_t at, int bytes) {
    std::uint64_t v = 0;
    for (int b = bytes - 1; b >= 0; --b) v = v << 8 | static_cast<std::uint8_t>(frame[at + b]);
    return v;
  };
  EXPECT_EQ(static_cast<std::uint8_t>(frame[0]), 0x01);
  EXPECT_EQ(le(1, 4), 7u);
  EXPECT_EQ(le(5, 8), ns);
  EXPECT_EQ(frame.substr(13), R"({"n":2})");
  for (const auto& m : ui.messages()) EXPECT_FALSE(m.binary) << "a Foxglove message reached the /ws client";

  // errors are statuses, the connection stays
  auto statuses = [](const std::vector<WsClient::Msg>& ms) {
    std::vector<Json> out;
    for (const auto& m : ms)
      if (!m.binary && Json::parse(m.data).value("op", "") == "status") out.push_back(Json::parse(m.data));
    return out;
  };
  fox.send(R"({"op":"subscribe","subscriptions":[{"id":8,"channelId":9},{"id":7,"channelId":1}]})");
  fox.send(R"({"op":"advertise","channels":[]})");
  fox.send("not json");
  ASSERT_TRUE(fox.wait_for([&](const auto& ms) { return statuses(ms).size() >= 4; }));
  for (const auto& st : statuses(fox.messages())) EXPECT_EQ(st["level"], 2) << st.dump();
  EXPECT_FALSE(server_->foxglove_wanted(1)) << "subscription id 7 is taken";
  fox.send(R"({"op":"unsubscribe","subscriptionIds":[7]})");
  ASSERT_TRUE(poll([&] { return !server_->foxglove_wanted(2); }));
  const auto stats = server_->ws_clients();
  ASSERT_EQ(stats.size(), 2u);
  EXPECT_EQ(stats[0].foxglove + stats[1].foxglove, 1);

  // the newer name of the subprotocol is echoed as offered; a Bearer header is a token too
  WsClient sdk(port_, {{"Sec-WebSocket-Protocol", "foxglove.sdk.v1"}, {"Authorization", std::string("Bearer ") + kToken}},
               "/foxglove");
  EXPECT_EQ(sdk.response()[beast::http::field::sec_websocket_protocol], "foxglove.sdk.v1");
  EXPECT_EQ(Json::parse(sdk.read().data)["op"], "serverInfo");
}

TEST_F(Server, WsBroadcastReachesEveryClient) {
  start();
  WsClient a(port_), b(port_);
  ASSERT_EQ(a.authenticate(kToken)["type"], "auth");
  ASSERT_EQ(b.authenticate(kToken)["type"], "auth");
  a.start_reader();
  b.start_reader();
  ASSERT_TRUE(poll([&] {
    const auto s = server_->ws_clients();
    return s.size() == 2 && s[0].authenticated && s[1].authenticated;
  }));
  server_->broadcast(Channel::state, "{\"mode\":\"idle\"}");
  server_->broadcast(Channel::camera, std::string("\xff\xd8jpeg", 6));
  for (WsClient* c : {&a, &b}) {
    ASSERT_TRUE(c->wait_for([](const auto& m) { return m.size() >= 2; }));
    const auto m = c->messages();
    bool text = false, binary = false;
    for (const auto& x : m) {
      if (!x.binary && x.data == "{\"mode\":\"idle\"}") text = true;
      if (x.binary && x.data == std::string("\xff\xd8jpeg", 6)) binary = true;
    }
    EXPECT_TRUE(text && binary);
  }
}

TEST_F(Server, WsPausedClientNeitherDelaysOthersNorGrows) {
  start();
  WsClient paused(port_), fast(port_);
  ASSERT_EQ(paused.authenticate(kToken)["type"], "auth");  // and then never reads again
  ASSERT_EQ(fast.authenticate(kToken)["type"], "auth");
  fast.start_reader();
  ASSERT_TRUE(poll([&] { return server_->ws_clients().size() == 2; }));
  ClientId paused_id = 0;
  {
    const auto before = server_->ws_clients();
    paused_id = before[0].id < before[1].id ? before[0].id : before[1].id;  // connected first
  }
  constexpr int kFrames = 120;
  const std::size_t frame = 256 * 1024;  // 30 MB in all: far more than the socket buffers hold
  const auto t0 = Clock::now();
  for (int i = 0; i < kFrames; ++i) {
    std::string jpeg(frame, static_cast<char>('a' + i % 26));
    jpeg.replace(0, std::to_string(i).size() + 1, std::to_string(i) + ":");
    server_->broadcast(Channel::camera, std::move(jpeg));
    server_->broadcast(Channel::state, "{\"i\":" + std::to_string(i) + "}");
    // both of this round's messages reached the fast client before the next round: otherwise its
    // own newest-wins state slot may rightly replace a state not yet written (seen once in CI)
    ASSERT_TRUE(fast.wait_for([&](const auto& m) {
      bool camera = false, state = false;
      for (auto it = m.rbegin(); it != m.rend() && !(camera && state); ++it) {
        if (it->binary && !camera) camera = it->data.rfind(std::to_string(i) + ":", 0) == 0;
        if (!it->binary && !state) state = it->data == "{\"i\":" + std::to_string(i) + "}";
      }
      return camera && state;
    })) << "frame " << i;
  }
  EXPECT_LT(seconds_since(t0), 10.0);
  const auto s = stats(paused_id);
  ASSERT_TRUE(s);
  EXPECT_LE(s->queued_messages, 2u);  // at most one camera frame and one state pending
  EXPECT_LE(s->queued_bytes, frame + 64);
  EXPECT_GT(s->dropped_messages, 0u);
  EXPECT_LT(s->sent_messages, static_cast<std::uint64_t>(2 * kFrames));
  const auto f = server_->ws_clients();
  for (const auto& x : f)
    if (x.id != paused_id) {
      EXPECT_EQ(x.dropped_messages, 0u);
    }
  const auto m = get(port_, "/metrics", true).body;
  EXPECT_EQ(m.find("relnwm_ws_dropped_messages_total{channel=\"camera\"} 0\n"), std::string::npos);
}

TEST_F(Server, WsRepliesAreLosslessAndOrdered) {
  start();
  WsClient c(port_);
  ASSERT_EQ(c.authenticate(kToken)["type"], "auth");
  c.start_reader();
  constexpr int kN = 100;
  std::thread noise([&] {
    for (int i = 0; i < 200; ++i) server_->broadcast(Channel::plan, "{\"plan\":" + std::to_string(i) + "}");
  });
  for (int i = 0; i < kN; ++i) c.send("{\"n\":" + std::to_string(i) + "}");
  noise.join();
  auto replies = [](const std::vector<WsClient::Msg>& m) {
    std::vector<std::string> out;
    for (const auto& x : m) {
      const auto j = Json::parse(x.data);
      if (j.value("type", "") == "reply") out.push_back(j["echo"]);
    }
    return out;
  };
  ASSERT_TRUE(c.wait_for([&](const auto& m) { return replies(m).size() >= kN; }));
  const auto r = replies(c.messages());
  ASSERT_EQ(r.size(), static_cast<std::size_t>(kN));
  for (int i = 0; i < kN; ++i) EXPECT_EQ(r[i], "{\"n\":" + std::to_string(i) + "}");
}

TEST_F(Server, WsReplyOverflowClosesOnlyThatClient) {
  cfg_.ws_reply_queue_max = 4;
  start();
  WsClient paused(port_), other(port_);
  ASSERT_EQ(paused.authenticate(kToken)["type"], "auth");
  ASSERT_EQ(other.authenticate(kToken)["type"], "auth");
  ASSERT_TRUE(poll([&] { return server_->ws_clients().size() == 2; }));
  const auto all = server_->ws_clients();
  const ClientId paused_id = std::min(all[0].id, all[1].id);
  const std::string big(256 * 1024, 'r');
  for (int i = 0; i < 200 && server_->send_reply(paused_id, big); ++i) {
  }
  ASSERT_TRUE(poll([&] { return !stats(paused_id); }, 10000ms)) << "the paused client was not closed";
  other.send("{\"still\":\"here\"}");
  EXPECT_EQ(Json::parse(other.read().data)["type"], "reply");
  EXPECT_NE(get(port_, "/metrics", true).body.find("relnwm_ws_reply_overflow_total 1\n"), std::string::npos);
}

TEST_F(Server, StopClosesClientsGracefully) {
  start();
  WsClient c(port_);
  ASSERT_EQ(c.authenticate(kToken)["type"], "auth");
  HttpConn idle(port_);
  EXPECT_EQ(idle.request("GET", "/healthz").status, 200);  // then idles on keep-alive
  auto closed = std::async(std::launch::async, [&] { return c.read_until_closed(); });
  const auto t0 = Clock::now();
  server_->stop();
  EXPECT_LT(seconds_since(t0), 2.0);
  EXPECT_EQ(closed.get(), 1001);
  EXPECT_THROW(HttpConn{port_}.request("GET", "/healthz"), beast::system_error);
}

}  // namespace
}  // namespace relnwm::server::http
