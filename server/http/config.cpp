#include "server/http/config.hpp"
#include "server/http/token_file.hpp"

#include "engine/core/error.hpp"

namespace relnwm::server::http {

void HttpConfig::validate() const {
  if (bind_address.empty()) throw Error("bind_address: must not be empty");
  if (!view_token.empty()) check_token(view_token, "http.view_token");
  if (tls_cert_file.empty() != tls_key_file.empty())
    throw Error("tls_cert_file and tls_key_file: give both (HTTPS) or neither (HTTP)");
  if (port < 0 || port > 65535) throw Error("port: must be in [0, 65535]");
  if (threads < 1 || threads > 64) throw Error("threads: must be in [1, 64]");
  if (max_connections < 1 || max_connections > 100000) throw Error("max_connections: must be in [1, 100000]");
  if (max_ws_clients < 1 || max_ws_clients > max_connections) throw Error("max_ws_clients: must be in [1, max_connections]");
  for (const auto& h : allowed_hosts)
    if (h.empty() || h.find_first_of(" /:") != std::string::npos)
      throw Error("allowed_hosts: '" + h + "' is not a host name (no port, no scheme; \"*\" for any)");
  if (body_limit < 1) throw Error("body_limit: must be >= 1");
  if (header_limit < 512) throw Error("header_limit: must be >= 512");
  auto positive = [](double v, const char* name) {
    if (!(v > 0)) throw Error(std::string(name) + ": must be > 0");
  };
  positive(header_timeout_s, "header_timeout_s");
  positive(read_timeout_s, "read_timeout_s");
  positive(write_timeout_s, "write_timeout_s");
  positive(ws_auth_timeout_s, "ws_auth_timeout_s");
  positive(ws_idle_timeout_s, "ws_idle_timeout_s");
  positive(shutdown_timeout_s, "shutdown_timeout_s");
  positive(ws_max_delay_s, "ws_max_delay_s");
  positive(ws_level_period_s, "ws_level_period_s");
  if (auth_delay_s < 0) throw Error("auth_delay_s: must be >= 0");
  if (auth_delay_max_s < auth_delay_s) throw Error("auth_delay_max_s: must be >= auth_delay_s");
  if (ws_message_max < 64) throw Error("ws_message_max: must be >= 64");
  if (ws_reply_queue_max < 1) throw Error("ws_reply_queue_max: must be >= 1");
}

}  // namespace relnwm::server::http
