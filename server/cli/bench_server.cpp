#include "server/cli/bench_server.hpp"

#include <utility>  // before Boost.Asio 1.74 (std::exchange in C++20 mode)
#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>

#include <filesystem>

#include "engine/core/config.hpp"
#include "engine/core/error.hpp"
#include "engine/safetensors.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"
#include "server/http/auth.hpp"

namespace relnwm::cli {

server::ServeConfig bench_serve_config(const ParsedArgs& a) {
  const std::string config_path = a.has("config") ? a.get("config") : (config_dir().empty() ? "" : config_dir() + "/default.json");
  if (config_path.empty()) throw UsageError("no --config, and no config/ folder beside or above the executable");
  const auto base = std::filesystem::absolute(config_path).parent_path();
  auto cfg = config::from_json<server::ServeConfig>(config::load_file(config_path), "");
  cfg.model = a.has("model") ? a.get("model") : (std::filesystem::path(cfg.model).is_absolute() ? cfg.model : (base / cfg.model).string());
  if (!cfg.encoder_weights.empty() && !std::filesystem::path(cfg.encoder_weights).is_absolute())
    cfg.encoder_weights = (base / cfg.encoder_weights).string();
  cfg.http.port = 0;
  cfg.http.bind_address = "127.0.0.1";
  cfg.http.token = server::http::random_token();
  cfg.http.static_dir.clear();
  if (!std::filesystem::exists(cfg.model)) throw Error("model " + cfg.model + " does not exist (pass --model)");
  return cfg;
}

BenchServer::BenchServer(server::ServeConfig config) : cfg(std::move(config)) {
  auto [mc, mw] = engine::read_world_model(engine::SafetensorsFile::open(cfg.model));
  model_config = mc;
  model = std::make_unique<engine::WorldModel>(mc, std::move(mw));
  encoder = std::make_unique<engine::VitEncoder>(server_encoder(cfg.encoder_weights, mc, cfg.model, cfg.navigator.precision));
  server = std::make_unique<server::OnboardServer>(cfg, *encoder, *model);
  server->start();
  port = server->port();
}

BenchServer::~BenchServer() {
  if (server) server->stop();
}

std::string http_call(int port, const std::string& method, const std::string& target, const std::string& token,
                      const std::string& body, const std::string& type) {
  namespace beast = boost::beast;
  namespace bhttp = beast::http;
  namespace net = boost::asio;
  using tcp = net::ip::tcp;
  net::io_context ioc;
  tcp::socket s(ioc);
  s.connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(port)});
  bhttp::request<bhttp::string_body> req;
  req.method_string(method);
  req.target(target);
  req.version(11);
  req.set(bhttp::field::host, "127.0.0.1");
  req.set(bhttp::field::authorization, "Bearer " + token);
  if (!type.empty()) req.set(bhttp::field::content_type, type);
  req.body() = body;
  req.prepare_payload();
  bhttp::write(s, req);
  beast::flat_buffer b;
  bhttp::response<bhttp::string_body> res;
  bhttp::read(s, b, res);
  if (res.result_int() >= 400)
    throw Error(method + " " + target + ": " + std::to_string(res.result_int()) + " " + res.body());
  return res.body();
}

}  // namespace relnwm::cli
