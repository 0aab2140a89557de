// The Beast side of HttpServer: listener, HTTP sessions, WebSocket sessions (facts §3.2, §3.3).
// Every connection lives on its own strand; cross-thread entry (broadcast, send_reply, stop) posts
// to that strand. Nothing here blocks an I/O thread: auth delays are timers.
#include "server/http/server.hpp"

#include <array>
#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#if RELNWM_WITH_TLS
#include <boost/asio/ssl.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket/ssl.hpp>
#endif
#include <chrono>
#include <condition_variable>
#include <deque>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <thread>
#include <unistd.h>

#include "engine/core/error.hpp"
#include "engine/core/fault_barrier.hpp"
#include "engine/core/log.hpp"
#include "server/http/auth.hpp"
#include "server/http/openapi.hpp"
#include "server/http/pacer.hpp"
#include "server/http/static_files.hpp"

namespace relnwm::server::http {

namespace beast = boost::beast;
namespace bhttp = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

FixedForms::FixedForms(std::vector<std::shared_ptr<const std::string>> forms) : forms_(std::move(forms)) {
  if (forms_.empty()) throw Error("FixedForms: no form");
}
FixedForms::FixedForms(std::string only) : forms_{std::make_shared<const std::string>(std::move(only))} {}
std::shared_ptr<const std::string> FixedForms::form(int level) const {
  return forms_[static_cast<std::size_t>(std::clamp(level, 0, static_cast<int>(forms_.size()) - 1))];
}

std::string_view channel_name(Channel c) {
  switch (c) {
    case Channel::camera: return "camera";
    case Channel::plan: return "plan";
    case Channel::state: return "state";
  }
  return "?";
}

namespace {

std::chrono::steady_clock::duration seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(s));
}

std::string_view sv(beast::string_view s) { return {s.data(), s.size()}; }

bool origin_allowed(std::string_view origin, std::string_view host, const std::vector<std::string>& allowed) {
  for (const auto& a : allowed)
    if (a == origin) return true;
  if (host.empty()) return false;
  return origin == "http://" + std::string(host) || origin == "https://" + std::string(host);
}

// The host part of a Host header value, lower-case, without the port ("[::1]:80" -> "::1").
std::string host_name(std::string_view host) {
  std::string h;
  if (!host.empty() && host.front() == '[') {
    const auto end = host.find(']');
    h = std::string(host.substr(1, end == std::string_view::npos ? std::string_view::npos : end - 1));
  } else {
    const auto colon = host.find(':');
    h = std::string(colon != std::string_view::npos && host.find(':', colon + 1) == std::string_view::npos ? host.substr(0, colon) : host);
  }
  for (auto& c : h) c = static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
  if (!h.empty() && h.back() == '.') h.pop_back();
  return h;
}

// This machine's names as a browser may reach it: localhost, the host name and its .local (mDNS) form.
std::vector<std::string> own_host_names(const std::vector<std::string>& extra) {
  std::vector<std::string> names = {"localhost"};
  char buf[256] = {};
  if (::gethostname(buf, sizeof buf - 1) == 0 && buf[0]) {
    const std::string n = host_name(buf);
    names.push_back(n);
    names.push_back(n + ".local");
    if (const auto dot = n.find('.'); dot != std::string::npos) names.push_back(n.substr(0, dot));
  }
  for (const auto& e : extra) names.push_back(host_name(e));
  return names;
}

struct SessionBase {
  virtual ~SessionBase() = default;
  virtual void shutdown() = 0;  // from any thread
};

// A WebSocket session as the server's tables see it, whatever its stream (TCP or TLS).
struct WsBase : SessionBase {
  virtual ClientId id() const = 0;
  virtual void post_broadcast(int channel, std::shared_ptr<const StreamMessage> message) = 0;
  virtual void post_publish(int channel, std::uint64_t log_time_ns, std::shared_ptr<const StreamMessage> message) = 0;
  virtual bool foxglove() const = 0;
  virtual void post_reply(std::shared_ptr<const std::string> data) = 0;
  virtual WsClientStats stats() const = 0;
};

#if RELNWM_WITH_TLS
using TlsStream = beast::ssl_stream<beast::tcp_stream>;
#endif
template <class Stream>
constexpr bool is_tls() {
#if RELNWM_WITH_TLS
  return std::is_same_v<Stream, TlsStream>;
#else
  return false;
#endif
}

}  // namespace

struct Listener;

struct HttpServer::Impl {
  explicit Impl(HttpConfig c)
      : cfg(std::move(c)),
        host_names(own_host_names(cfg.allowed_hosts)),
        token(cfg.token.empty() ? random_token() : cfg.token),
        throttle(seconds(cfg.auth_delay_s), seconds(cfg.auth_delay_max_s)) {
    if (!cfg.view_token.empty() && constant_time_equal(cfg.view_token, token))
      throw Error("http.view_token: must differ from the control token");
    static constexpr const char* classes[] = {"1xx", "2xx", "3xx", "4xx", "5xx"};
    for (int i = 0; i < 5; ++i)
      by_class[i] = &metrics.counter("relnwm_http_requests_total", "HTTP responses by status class",
                                     std::string("code=\"") + classes[i] + "\"");
    duration = &metrics.histogram("relnwm_http_request_duration_seconds", "time from request header to response",
                                  {0.001, 0.005, 0.01, 0.05, 0.1, 0.5, 1, 5});
    ws_gauge = &metrics.gauge("relnwm_ws_clients", "connected WebSocket clients");
    for (int c = 0; c < kChannels; ++c)
      dropped[c] = &metrics.counter("relnwm_ws_dropped_messages_total",
                                    "broadcast messages replaced by a newer one before a client was sent them",
                                    "channel=\"" + std::string(channel_name(static_cast<Channel>(c))) + "\"");
    overflow = &metrics.counter("relnwm_ws_reply_overflow_total", "WebSocket clients closed for a full reply queue");
    auth_failures = &metrics.counter("relnwm_auth_failures_total", "failed authentications (HTTP and WebSocket)");
  }

  bool needs_token(Access a) const { return a == Access::control || (a == Access::read && !cfg.open_read_routes); }
  // What a presented token allows (compared in constant time): control, view, or nothing.
  std::optional<Scope> scope_of(std::string_view presented) const {
    if (constant_time_equal(presented, token)) return Scope::control;
    if (!cfg.view_token.empty() && constant_time_equal(presented, cfg.view_token)) return Scope::view;
    return std::nullopt;
  }
  // ... of an Authorization header value (Bearer).
  std::optional<Scope> presented_scope(std::string_view authorization) const {
    const auto presented = bearer_token(authorization);
    return presented ? scope_of(*presented) : std::nullopt;
  }
  // Whether a route of `access` lets a client in with `scope` (none: no valid token).
  bool allows(Access a, std::optional<Scope> scope) const {
    if (a == Access::control) return scope == Scope::control;
    return !needs_token(a) || scope.has_value();
  }

  // DNS rebinding: a page of another site whose name resolves to this machine reaches the server
  // with its own name in Host. IP literals, localhost, this machine's names and allowed_hosts pass;
  // a request without Host (HTTP/1.0, non-browsers) too.
  bool host_allowed(std::string_view host) const {
    if (host.empty()) return true;
    const std::string h = host_name(host);
    beast::error_code ec;
    net::ip::make_address(h, ec);
    if (!ec) return true;
    for (const auto& n : host_names)
      if (n == "*" || n == h) return true;
    return false;
  }
  std::size_t session_count() const {
    std::lock_guard lock(mutex);
    return sessions.size();
  }
  std::size_t ws_count() const {
    std::lock_guard lock(mutex);
    return ws.size();
  }

