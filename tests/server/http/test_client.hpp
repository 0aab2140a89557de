// Real HTTP/1.1 and WebSocket clients (Beast, blocking) for the tests that talk to a real server
// over loopback: the HTTP core's tests and the `relnwm serve` integration tests.
#pragma once
#include <sys/socket.h>

#include <utility>  // before Boost.Asio 1.74 (std::exchange in C++20 mode)

#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

namespace relnwm::test {

namespace beast = boost::beast;
namespace bhttp = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;
using Headers = std::vector<std::pair<std::string, std::string>>;

struct Reply {
  int status = 0;
  std::string body;
  std::map<std::string, std::string> headers;  // lower-case names
  Json json() const { return Json::parse(body); }
};

/// One keep-alive HTTP/1.1 connection.
class HttpConn {
 public:
  explicit HttpConn(int port) : socket_(ioc_) { socket_.connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(port)}); }

  Reply request(const std::string& method, const std::string& target, const std::string& body = "",
                std::vector<std::pair<std::string, std::string>> headers = {}) {
    bhttp::request<bhttp::string_body> req;
    req.method_string(method);
    req.target(target);
    req.version(11);
    req.set(bhttp::field::host, "127.0.0.1");
    for (auto& [k, v] : headers) req.set(k, v);
    req.body() = body;
    req.prepare_payload();
    bhttp::write(socket_, req);
    return read(method == "HEAD");
  }

  void write_raw(const std::string& bytes) { net::write(socket_, net::buffer(bytes)); }

  Reply read(bool head = false) {
    bhttp::response_parser<bhttp::string_body> p;
    p.body_limit(boost::none);
    p.skip(head);
    bhttp::read(socket_, buffer_, p);
    Reply r;
    r.status = static_cast<int>(p.get().result_int());
    r.body = p.get().body();
    for (const auto& f : p.get()) {
      std::string n(f.name_string());
      for (auto& c : n) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      r.headers[n] = std::string(f.value());
    }
    return r;
  }

 private:
  net::io_context ioc_;
  tcp::socket socket_;
  beast::flat_buffer buffer_;
};

/// One GET on a fresh connection, with `Authorization: Bearer token` unless token is empty.
inline Reply get(int port, const std::string& target, const std::string& token = "") {
  HttpConn c(port);
  return c.request("GET", target, "", token.empty() ? Headers{} : Headers{{"Authorization", "Bearer " + token}});
}

inline double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

/// A WebSocket client; start_reader() collects messages on a thread, otherwise it reads on demand
/// (or not at all: a paused client).
class WsClient {
 public:
  struct Msg {
    std::string data;
    bool binary = false;
    Clock::time_point at{};  // when the reader got it (start_reader)
  };

  WsClient(int port, std::vector<std::pair<std::string, std::string>> headers = {}, const std::string& target = "/ws") : ws_(ioc_) {
    beast::get_lowest_layer(ws_).connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(port)});
    ws_.set_option(websocket::stream_base::decorator([headers](websocket::request_type& req) {
      for (const auto& [k, v] : headers) req.set(k, v);
    }));
    ws_.read_message_max(64 * 1024 * 1024);
    ws_.control_callback([this](websocket::frame_type kind, beast::string_view) {
      if (kind == websocket::frame_type::ping) ++pings_;
    });
    ws_.handshake(response_, "127.0.0.1:" + std::to_string(port), target);
  }
  ~WsClient() {
    ::shutdown(beast::get_lowest_layer(ws_).socket().native_handle(), SHUT_RDWR);
    if (reader_.joinable()) reader_.join();
  }

  void send(const std::string& text) {
    ws_.text(true);
    ws_.write(net::buffer(text));
  }
  Msg read() {
    beast::flat_buffer b;
    ws_.read(b);
    return {beast::buffers_to_string(b.data()), ws_.got_binary()};
  }
  /// Reads until the server closes; the close code (0: the connection ended without one).
  int read_until_closed() {
    try {
      for (;;) read();
    } catch (const beast::system_error& e) {
      return e.code() == websocket::error::closed ? static_cast<int>(ws_.reason().code) : 0;
    }
  }
  /// Sends {"token": token}; the server's answer (the auth message, or throws when it closed).
  Json authenticate(const std::string& token) {
    send(Json{{"token", token}}.dump());
    for (;;) {  // a server may interleave broadcasts only after auth, so the first text is the answer
      const auto m = read();
      if (!m.binary) return Json::parse(m.data);
    }
  }

  void start_reader() {
    reader_ = std::thread([this] {
      try {
        for (;;) {
          auto m = read();
          m.at = Clock::now();
          std::lock_guard lock(mutex_);
          msgs_.push_back(std::move(m));
          cv_.notify_all();
        }
      } catch (const std::exception&) {
        std::lock_guard lock(mutex_);
        done_ = true;
        cv_.notify_all();
      }
    });
  }
  /// Waits (polling on a condition variable, no fixed sleep) until pred(messages) holds.
  bool wait_for(const std::function<bool(const std::vector<Msg>&)>& pred, std::chrono::milliseconds timeout = 5000ms) {
    std::unique_lock lock(mutex_);
    return cv_.wait_for(lock, timeout, [&] { return pred(msgs_) || done_; }) && pred(msgs_);
  }
  std::vector<Msg> messages() {
    std::lock_guard lock(mutex_);
    return msgs_;
  }
  /// Whether the reader has ended (the server closed or cut the connection).
  bool closed() {
    std::lock_guard lock(mutex_);
    return done_;
  }
  const websocket::response_type& response() const { return response_; }
  /// Pings received (answered by Beast while reading).
  int pings() const { return pings_.load(); }

 private:
  net::io_context ioc_;
  websocket::stream<beast::tcp_stream> ws_;
  websocket::response_type response_;
  std::thread reader_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::vector<Msg> msgs_;
  bool done_ = false;
  std::atomic<int> pings_{0};
};

template <class Pred>
inline bool poll(Pred pred, std::chrono::milliseconds timeout = 5000ms) {
  const auto end = Clock::now() + timeout;
  while (Clock::now() < end) {
    if (pred()) return true;
    std::this_thread::yield();
  }
  return pred();
}

}  // namespace relnwm::test
