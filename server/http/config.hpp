// The HTTP/WebSocket server's configuration (docs/design/http-server.md): where it listens, how many
// I/O threads, the control token, limits and timeouts, the WebSocket queues. Loaded with
// config::from_json (unknown keys rejected).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace relnwm::server::http {

struct HttpConfig {
  std::string bind_address = "127.0.0.1";  // loopback unless LAN exposure is asked for
  int port = 8080;                          // 0: an ephemeral port (HttpServer::port() tells which)
  int threads = 2;                          // I/O threads running the io_context
  std::string token;                        // control token; empty: a random one per start
  std::string view_token;                   // watch-only token (read routes, streams, e-stop); empty: none
  bool open_read_routes = false;            // read-only routes (Access::read) without the token
  std::string static_dir;                   // the web UI's files; empty: none served
  std::vector<std::string> allowed_origins; // WebSocket Origins allowed besides the server's own
  std::vector<std::string> allowed_hosts;   // Host names besides IP literals, localhost and this machine's; "*": any
  int max_connections = 256;                // open connections (HTTP and WebSocket); more: 503 and closed
  int max_ws_clients = 64;                  // WebSocket clients; more: 503 at the upgrade
  std::uint64_t body_limit = 10 * 1024 * 1024;  // request body bytes; more: 413
  std::uint32_t header_limit = 8192;            // request header bytes; more: 431
  double header_timeout_s = 10;   // to receive a request's header (also the keep-alive idle time)
  double read_timeout_s = 30;     // to receive a request's body
  double write_timeout_s = 30;    // to send a response
  double auth_delay_s = 0.25;     // delay of the first failed authentication from an address
  double auth_delay_max_s = 8;    // the delay doubles with each consecutive failure up to this
  std::uint64_t ws_message_max = 1024 * 1024;  // largest message a WebSocket client may send
  int ws_reply_queue_max = 256;   // queued replies per client; one more closes that client
  double ws_auth_timeout_s = 10;  // a WebSocket client must authenticate within this time
  double ws_idle_timeout_s = 30;  // a ping every this often; a peer silent for twice as long is closed
  double ws_max_delay_s = 0.3;    // broadcasts one client's link may hold beyond its round trip (pacer.hpp)
  double ws_level_period_s = 2;   // a client's stream level (full .. smallest form) is reconsidered this often
  double shutdown_timeout_s = 3;  // stop(): sessions still open after this are cut
  std::string tls_cert_file;      // PEM certificate chain; with tls_key_file: HTTPS and WSS only
  std::string tls_key_file;       // PEM private key

  template <class V>
  void visit(V& v) {
    v("bind_address", bind_address, "address to listen on (127.0.0.1: this machine only; 0.0.0.0: every interface)");
    v("port", port, "TCP port for HTTP and WebSocket (0: ephemeral)");
    v("threads", threads, "I/O threads");
    v("token", token, "control token (Authorization: Bearer <token>); empty: a random token per start, logged");
    v("view_token", view_token,
      "watch-only token: read routes, the streams and the e-stop, never control (403); empty: none (--view-token, RELNWM_VIEW_TOKEN)");
    v("open_read_routes", open_read_routes, "serve read-only routes (state, metrics, openapi) without the token");
    v("static_dir", static_dir, "directory of the web UI's static files (empty: none)");
    v("allowed_origins", allowed_origins, "WebSocket Origin values allowed besides the server's own host");
    v("allowed_hosts", allowed_hosts,
      "Host header names served besides IP literals, localhost and this machine's names (DNS rebinding); \"*\": any");
    v("max_connections", max_connections, "most open connections (HTTP and WebSocket); one more is answered 503 and closed");
    v("max_ws_clients", max_ws_clients, "most WebSocket clients; one more is answered 503");
    v("body_limit", body_limit, "largest request body (bytes); larger: 413");
    v("header_limit", header_limit, "largest request header (bytes); larger: 431");
    v("header_timeout_s", header_timeout_s, "time to receive a request header, also the keep-alive idle time (s)");
    v("read_timeout_s", read_timeout_s, "time to receive a request body (s)");
    v("write_timeout_s", write_timeout_s, "time to send a response (s)");
    v("auth_delay_s", auth_delay_s, "answer delay after the first failed authentication from an address (s)");
    v("auth_delay_max_s", auth_delay_max_s, "the delay doubles with every consecutive failure up to this (s)");
    v("ws_message_max", ws_message_max, "largest WebSocket message a client may send (bytes)");
    v("ws_reply_queue_max", ws_reply_queue_max, "replies queued per WebSocket client; overflow closes the client");
    v("ws_auth_timeout_s", ws_auth_timeout_s, "a WebSocket client must authenticate within this time (s)");
    v("ws_idle_timeout_s", ws_idle_timeout_s, "WebSocket keep-alive: a ping every this often; a client silent for twice as long is closed (s)");
    v("ws_max_delay_s", ws_max_delay_s,
      "slow links: a WebSocket client is sent no more broadcasts than its link delivers in this long beyond its round trip (s)");
    v("ws_level_period_s", ws_level_period_s,
      "slow links: how often a client's stream level is reconsidered (smaller forms when broadcasts wait for its link) (s)");
    v("shutdown_timeout_s", shutdown_timeout_s, "graceful shutdown deadline (s)");
    v("tls_cert_file", tls_cert_file, "PEM certificate chain: serve HTTPS and WSS only (needs a build with OpenSSL)");
    v("tls_key_file", tls_key_file, "PEM private key of tls_cert_file");
  }
  void validate() const;
};

}  // namespace relnwm::server::http