  void add_session(std::uint64_t id, std::weak_ptr<SessionBase> s) {
    std::lock_guard lock(mutex);
    sessions[id] = std::move(s);
  }
  void remove_session(std::uint64_t id) {
    {
      std::lock_guard lock(mutex);
      sessions.erase(id);
      ws.erase(id);
    }
    cv.notify_all();
  }
  void add_ws(ClientId id, std::weak_ptr<WsBase> s) {
    std::lock_guard lock(mutex);
    ws[id] = std::move(s);
  }
  std::vector<std::shared_ptr<WsBase>> ws_snapshot() const {
    std::vector<std::shared_ptr<WsBase>> out;
    std::lock_guard lock(mutex);
    for (const auto& [id, w] : ws)
      if (auto s = w.lock()) out.push_back(std::move(s));
    return out;
  }

  HttpConfig cfg;
  std::vector<std::string> host_names;  // own_host_names(cfg.allowed_hosts)
  std::string token;
  Router router;
  MetricsRegistry metrics;
  std::function<void(ClientId, std::string_view, Scope)> ws_handler;
  std::vector<FoxgloveChannel> fox_channels;               // /foxglove's, ids = index + 1
  std::vector<std::unique_ptr<std::atomic<int>>> fox_wanted;  // subscriptions per channel
  std::string fox_session = random_token().substr(0, 16);  // serverInfo.sessionId: new per start
  std::function<void(ClientId)> ws_close_handler;
  AuthThrottle throttle;
  Counter* by_class[5];
  Histogram* duration;
  Gauge* ws_gauge;
  Counter* dropped[kChannels];
  Counter* overflow;
  Counter* auth_failures;

  mutable std::mutex mutex;
  std::condition_variable cv;
  std::map<std::uint64_t, std::weak_ptr<SessionBase>> sessions;  // every connection
  std::map<ClientId, std::weak_ptr<WsBase>> ws;                   // the WebSocket ones
#if RELNWM_WITH_TLS
  std::unique_ptr<net::ssl::context> tls;  // set when the config names a certificate
#endif
  std::atomic<std::uint64_t> next_id{1};
  std::atomic<bool> stopping{false};
  bool started = false, stopped = false;
  int bound_port = 0;
  std::vector<std::thread> threads;
  std::function<void(const std::string&)> fault_handler;
  // Last: destroyed first, so that handlers it still holds can reach the members above.
  net::io_context ioc;
  std::shared_ptr<Listener> listener;
};

namespace {

using Impl = HttpServer::Impl;

Response handle_static(const Impl& impl, const Request& req) {
  if (impl.cfg.static_dir.empty()) return Response::error(404, "not found", req.path);
  const auto found = resolve_static(impl.cfg.static_dir, req.path);
  if (found.result == StaticLookup::Result::bad_request) return Response::error(400, "bad path", req.path);
  if (found.result != StaticLookup::Result::found) return Response::error(404, "not found", req.path);
  std::ifstream in(found.file, std::ios::binary);
  if (!in) return Response::error(404, "not found", req.path);
  std::ostringstream s;
  s << in.rdbuf();
  Response r = Response::text(s.str(), found.content_type);
  r.headers.emplace_back("Cache-Control", "no-cache");
  return r;
}

// ---- WebSocket session ----------------------------------------------------------------------

template <class Stream>
class WsSession : public WsBase, public std::enable_shared_from_this<WsSession<Stream>> {
 public:
  // `subprotocol`: empty for /ws, the Foxglove one the client offered for /foxglove.
  WsSession(Impl& impl, Stream&& stream, std::string remote, bool authed, Scope scope, std::string subprotocol = {})
      : impl_(impl), ws_(std::move(stream)), auth_timer_(ws_.get_executor()), delay_timer_(ws_.get_executor()),
        close_timer_(ws_.get_executor()), ping_timer_(ws_.get_executor()), probe_timer_(ws_.get_executor()), id_(impl.next_id++),
        remote_(std::move(remote)),
        authed_(authed), scope_(scope), subprotocol_(std::move(subprotocol)), fox_(!subprotocol_.empty()),
        slots_(fox_ ? impl.fox_channels.size() : kChannels), subs_(fox_ ? impl.fox_channels.size() : 0),
        pacer_(PacerConfig{.max_delay_s = impl.cfg.ws_max_delay_s, .period_s = impl.cfg.ws_level_period_s, .levels = kLevels}) {
    authed_stat_ = authed;
  }
  ~WsSession() override {
    for (std::size_t c = 0; c < subs_.size(); ++c)
      if (subs_[c]) --*impl_.fox_wanted[c];
    impl_.ws_gauge->add(-1);
    impl_.remove_session(id_);
    if (impl_.ws_close_handler) {
      try {
        impl_.ws_close_handler(id_);
      } catch (...) {  // a destructor: the owner's handler must not throw; the server goes on
      }
    }
  }

  ClientId id() const override { return id_; }
  bool foxglove() const override { return fox_; }
  net::any_io_executor executor() { return ws_.get_executor(); }

  template <class Req>
  void run(Req req) {
    impl_.add_session(id_, this->weak_from_this());
    impl_.add_ws(id_, std::static_pointer_cast<WsBase>(this->shared_from_this()));
    impl_.ws_gauge->add(1);
    beast::get_lowest_layer(ws_).expires_never();
    // Keep-alive is ours: a ping every ws_idle_timeout_s sent through the write queue between
    // messages, and a peer not heard from (any frame, pongs included) for two periods is cut.
    // Beast 1.74's keep_alive_pings can interleave its ping with a write in flight and corrupt the
    // stream (boostorg/beast#2692; Chromium then reports a masked frame), and its idle timeout
    // without them restarts only when a whole message arrives (a viewer that only listens would
    // be closed).
    websocket::stream_base::timeout t;
    t.handshake_timeout = seconds(impl_.cfg.header_timeout_s);
    t.idle_timeout = websocket::stream_base::none();
    t.keep_alive_pings = false;
    ws_.set_option(t);
    // Every frame is a sign of life; the pong of a probe (a ping carrying "p<id>", sent after each
    // broadcast) says the viewer has everything up to that broadcast: the pacer's measure of its link.
    ws_.control_callback([this](websocket::frame_type kind, beast::string_view payload) {
      heard_ = std::chrono::steady_clock::now();
      if (kind != websocket::frame_type::pong || payload.size() < 2 || payload[0] != 'p') return;
      std::uint64_t id = 0;
      for (std::size_t i = 1; i < payload.size(); ++i) {
        if (payload[i] < '0' || payload[i] > '9') return;
        id = id * 10 + static_cast<std::uint64_t>(payload[i] - '0');
      }
      // not from inside the callback: the stream is in the middle of a read
      net::post(ws_.get_executor(), [self = this->shared_from_this(), id] {
        self->pacer_.acked(id, std::chrono::steady_clock::now());
        self->pacer_stats();
        self->do_write();
      });
    });
    ws_.set_option(websocket::stream_base::decorator([sub = subprotocol_](websocket::response_type& res) {
      res.set(bhttp::field::server, "relnwm");
      if (!sub.empty()) res.set(bhttp::field::sec_websocket_protocol, sub);
    }));
    ws_.read_message_max(impl_.cfg.ws_message_max);
    ws_.async_accept(req, beast::bind_front_handler(&WsSession::on_accept, this->shared_from_this()));
  }

  void shutdown() override {
    net::post(ws_.get_executor(), [self = this->shared_from_this()] {
      self->close(websocket::close_code::going_away, "server shutting down");
    });
  }

