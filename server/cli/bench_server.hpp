// What the benchmarks that drive the onboard server through its API share (bench viewers, bench
// navigator): the server of a config file in this process on a loopback port (so `taskset` and a
// container's limits apply to it as to `relnwm serve`), and a blocking HTTP/1.1 client for it.
#pragma once

#include <memory>
#include <string>

#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "server/onboard_server.hpp"

namespace relnwm::cli {

class ParsedArgs;

/// The serve config of --config (default: config/default.json), its relative paths resolved, --model
/// applied; on 127.0.0.1, an ephemeral port, a fresh token, no static files.
server::ServeConfig bench_serve_config(const ParsedArgs& a);

/// The model, the encoder and the server of a config, started.
struct BenchServer {
  explicit BenchServer(server::ServeConfig config);
  ~BenchServer();
  server::ServeConfig cfg;
  engine::WorldModelConfig model_config;
  std::unique_ptr<engine::WorldModel> model;
  std::unique_ptr<engine::VitEncoder> encoder;
  std::unique_ptr<server::OnboardServer> server;
  int port = 0;
  const std::string& token() const { return cfg.http.token; }
};

/// One request to 127.0.0.1:`port` with the bearer token; the response body. Throws relnwm::Error
/// naming the method, the target and the status on a status >= 400.
std::string http_call(int port, const std::string& method, const std::string& target, const std::string& token,
                      const std::string& body = "", const std::string& type = "");

}  // namespace relnwm::cli
