// HttpServer: HTTP and WebSocket on one port (Boost.Beast, kept inside server.cpp). N I/O threads
// run one io_context; every connection has its own strand. Routes come from the Router (built-in:
// /healthz, /metrics, /api/v1/openapi.json, /ws); static files are the fallback for GET.
// WebSocket clients get the broadcast channels (newest wins, at most one pending message per
// channel, paced to what each client's link delivers, in smaller forms for a slow one) and a
// lossless, bounded reply queue. See docs/design/http-server.md.
//
//   HttpServer server(config);
//   server.router().add("GET", "/api/v1/state", Access::read, "navigator state", handler);
//   server.on_ws_message([&](ClientId c, std::string_view m, Scope s) { ...; server.send_reply(c, reply); });
//   server.start();                       // binds, spawns the I/O threads
//   server.broadcast(Channel::state, json_text);   // from any thread
//   server.stop();                        // graceful, bounded by shutdown_timeout_s
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "server/http/config.hpp"
#include "server/http/metrics.hpp"
#include "server/http/router.hpp"

namespace relnwm::server::http {

/// Broadcast channels; each keeps only the newest message a client has not been sent yet.
enum class Channel { camera, plan, state };
constexpr int kChannels = 3;
std::string_view channel_name(Channel c);

using ClientId = std::uint64_t;

/// A broadcast message in forms for links of different speeds: form 0 is the full message, each
/// later one smaller (a camera frame at a lower JPEG quality, a plan without its candidates). A
/// viewer whose link cannot carry the full stream is sent a later form (server/http/pacer.hpp).
class StreamMessage {
 public:
  virtual ~StreamMessage() = default;
  /// The bytes of form `level` (0 .. kLevels-1; a message with fewer forms repeats its last);
  /// thread-safe, may be made on first use (on an I/O thread: keep it to a JPEG encode).
  virtual std::shared_ptr<const std::string> form(int level) const = 0;
};
constexpr int kLevels = 4;

/// A message whose forms are given (one: the same to every viewer).
class FixedForms final : public StreamMessage {
 public:
  explicit FixedForms(std::vector<std::shared_ptr<const std::string>> forms);
  explicit FixedForms(std::string only);
  std::shared_ptr<const std::string> form(int level) const override;

 private:
  std::vector<std::shared_ptr<const std::string>> forms_;
};

/// A channel of the Foxglove WebSocket endpoint (`/foxglove`, subprotocol foxglove.websocket.v1):
/// JSON messages described by a JSON Schema (docs/api.md, "Foxglove").
struct FoxgloveChannel {
  std::string topic;        // "/camera"
  std::string schema_name;  // "foxglove.CompressedImage"
  std::string schema;       // the JSON Schema, as text
};

/// What a client's token lets it do: watch (the view token: read routes, the streams, the e-stop)
/// or control (the control token).
enum class Scope { view, control };

/// A WebSocket client's queue as the server sees it (for tests and /metrics).
struct WsClientStats {
  ClientId id = 0;
  bool authenticated = false;
  bool foxglove = false;  // a /foxglove client (else /ws)
  std::uint64_t queued_messages = 0;  // waiting, not counting the one being written
  std::uint64_t queued_bytes = 0;
  std::uint64_t sent_messages = 0;
  std::uint64_t dropped_messages = 0;  // replaced by a newer one before it was sent
  int level = 0;                        // the form of the broadcasts it is sent (0: full)
  std::uint64_t inflight_bytes = 0;     // broadcasts written whose probe has not come back
  double rate_bytes_per_s = 0;          // its link's measured delivery rate (0: none yet)
};

class HttpServer {
 public:
  explicit HttpServer(HttpConfig config);
  ~HttpServer();  // stop()
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  /// Register routes before start().
  Router& router();
  MetricsRegistry& metrics();
  /// Called on the client's I/O strand for every text message of an authenticated client, with
  /// what its token allows; keep it short (post work elsewhere) and answer with send_reply(). Set
  /// before start().
  void on_ws_message(std::function<void(ClientId, std::string_view, Scope)> handler);

  /// Called once for every WebSocket client when its connection is gone (closed, cut, timed out),
  /// on an I/O thread; keep it short, it must not throw. Set before start().
  void on_ws_close(std::function<void(ClientId)> handler);

  /// Called on an I/O thread after an exception escaped a handler into it (the thread is kept and
  /// the server goes on; engine/core/fault_barrier.hpp): the owner stops the robot. Set before start().
  void on_fault(std::function<void(const std::string& what)> handler);

  /// Binds and listens (throws relnwm::Error naming the address when it cannot), starts the threads.
  void start();
  /// Graceful stop: no new connections, WebSocket clients get close 1001, idle HTTP connections are
  /// closed, responses in flight finish; whatever is left after shutdown_timeout_s is cut.
  void stop();

  /// The bound port (after start(); the ephemeral one when the config asked for port 0).
  int port() const;
  /// The control token (the configured one, or the random one made by the constructor).
  const std::string& token() const;

  /// Sends `message` to every authenticated WebSocket client: camera as binary frames, plan and
  /// state as text. Thread-safe, never blocks on a client.
  void broadcast(Channel channel, std::string message);
  /// The same with forms for slow links: each client is sent the form of its level.
  void broadcast(Channel channel, std::shared_ptr<const StreamMessage> message);
  /// Before start(): the channels /foxglove advertises (ids: their index + 1). None: /foxglove is 404.
  void foxglove_channels(std::vector<FoxgloveChannel> channels);
  /// Whether a Foxglove client is subscribed to channel `id` (make no message nobody takes).
  bool foxglove_wanted(int id) const;
  /// Sends `message` on Foxglove channel `id`, logged at `log_time_ns` (ns since the Unix epoch), to
  /// every client subscribed to it: newest wins per channel and paced per client, like broadcast().
  void foxglove_publish(int id, std::uint64_t log_time_ns, std::shared_ptr<const StreamMessage> message);

  /// Queues a reply (text) to one client, losslessly; a full queue closes that client. False when
  /// the client is gone. Thread-safe.
  bool send_reply(ClientId client, std::string message);
  std::vector<WsClientStats> ws_clients() const;

  struct Impl;  // server.cpp (public only so that the file's helpers can name it)

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace relnwm::server::http