  void post_broadcast(int channel, std::shared_ptr<const StreamMessage> message) override {
    net::post(ws_.get_executor(), [self = this->shared_from_this(), channel, message = std::move(message)]() mutable {
      self->queue_broadcast(channel, std::move(message));
    });
  }
  void post_publish(int channel, std::uint64_t log_time_ns, std::shared_ptr<const StreamMessage> message) override {
    net::post(ws_.get_executor(), [self = this->shared_from_this(), channel, log_time_ns, message = std::move(message)]() mutable {
      if (self->subs_[static_cast<std::size_t>(channel)]) self->queue_broadcast(channel, std::move(message), log_time_ns);
    });
  }
  void post_reply(std::shared_ptr<const std::string> data) override {
    net::post(ws_.get_executor(), [self = this->shared_from_this(), data = std::move(data)]() mutable {
      self->queue_reply(std::move(data));
    });
  }

  WsClientStats stats() const override {
    return {id_,          authed_stat_.load(), fox_,         queued_msgs_.load(), queued_bytes_.load(), sent_.load(),
            dropped_.load(), level_stat_.load(), inflight_stat_.load(), rate_stat_.load()};
  }

 private:
  struct Out {
    std::shared_ptr<const std::string> data;
    bool binary = false;
  };
  struct Pending {  // a broadcast waiting in its channel's slot
    std::shared_ptr<const StreamMessage> message;
    std::size_t bytes = 0;  // of its full form (the queue statistics)
    std::uint64_t log_time_ns = 0;  // Foxglove's
  };

  void pacer_stats() {
    level_stat_ = pacer_.level();
    inflight_stat_ = pacer_.inflight_bytes();
    rate_stat_ = pacer_.rate(std::chrono::steady_clock::now());
  }

  void on_accept(beast::error_code ec) {
    if (ec) return;
    accepted_ = true;
    arm_ping();
    if (closing_) return send_close();  // stop() came during the handshake
    if (fox_) {  // authenticated at the upgrade; the protocol opens with serverInfo and advertise
      send_foxglove(Json{{"op", "serverInfo"},
                         {"name", "relnwm"},
                         {"capabilities", Json::array()},
                         {"supportedEncodings", Json::array()},
                         {"metadata", {{"scope", scope_ == Scope::control ? "control" : "view"}}},
                         {"sessionId", impl_.fox_session}});
      Json channels = Json::array();
      for (std::size_t c = 0; c < impl_.fox_channels.size(); ++c) {
        const auto& ch = impl_.fox_channels[c];
        channels.push_back({{"id", c + 1},
                            {"topic", ch.topic},
                            {"encoding", "json"},
                            {"schemaName", ch.schema_name},
                            {"schema", ch.schema},
                            {"schemaEncoding", "jsonschema"}});
      }
      send_foxglove(Json{{"op", "advertise"}, {"channels", std::move(channels)}});
      return do_read();
    }
    if (authed_) {
      send_auth_ok();
    } else if (impl_.cfg.open_read_routes) {  // a read-only viewer: broadcasts now, commands after a token
      queue_reply(std::make_shared<const std::string>(
          dump_json(Json{{"type", "auth"}, {"ok", false}, {"read_only", true}, {"client", id_}})));
    } else {
      auth_timer_.expires_after(seconds(impl_.cfg.ws_auth_timeout_s));
      auth_timer_.async_wait([self = this->shared_from_this()](beast::error_code e) {
        if (!e && !self->authed_) self->close(websocket::close_code::policy_error, "authentication timeout");
      });
    }
    do_read();
  }

  void send_auth_ok() {
    queue_reply(std::make_shared<const std::string>(
        dump_json(Json{{"type", "auth"}, {"ok", true}, {"client", id_}, {"scope", scope_ == Scope::control ? "control" : "view"}})));
  }

  void do_read() { ws_.async_read(buffer_, beast::bind_front_handler(&WsSession::on_read, this->shared_from_this())); }

  void on_read(beast::error_code ec, std::size_t) {
    if (ec) {  // closed by the peer, by us, a timeout or an error: the session ends
      closing_ = true;
      drop_queues();
      auth_timer_.cancel();
      delay_timer_.cancel();
      close_timer_.cancel();
      ping_timer_.cancel();
      return;
    }
    heard_ = std::chrono::steady_clock::now();
    std::string msg = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    const bool text = ws_.got_text();
    if (closing_) return;
    if (fox_) {
      on_foxglove(msg, text);
      return do_read();
    }
    if (!authed_) {
      // Until authenticated only {"token": "..."} is accepted; anything else closes the client.
      Json j;
      if (text) {
        try {
          j = parse_untrusted_json(msg);
        } catch (const std::exception&) {
          j = Json();  // not an object: refused below
        }
      }
      if (!text || !j.is_object() || j.size() != 1 || !j.contains("token") || !j["token"].is_string()) {
        if (!impl_.cfg.open_read_routes)
          return close(websocket::close_code::policy_error, "authenticate first: {\"token\": \"...\"}");
        queue_reply(std::make_shared<const std::string>(
            dump_json(Json{{"type", "error"}, {"error", "read-only"}, {"detail", "send {\"token\": \"...\"} to send commands"}})));
        return do_read();
      }
      if (const auto sc = impl_.scope_of(j["token"].get<std::string>())) {
        authed_ = true;
        scope_ = *sc;
        authed_stat_ = true;
        impl_.throttle.on_success(remote_);
        auth_timer_.cancel();
        send_auth_ok();
        return do_read();
      }
      impl_.auth_failures->inc();
      delay_timer_.expires_after(impl_.throttle.on_failure(remote_));
      delay_timer_.async_wait([self = this->shared_from_this()](beast::error_code) {
        self->close(websocket::close_code::policy_error, "wrong token");
      });
      return;  // no more reads: the close follows the delay
    }
    if (!text) {
      queue_reply(std::make_shared<const std::string>(
          dump_json(Json{{"type", "error"}, {"error", "binary messages are not accepted"}})));
    } else if (impl_.ws_handler) {
      try {
        impl_.ws_handler(id_, msg, scope_);
      } catch (const std::exception& e) {
        queue_reply(std::make_shared<const std::string>(
            dump_json(Json{{"type", "error"}, {"error", "command failed"}, {"detail", e.what()}})));
      }
    } else {
      queue_reply(std::make_shared<const std::string>(dump_json(Json{{"type", "error"}, {"error", "no command handler"}})));
    }
    do_read();
  }

  void send_foxglove(const Json& j) { queue_reply(std::make_shared<const std::string>(dump_json(j))); }
  void foxglove_status(int level, const std::string& message) {  // 0 info, 1 warning, 2 error
    send_foxglove(Json{{"op", "status"}, {"level", level}, {"message", message}});
  }

  // A Foxglove client's message: subscribe and unsubscribe; anything else is answered with an
  // error status (this server advertises no capabilities: no publishing, services or parameters).
  void on_foxglove(const std::string& msg, bool text) {
    if (!text) return foxglove_status(2, "binary client messages need capabilities this server does not have");
    Json j;
    try {
      j = parse_untrusted_json(msg);
    } catch (const std::exception& e) {
      return foxglove_status(2, std::string("malformed JSON: ") + e.what());
    }
    const std::string op = j.is_object() && j.contains("op") && j["op"].is_string() ? j["op"].get<std::string>() : "";
    if (op == "subscribe" && j.contains("subscriptions") && j["subscriptions"].is_array()) {
      for (const auto& sub : j["subscriptions"]) {
        if (!sub.is_object() || !sub.contains("id") || !sub["id"].is_number_unsigned() || !sub.contains("channelId") ||
            !sub["channelId"].is_number_unsigned() || sub["id"].get<std::uint64_t>() > 0xFFFFFFFFu) {
          foxglove_status(2, "subscribe: each subscription needs an id (uint32) and a channelId");
          continue;
        }
        const auto id = sub["id"].get<std::uint32_t>();
        const auto ch = sub["channelId"].get<std::uint64_t>();
        if (ch < 1 || ch > subs_.size()) {
          foxglove_status(2, "subscribe: no channel " + std::to_string(ch));
          continue;
        }
        bool taken = false;
        for (const auto& s : subs_) taken = taken || (s && *s == id);
        if (taken || subs_[ch - 1]) {
          foxglove_status(2, "subscribe: subscription " + std::to_string(id) + " or channel " + std::to_string(ch) + " is taken");
          continue;
        }
        subs_[ch - 1] = id;
        ++*impl_.fox_wanted[ch - 1];
      }
    } else if (op == "unsubscribe" && j.contains("subscriptionIds") && j["subscriptionIds"].is_array()) {
      for (const auto& id : j["subscriptionIds"])
        for (std::size_t c = 0; c < subs_.size(); ++c)
          if (subs_[c] && id.is_number_unsigned() && id.get<std::uint64_t>() == *subs_[c]) {
            subs_[c].reset();
            --*impl_.fox_wanted[c];
            if (slots_[c]) {  // what waited for it is not sent
              queued_bytes_ -= slots_[c]->bytes;
              --queued_msgs_;
              slots_[c].reset();
            }
          }
    } else {
      foxglove_status(2, op.empty() ? "a message needs an op" : "unsupported op '" + op + "' (this server only publishes)");
    }
  }

  void queue_broadcast(int channel, std::shared_ptr<const StreamMessage> message, std::uint64_t log_time_ns = 0) {
    if ((!authed_ && !impl_.cfg.open_read_routes) || closing_) return;
    const auto now = std::chrono::steady_clock::now();
    pacer_.offered(now);
    auto& slot = slots_[channel];
    if (slot) {  // newest wins: the pending one is dropped
      queued_bytes_ -= slot->bytes;
      --queued_msgs_;
      ++dropped_;
      impl_.dropped[channel]->inc();
      pacer_.replaced(now);
    }
    const std::size_t bytes = message->form(0)->size();
    queued_bytes_ += bytes;
    ++queued_msgs_;
    slot = Pending{std::move(message), bytes, log_time_ns};
    pacer_stats();
    do_write();
  }

  void queue_reply(std::shared_ptr<const std::string> data) {
    if (closing_) return;
    if (replies_.size() >= static_cast<std::size_t>(impl_.cfg.ws_reply_queue_max)) {
      impl_.overflow->inc();
      log::warn("ws_reply_overflow").kv("client", id_).kv("remote", remote_);
      return close(websocket::close_code::try_again_later, "reply queue full");
    }
    queued_bytes_ += data->size();
    ++queued_msgs_;
    replies_.push_back(Out{std::move(data), false});
    do_write();
  }

  void arm_ping() {
    ping_timer_.expires_after(seconds(impl_.cfg.ws_idle_timeout_s));
    ping_timer_.async_wait([self = this->shared_from_this()](beast::error_code e) {
      if (e || self->closing_) return;
      if (std::chrono::steady_clock::now() - self->heard_ > seconds(2 * self->impl_.cfg.ws_idle_timeout_s)) {
        self->closing_ = true;  // a dead or stuck peer: no close handshake, it would not answer
        self->drop_queues();
        beast::get_lowest_layer(self->ws_).close();
        return;
      }
      self->ping_due_ = true;
      self->do_write();
      self->arm_ping();
    });
  }

  static constexpr auto kProbeEvery = std::chrono::milliseconds(100);

  void arm_probe() {
    if (probe_armed_) return;
    probe_armed_ = true;
    probe_timer_.expires_at(last_probe_ + kProbeEvery);
    probe_timer_.async_wait([self = this->shared_from_this()](beast::error_code e) {
      self->probe_armed_ = false;
      if (e || self->closing_ || !self->owed_) return;
      self->probe_ = std::exchange(self->owed_, 0);
      self->do_write();
    });
  }

  void do_write() {
    if (writing_ || closing_) return;
    if (probe_ || ping_due_) {  // a control frame, in turn with the messages; a probe is a ping too
      websocket::ping_data payload;
      if (probe_) {
        const std::string p = "p" + std::to_string(probe_);
        payload.assign(p.data(), p.size());
        last_probe_ = std::chrono::steady_clock::now();
      }
      probe_ = 0;
      ping_due_ = false;
      writing_ = true;
      ws_.async_ping(payload, [self = this->shared_from_this()](beast::error_code e) {
        self->writing_ = false;
        if (e) {
          self->closing_ = true;
          self->drop_queues();
          return;
        }
        if (self->closing_) return self->send_close();
        self->do_write();
      });
      return;
    }
    Out next;
    bool framed = false;  // a Foxglove MessageData: fox_header_, then the payload
    if (!replies_.empty()) {  // replies first: they are few and the client waits for them
      next = std::move(replies_.front());
      replies_.pop_front();
      queued_bytes_ -= next.data->size();
    } else {
      // round robin, so a busy channel cannot starve another; paced: no more than the link delivers
      const int n = static_cast<int>(slots_.size());
      int c = -1;
      for (int k = 0; k < n && c < 0; ++k)
        if (slots_[(next_channel_ + k) % n]) c = (next_channel_ + k) % n;
      if (c < 0) return;
      const auto now = std::chrono::steady_clock::now();
      auto data = slots_[c]->message->form(pacer_.level());
      const std::size_t framing = fox_ ? fox_header_.size() : 0;
      if (!pacer_.may_send(data->size() + framing, now)) {
        if (owed_) {  // the pacer needs to hear what arrived: the owed probe now
          probe_ = std::exchange(owed_, 0);
          return do_write();
        }
        return;  // a pong will call again
      }
      if (fox_) {  // MessageData: op 0x01, u32 subscription id, u64 log time (ns), little-endian
        const std::uint32_t sub = *subs_[c];
        const std::uint64_t ns = slots_[c]->log_time_ns;
        fox_header_[0] = 0x01;
        for (int b = 0; b < 4; ++b) fox_header_[1 + b] = static_cast<std::uint8_t>(sub >> (8 * b));
        for (int b = 0; b < 8; ++b) fox_header_[5 + b] = static_cast<std::uint8_t>(ns >> (8 * b));
      }
      queued_bytes_ -= slots_[c]->bytes;
      slots_[c].reset();
      next_channel_ = (c + 1) % n;
      // A probe follows the broadcast, or, on a link far from full, at most one every
      // kProbeEvery (a timer sends an owed one): each probe costs a wake-up on both ends.
      const std::uint64_t id = pacer_.sent(data->size() + framing, now);
      if (now - last_probe_ >= kProbeEvery || 2 * static_cast<double>(pacer_.inflight_bytes()) >= pacer_.cap(now)) {
        probe_ = id;
        owed_ = 0;
      } else {
        owed_ = id;
        arm_probe();
      }
      pacer_stats();
      next = Out{std::move(data), fox_ || c == static_cast<int>(Channel::camera)};
      framed = fox_;
    }
    --queued_msgs_;
    writing_ = true;
    in_flight_ = std::move(next.data);
    ws_.binary(next.binary);
    if (framed) {
      const std::array<net::const_buffer, 2> parts = {net::buffer(fox_header_), net::buffer(*in_flight_)};
      ws_.async_write(parts, beast::bind_front_handler(&WsSession::on_write, this->shared_from_this()));
    } else {
      ws_.async_write(net::buffer(*in_flight_), beast::bind_front_handler(&WsSession::on_write, this->shared_from_this()));
    }
  }

  void on_write(beast::error_code ec, std::size_t) {
    writing_ = false;
    in_flight_.reset();
    if (ec) {
      closing_ = true;
      drop_queues();
      return;
    }
    ++sent_;
    if (closing_) return send_close();
    do_write();
  }

  void drop_queues() {
    for (auto& s : slots_) s.reset();
    probe_ = owed_ = 0;
    probe_timer_.cancel();
    replies_.clear();
    queued_msgs_ = 0;
    queued_bytes_ = 0;
  }

  // Closes with a close frame once the write in flight is done; a peer that does not take it within
  // the deadline (a paused client) has its socket cut.
  void close(websocket::close_code code, std::string reason) {
    if (closing_) return;
    closing_ = true;
    close_reason_ = websocket::close_reason(code, reason);
    drop_queues();
    auth_timer_.cancel();
    ping_timer_.cancel();
    if (accepted_ && !writing_) send_close();  // else on_accept or on_write sends it
    close_timer_.expires_after(std::min(seconds(2), seconds(impl_.cfg.shutdown_timeout_s / 2)));
    close_timer_.async_wait([self = this->shared_from_this()](beast::error_code e) {
      if (!e) beast::get_lowest_layer(self->ws_).close();
    });
  }

  void send_close() {
    if (close_sent_) return;
    close_sent_ = true;
    writing_ = true;
    ws_.async_close(close_reason_, [self = this->shared_from_this()](beast::error_code ec) {
      self->writing_ = false;
      if (ec) {
        self->close_timer_.cancel();
        beast::get_lowest_layer(self->ws_).close();
      }
    });
  }

  Impl& impl_;
  websocket::stream<Stream> ws_;
  beast::flat_buffer buffer_;
  net::steady_timer auth_timer_, delay_timer_, close_timer_, ping_timer_, probe_timer_;
  ClientId id_;
  std::string remote_;
  bool authed_;
  Scope scope_;
  std::string subprotocol_;  // the Foxglove one (empty: a /ws client)
  bool fox_;
  std::vector<std::optional<Pending>> slots_;          // per channel: the UI's three, or Foxglove's
  std::vector<std::optional<std::uint32_t>> subs_;     // Foxglove: the client's subscription id per channel
  std::array<std::uint8_t, 13> fox_header_{};
  std::deque<Out> replies_;
  std::shared_ptr<const std::string> in_flight_;
  int next_channel_ = 0;
  bool accepted_ = false, writing_ = false, closing_ = false, close_sent_ = false, ping_due_ = false;
  ViewerPacer pacer_;
  std::uint64_t probe_ = 0;  // the probe due after the broadcast just written (0: none)
  std::uint64_t owed_ = 0;   // a broadcast written without its probe yet (the timer or the next one sends it)
  std::chrono::steady_clock::time_point last_probe_{};
  bool probe_armed_ = false;
  std::chrono::steady_clock::time_point heard_ = std::chrono::steady_clock::now();  // the peer's last frame
  websocket::close_reason close_reason_;
  std::atomic<bool> authed_stat_{false};
  std::atomic<std::uint64_t> queued_msgs_{0}, queued_bytes_{0}, sent_{0}, dropped_{0}, inflight_stat_{0};
  std::atomic<int> level_stat_{0};
  std::atomic<double> rate_stat_{0};
};

// ---- HTTP session ---------------------------------------------------------------------------

template <class Stream>
class HttpSession : public SessionBase, public std::enable_shared_from_this<HttpSession<Stream>> {
 public:
  HttpSession(Impl& impl, Stream&& stream)
      : impl_(impl), stream_(std::move(stream)), delay_timer_(stream_.get_executor()), id_(impl.next_id++) {
    beast::error_code ec;
    const auto ep = tcp_().socket().remote_endpoint(ec);
    remote_ = ec ? std::string("?") : ep.address().to_string();
  }
  ~HttpSession() override { impl_.remove_session(id_); }

  void run() {
    impl_.add_session(id_, this->weak_from_this());
    if constexpr (is_tls<Stream>()) {
      net::dispatch(stream_.get_executor(), [self = this->shared_from_this()] {
        self->tcp_().expires_after(seconds(self->impl_.cfg.header_timeout_s));
        self->stream_.async_handshake(net::ssl::stream_base::server, [self](beast::error_code ec) {
          if (ec) return self->tcp_().close();  // not TLS, or a bad handshake: nothing to answer
          self->do_read();
        });
      });
    } else {
      net::dispatch(stream_.get_executor(), beast::bind_front_handler(&HttpSession::do_read, this->shared_from_this()));
    }
  }

  void shutdown() override {
    net::post(stream_.get_executor(), [self = this->shared_from_this()] {
      self->stopping_ = true;
      if (self->reading_header_ || self->lingering_) self->tcp_().cancel();  // idle: close now
      self->delay_timer_.cancel();                        // a delayed 401 goes out at once
    });
  }

 private:
  void do_read() {
    if (stopping_ || impl_.stopping) return do_close();
    parser_.emplace();
    parser_->header_limit(impl_.cfg.header_limit);
    parser_->body_limit(impl_.cfg.body_limit);
    tcp_().expires_after(seconds(impl_.cfg.header_timeout_s));
    reading_header_ = true;
    bhttp::async_read_header(stream_, buffer_, *parser_,
                             beast::bind_front_handler(&HttpSession::on_header, this->shared_from_this()));
  }

  void on_header(beast::error_code ec, std::size_t) {
    reading_header_ = false;
    if (ec) return on_read_error(ec);
    started_ = std::chrono::steady_clock::now();
    auto& req = parser_->get();
    if (!impl_.host_allowed(sv(req[bhttp::field::host]))) {
      body_skipped_ = !parser_->is_done();
      return send(Response::error(403, "host not allowed",
                                  "Host '" + std::string(req[bhttp::field::host]) +
                                      "' is not this server's name (add it to http.allowed_hosts)"),
                  false, false);
    }
    if (websocket::is_upgrade(req)) return upgrade();
    if (parser_->is_done()) return on_request();
    // A body follows. What the header alone decides (no such route, a missing or wrong token) is
    // answered before a byte of the body is read or a 100 Continue sent: an unauthenticated client
    // never makes the server buffer a body. The unread body ends the connection after the answer.
    if (refused_by_header(req)) {
      body_skipped_ = true;
      return on_request();
    }
    if (beast::iequals(req[bhttp::field::expect], "100-continue")) {
      auto cont = std::make_shared<bhttp::response<bhttp::empty_body>>(bhttp::status::continue_, req.version());
      tcp_().expires_after(seconds(impl_.cfg.write_timeout_s));
      bhttp::async_write(stream_, *cont, [self = this->shared_from_this(), cont](beast::error_code e, std::size_t) {
        if (e) return self->do_close();
        self->read_body();
      });
      return;
    }
    read_body();
  }

  bool refused_by_header(const bhttp::request<bhttp::string_body>& req) const {
    const std::string target(req.target());
    const auto m = impl_.router.match(std::string(req.method_string()), target.substr(0, target.find('?')));
    if (!m.route) return true;
    return !impl_.allows(m.route->access, impl_.presented_scope(sv(req[bhttp::field::authorization])));
  }

  void read_body() {
    tcp_().expires_after(seconds(impl_.cfg.read_timeout_s));
    bhttp::async_read(stream_, buffer_, *parser_, [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->on_read_error(ec);
      self->on_request();
    });
  }

  void on_read_error(beast::error_code ec) {
    if (ec == bhttp::error::end_of_stream || ec == net::error::operation_aborted || ec == beast::error::timeout ||
        ec == bhttp::error::partial_message || ec == net::error::connection_reset || ec == net::error::eof)
      return do_close();
    if (ec == bhttp::error::body_limit)
      return send(Response::error(413, "payload too large",
                                  "the request body exceeds " + std::to_string(impl_.cfg.body_limit) + " bytes"),
                  false, false);
    if (ec == bhttp::error::header_limit)
      return send(Response::error(431, "request header too large",
                                  "the header exceeds " + std::to_string(impl_.cfg.header_limit) + " bytes"),
                  false, false);
    send(Response::error(400, "bad request", ec.message()), false, false);
  }

  Request make_request() {
    auto& req = parser_->get();
    Request r;
    r.method = std::string(req.method_string());
    r.target = std::string(req.target());
    const auto q = r.target.find('?');
    r.path = r.target.substr(0, q);
    if (q != std::string::npos) {
      std::string_view qs(r.target);
      qs.remove_prefix(q + 1);
      while (!qs.empty()) {
        const auto amp = qs.find('&');
        const auto part = qs.substr(0, amp);
        const auto eq = part.find('=');
        auto k = percent_decode(part.substr(0, eq));
        auto v = percent_decode(eq == std::string_view::npos ? std::string_view{} : part.substr(eq + 1));
        if (k && v && !k->empty()) r.query[*k] = *v;
        if (amp == std::string_view::npos) break;
        qs.remove_prefix(amp + 1);
      }
    }
    for (const auto& f : req) {
      std::string name(f.name_string());
      for (auto& c : name) c = static_cast<char>(c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c);
      auto [it, fresh] = r.headers.try_emplace(name, std::string(f.value()));
      if (!fresh) it->second += ", " + std::string(f.value());
    }
    r.body = std::move(req.body());
    r.remote = remote_;
    return r;
  }

  void on_request() {
    const bool keep_alive = parser_->get().keep_alive() && !body_skipped_;
    Request req = make_request();
    const bool head = req.method == "HEAD";
    const auto m = impl_.router.match(req.method, req.path);
    if (!m.route) {
      if (!m.allowed.empty()) {
        std::string allow;
        for (const auto& a : m.allowed) allow += (allow.empty() ? "" : ", ") + a;
        Response r = Response::error(405, "method not allowed", req.method + " " + req.path + " (allowed: " + allow + ")");
        r.headers.emplace_back("Allow", allow);
        return send(std::move(r), keep_alive, head);
      }
      if (req.method == "GET" || head) return send(handle_static(impl_, req), keep_alive, head);
      return send(Response::error(404, "not found", req.method + " " + req.path), keep_alive, head);
    }
    const std::string* auth = req.header("authorization");
    const auto presented = auth ? bearer_token(*auth) : std::nullopt;
    const auto scope = auth ? impl_.presented_scope(*auth) : std::nullopt;
    req.authenticated = scope.has_value();
    req.control = scope == Scope::control;
    if (req.authenticated) impl_.throttle.on_success(remote_);
    if (m.route->access == Access::control && scope == Scope::view)  // a right token, not enough for this route
      return send(Response::error(403, "forbidden",
                                  "a view token watches: " + req.method + " " + req.path + " needs the control token"),
                  keep_alive, head);
    if (impl_.needs_token(m.route->access) && !req.authenticated) {
      Response r = Response::error(401, "unauthorized",
                                   presented ? "wrong token" : "this route needs Authorization: Bearer <token>");
      r.headers.emplace_back("WWW-Authenticate", "Bearer");
      if (!presented) return send(std::move(r), keep_alive, head);
      // A wrong token: answer late, later with every consecutive failure, without holding a thread.
      impl_.auth_failures->inc();
      delay_timer_.expires_after(impl_.throttle.on_failure(remote_));
      delay_timer_.async_wait([self = this->shared_from_this(), r = std::move(r), keep_alive, head](beast::error_code) mutable {
        self->send(std::move(r), keep_alive, head);
      });
      return;
    }
    // An open route that acts (the e-stop under open_read_routes) is refused to a page of another
    // site: a cross-site form POST is a "simple" request that needs no preflight
    if (!req.authenticated && req.method != "GET" && !head) {
      const std::string* origin = req.header("origin");
      const std::string* site = req.header("sec-fetch-site");
      if ((origin && !origin_allowed(*origin, req.header("host") ? *req.header("host") : "", impl_.cfg.allowed_origins)) ||
          (site && *site == "cross-site"))
        return send(Response::error(403, "forbidden origin",
                                    "a request from another site (Origin " + (origin ? *origin : std::string("?")) +
                                        ") needs the token"),
                    keep_alive, head);
    }
    req.params = m.params;
    Response res;
    try {
      res = (*m.handler)(req);
    } catch (const HttpError& e) {
      res = Response::error(e.status(), e.error(), e.detail());
    } catch (const Json::exception& e) {
      res = Response::error(400, "bad request", e.what());
    } catch (const std::exception& e) {
      log::error("http_handler_failed").kv("route", m.route->method + " " + m.route->pattern).kv("error", e.what());
      res = Response::error(500, "internal error", e.what());
    }
    send(std::move(res), keep_alive, head);
  }

  void send(Response r, bool keep_alive, bool head) {
    auto res = std::make_shared<bhttp::response<bhttp::string_body>>();
    res->version(parser_ ? parser_->get().version() : 11);
    res->result(static_cast<unsigned>(r.status));
    res->set(bhttp::field::server, "relnwm");
    res->set(bhttp::field::content_type, r.content_type);
    res->set("X-Content-Type-Options", "nosniff");
    res->set("X-Frame-Options", "DENY");  // no framing (clickjacking of the e-stop and the drive controls)
    res->set("Content-Security-Policy", "frame-ancestors 'none'");
    for (auto& [k, v] : r.headers) res->set(k, v);
    res->keep_alive(keep_alive && !stopping_ && !impl_.stopping);
    res->body() = std::move(r.body);
    res->prepare_payload();
    if (head) res->body().clear();  // Content-Length stays that of the GET
    const int cls = r.status / 100;
    if (cls >= 1 && cls <= 5) impl_.by_class[cls - 1]->inc();
    impl_.duration->observe(std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count());
    tcp_().expires_after(seconds(impl_.cfg.write_timeout_s));
    res_ = res;
    bhttp::async_write(stream_, *res, [self = this->shared_from_this(), close = !res->keep_alive()](beast::error_code ec, std::size_t) {
      self->res_.reset();
      if (ec) return self->do_close();
      if (close) return self->linger();
      self->do_read();
    });
  }

  void upgrade() {
    auto& req = parser_->get();
    const std::string target(req.target());
    const std::string path = target.substr(0, target.find('?'));
    if (path == "/foxglove" && !impl_.fox_channels.empty()) return upgrade_foxglove();
    if (path != "/ws") return send(Response::error(404, "not found", "no WebSocket at " + target), false, false);
    if (impl_.stopping) return send(Response::error(503, "shutting down"), false, false);
    if (impl_.ws_count() >= static_cast<std::size_t>(impl_.cfg.max_ws_clients))
      return send(Response::error(503, "too many WebSocket clients",
                                  std::to_string(impl_.cfg.max_ws_clients) + " are connected (http.max_ws_clients)"),
                  false, false);
    const auto origin = req[bhttp::field::origin];
    if (!origin.empty() && !origin_allowed(sv(origin), sv(req[bhttp::field::host]), impl_.cfg.allowed_origins))
      return send(Response::error(403, "forbidden origin", std::string(origin)), false, false);
    bool authed = false;
    const auto cookie = req[bhttp::field::cookie];
    std::optional<Scope> scope;
    if (const auto t = cookie_value(sv(cookie), "relnwm_token")) {
      scope = impl_.scope_of(*t);
      authed = scope.has_value();
      if (!authed) return refuse_guess("wrong relnwm_token cookie");  // a guess like any other
      impl_.throttle.on_success(remote_);
    }
    impl_.by_class[0]->inc();  // 101 Switching Protocols
    std::make_shared<WsSession<Stream>>(impl_, std::move(stream_), remote_, authed, scope.value_or(Scope::view))
        ->run(parser_->release());
  }

  // A wrong token at an upgrade: counted, and answered 401 after the address's delay (a timer).
  void refuse_guess(const std::string& detail) {
    impl_.auth_failures->inc();
    delay_timer_.expires_after(impl_.throttle.on_failure(remote_));
    delay_timer_.async_wait([self = this->shared_from_this(), r = Response::error(401, "unauthorized", detail)](beast::error_code) mutable {
      self->send(std::move(r), false, false);
    });
  }

  // /foxglove: the Foxglove WebSocket protocol (the subprotocol the client offers, echoed). The
  // token comes with the upgrade, as `?token=` (the Foxglove app cannot set headers) or a Bearer
  // header; never from a cookie, so any Origin may connect (nothing ambient to hijack).
  void upgrade_foxglove() {
    auto& req = parser_->get();
    if (impl_.stopping) return send(Response::error(503, "shutting down"), false, false);
    if (impl_.ws_count() >= static_cast<std::size_t>(impl_.cfg.max_ws_clients))
      return send(Response::error(503, "too many WebSocket clients",
                                  std::to_string(impl_.cfg.max_ws_clients) + " are connected (http.max_ws_clients)"),
                  false, false);
    std::string sub;
    for (std::string_view offered = sv(req[bhttp::field::sec_websocket_protocol]); !offered.empty();) {
      const auto comma = offered.find(',');
      std::string_view p = offered.substr(0, comma);
      while (!p.empty() && p.front() == ' ') p.remove_prefix(1);
      while (!p.empty() && p.back() == ' ') p.remove_suffix(1);
      if ((p == "foxglove.websocket.v1" || p == "foxglove.sdk.v1") && sub != "foxglove.websocket.v1") sub = std::string(p);
      if (comma == std::string_view::npos) break;
      offered.remove_prefix(comma + 1);
    }
    if (sub.empty())
      return send(Response::error(400, "subprotocol required", "/foxglove speaks foxglove.websocket.v1 (Sec-WebSocket-Protocol)"),
                  false, false);
    const Request r = make_request();
    std::optional<std::string> presented;
    if (const auto it = r.query.find("token"); it != r.query.end()) presented = it->second;
    else if (const auto b = bearer_token(sv(req[bhttp::field::authorization]))) presented = std::string(*b);
    std::optional<Scope> scope;
    if (presented) {
      scope = impl_.scope_of(*presented);
      if (!scope) return refuse_guess("wrong token");
      impl_.throttle.on_success(remote_);
    } else if (!impl_.cfg.open_read_routes) {
      return send(Response::error(401, "unauthorized", "/foxglove needs ?token=<token> (or Authorization: Bearer)"), false, false);
    }
    impl_.by_class[0]->inc();
    std::make_shared<WsSession<Stream>>(impl_, std::move(stream_), remote_, scope.has_value(), scope.value_or(Scope::view), sub)
        ->run(parser_->release());
  }

  void do_close() {
    beast::error_code ec;
    tcp_().socket().shutdown(tcp::socket::shutdown_send, ec);
  }

  // After a response that ends the connection (an error, Connection: close), read and discard what
  // the client still sends for a moment: closing with unread data would send a reset that can
  // destroy the response before the client has read it.
  void linger() {
    do_close();
    lingering_ = true;
    tcp_().expires_after(std::chrono::seconds(1));
    drain();
  }
  void drain() {
    stream_.async_read_some(net::buffer(discard_), [self = this->shared_from_this()](beast::error_code ec, std::size_t n) {
      self->drained_ += n;
      if (!ec && self->drained_ < (1u << 20) && !self->stopping_) self->drain();
    });
  }

  beast::tcp_stream& tcp_() { return beast::get_lowest_layer(stream_); }

  Impl& impl_;
  Stream stream_;
  beast::flat_buffer buffer_;
  std::optional<bhttp::request_parser<bhttp::string_body>> parser_;
  net::steady_timer delay_timer_;
  std::uint64_t id_;
  std::string remote_;
  bool reading_header_ = false, stopping_ = false, lingering_ = false;
  bool body_skipped_ = false;  // the request was answered from its header; its body is never read
  std::shared_ptr<bhttp::response<bhttp::string_body>> res_;
  std::array<char, 4096> discard_;
  std::size_t drained_ = 0;
  std::chrono::steady_clock::time_point started_ = std::chrono::steady_clock::now();
};

}  // namespace

// ---- listener -------------------------------------------------------------------------------

struct Listener : std::enable_shared_from_this<Listener> {
  explicit Listener(Impl& impl) : impl(impl), acceptor(net::make_strand(impl.ioc)) {}

  void open(const std::string& address, int port) {
    beast::error_code ec;
    const auto addr = net::ip::make_address(address, ec);
    const std::string where = address + ":" + std::to_string(port);
    if (ec) throw Error("http: bind_address '" + address + "': " + ec.message());
    const tcp::endpoint ep(addr, static_cast<unsigned short>(port));
    acceptor.open(ep.protocol(), ec);
    if (!ec) acceptor.set_option(net::socket_base::reuse_address(true), ec);
    if (!ec) acceptor.bind(ep, ec);
    if (!ec) acceptor.listen(net::socket_base::max_listen_connections, ec);
    if (ec) throw Error("http: cannot listen on " + where + ": " + ec.message());
  }

  void do_accept() {
    acceptor.async_accept(net::make_strand(impl.ioc), beast::bind_front_handler(&Listener::on_accept, shared_from_this()));
  }

  void on_accept(beast::error_code ec, tcp::socket socket) {
    if (!acceptor.is_open() || ec == net::error::operation_aborted) return;
    if (ec) {
      // out of file descriptors (EMFILE) and the like: back off 10 ms, doubling to 1 s, instead of
      // a hot loop of failing accepts; log the 1st, 2nd, 4th... failure
      ++accept_failures;
      if ((accept_failures & (accept_failures - 1)) == 0)
        log::warn("http_accept_failed").kv("error", ec.message()).kv("failures", accept_failures);
      backoff = std::min(std::chrono::milliseconds(1000), backoff.count() ? backoff * 2 : std::chrono::milliseconds(10));
      retry.expires_after(backoff);
      retry.async_wait([self = shared_from_this()](beast::error_code e) {
        if (!e) self->do_accept();
      });
      return;
    }
    backoff = {};
    if (impl.session_count() >= static_cast<std::size_t>(impl.cfg.max_connections)) {
      // full: a short 503 if the socket takes it at once, then closed (nothing is kept for it)
      static const std::string body = R"({"error": "too many connections", "detail": "http.max_connections are open"})";
      static const std::string full = "HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\nConnection: close\r\n"
                                      "Content-Length: " + std::to_string(body.size()) + "\r\n\r\n" + body;
      socket.non_blocking(true, ec);
      socket.write_some(net::buffer(full), ec);
      socket.shutdown(tcp::socket::shutdown_both, ec);
      socket.close(ec);
      ++refused;
      if ((refused & (refused - 1)) == 0) log::warn("http_connection_refused").kv("why", "max_connections").kv("refused", refused);
    } else if (!impl.stopping) {
      socket.set_option(tcp::no_delay(true), ec);
#if RELNWM_WITH_TLS
      if (impl.tls) {
        std::make_shared<HttpSession<TlsStream>>(impl, TlsStream(std::move(socket), *impl.tls))->run();
        return do_accept();
      }
#endif
      std::make_shared<HttpSession<beast::tcp_stream>>(impl, beast::tcp_stream(std::move(socket)))->run();
    }
    do_accept();
  }

  void close() {
    net::post(acceptor.get_executor(), [self = shared_from_this()] {
      beast::error_code ec;
      self->retry.cancel();
      self->acceptor.close(ec);
    });
  }

  Impl& impl;
  tcp::acceptor acceptor;
  net::steady_timer retry{acceptor.get_executor()};
  std::chrono::milliseconds backoff{0};
  std::uint64_t accept_failures = 0, refused = 0;
};

// ---- HttpServer -----------------------------------------------------------------------------

HttpServer::HttpServer(HttpConfig config) : impl_(std::make_unique<Impl>(std::move(config))) {
  impl_->cfg.validate();
  Impl& impl = *impl_;
  if (!impl.cfg.tls_cert_file.empty()) {
#if RELNWM_WITH_TLS
    impl.tls = std::make_unique<net::ssl::context>(net::ssl::context::tls_server);
    impl.tls->set_options(net::ssl::context::default_workarounds | net::ssl::context::no_sslv2 |
                          net::ssl::context::no_sslv3 | net::ssl::context::no_tlsv1 | net::ssl::context::no_tlsv1_1 |
                          net::ssl::context::single_dh_use);
    beast::error_code ec;
    impl.tls->use_certificate_chain_file(impl.cfg.tls_cert_file, ec);
    if (ec) throw Error("http: tls_cert_file " + impl.cfg.tls_cert_file + ": " + ec.message());
    impl.tls->use_private_key_file(impl.cfg.tls_key_file, net::ssl::context::pem, ec);
    if (ec) throw Error("http: tls_key_file " + impl.cfg.tls_key_file + ": " + ec.message());
#else
    throw Error("http: tls_cert_file is set but this build has no TLS (install libssl-dev and reconfigure)");
#endif
  }
  impl.router.add("GET", "/healthz", Access::open, "liveness: {\"status\": \"ok\"}",
                  [](const Request&) { return Response::json({{"status", "ok"}}); });
  impl.router.add("GET", "/metrics", Access::read, "Prometheus metrics (text format 0.0.4)", [&impl](const Request&) {
    return Response::text(impl.metrics.render(), "text/plain; version=0.0.4; charset=utf-8");
  });
  impl.router.add("GET", "/api/v1/openapi.json", Access::read, "this API's OpenAPI 3 document", [&impl](const Request&) {
    return Response::json(openapi_document(impl.router, impl.cfg.open_read_routes, "1"));
  });
  impl.router.add("GET", "/foxglove", Access::open,
                  "Foxglove WebSocket (upgrade, subprotocol foxglove.websocket.v1); the token as ?token=... or a Bearer header",
                  [](const Request&) -> Response {
                    throw HttpError(426, "upgrade required", "/foxglove is a WebSocket endpoint (foxglove.websocket.v1)");
                  });
  impl.router.add("GET", "/ws", Access::open,
                  "WebSocket (upgrade); authenticate with the first message {\"token\": \"...\"} or cookie relnwm_token",
                  [](const Request&) -> Response {
                    throw HttpError(426, "upgrade required", "/ws is a WebSocket endpoint");
                  });
}

HttpServer::~HttpServer() { stop(); }

Router& HttpServer::router() { return impl_->router; }
MetricsRegistry& HttpServer::metrics() { return impl_->metrics; }
void HttpServer::on_ws_message(std::function<void(ClientId, std::string_view, Scope)> handler) {
  impl_->ws_handler = std::move(handler);
}
const std::string& HttpServer::token() const { return impl_->token; }
int HttpServer::port() const { return impl_->bound_port; }

void HttpServer::on_ws_close(std::function<void(ClientId)> handler) { impl_->ws_close_handler = std::move(handler); }

void HttpServer::on_fault(std::function<void(const std::string&)> handler) { impl_->fault_handler = std::move(handler); }

void HttpServer::start() {
  Impl& impl = *impl_;
  if (impl.started) throw Error("http: server started twice");
  impl.listener = std::make_shared<Listener>(impl);
  impl.listener->open(impl.cfg.bind_address, impl.cfg.port);
  impl.bound_port = impl.listener->acceptor.local_endpoint().port();
  impl.started = true;
  impl.listener->do_accept();
  for (int i = 0; i < impl.cfg.threads; ++i)
    impl.threads.emplace_back([&impl] {
      // the barrier: an exception that escapes a handler ends that connection, not the process
      while (!guarded("http", [&] { impl.ioc.run(); }, [&](const std::string& what) {
        if (impl.fault_handler) impl.fault_handler(what);
      })) {
      }
    });
  log::info("http_listening")
      .kv("address", impl.cfg.bind_address)
      .kv("port", impl.bound_port)
      .kv("threads", impl.cfg.threads)
      .kv("tls", impl.cfg.tls_cert_file.empty() ? "off" : "on");
}

void HttpServer::stop() {
  Impl& impl = *impl_;
  if (!impl.started || impl.stopped) return;
  impl.stopped = true;
  impl.stopping = true;
  impl.listener->close();
  {
    std::vector<std::shared_ptr<SessionBase>> live;
    {
      std::lock_guard lock(impl.mutex);
      for (const auto& [id, w] : impl.sessions)
        if (auto s = w.lock()) live.push_back(std::move(s));
    }
    for (auto& s : live) s->shutdown();
  }
  {
    std::unique_lock lock(impl.mutex);
    impl.cv.wait_for(lock, seconds(impl.cfg.shutdown_timeout_s), [&] { return impl.sessions.empty(); });
  }
  impl.ioc.stop();
  for (auto& t : impl.threads) t.join();
  impl.threads.clear();
  log::info("http_stopped");
}

void HttpServer::broadcast(Channel channel, std::string message) {
  broadcast(channel, std::make_shared<const FixedForms>(std::move(message)));
}

void HttpServer::broadcast(Channel channel, std::shared_ptr<const StreamMessage> message) {
  for (auto& s : impl_->ws_snapshot())
    if (!s->foxglove()) s->post_broadcast(static_cast<int>(channel), message);
}

void HttpServer::foxglove_channels(std::vector<FoxgloveChannel> channels) {
  if (impl_->started) throw Error("HttpServer::foxglove_channels: after start()");
  impl_->fox_channels = std::move(channels);
  impl_->fox_wanted.clear();
  for (std::size_t i = 0; i < impl_->fox_channels.size(); ++i) impl_->fox_wanted.push_back(std::make_unique<std::atomic<int>>(0));
}

bool HttpServer::foxglove_wanted(int id) const {
  return id >= 1 && static_cast<std::size_t>(id) <= impl_->fox_wanted.size() && impl_->fox_wanted[id - 1]->load() > 0;
}

void HttpServer::foxglove_publish(int id, std::uint64_t log_time_ns, std::shared_ptr<const StreamMessage> message) {
  if (id < 1 || static_cast<std::size_t>(id) > impl_->fox_channels.size())
    throw Error("HttpServer::foxglove_publish: no channel " + std::to_string(id));
  if (!foxglove_wanted(id)) return;
  for (auto& s : impl_->ws_snapshot())
    if (s->foxglove()) s->post_publish(id - 1, log_time_ns, message);
}

bool HttpServer::send_reply(ClientId client, std::string message) {
  std::shared_ptr<WsBase> s;
  {
    std::lock_guard lock(impl_->mutex);
    const auto it = impl_->ws.find(client);
    if (it != impl_->ws.end()) s = it->second.lock();
  }
  if (!s) return false;
  s->post_reply(std::make_shared<const std::string>(std::move(message)));
  return true;
}

std::vector<WsClientStats> HttpServer::ws_clients() const {
  std::vector<WsClientStats> out;
  for (const auto& s : impl_->ws_snapshot()) out.push_back(s->stats());
  return out;
}

}  // namespace relnwm::server::http
