// relnwm serve: the onboard server (server/onboard_server.hpp, docs/api.md) until SIGINT or
// SIGTERM. The config's relative paths are relative to the config file's folder.
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>

#include "engine/core/config.hpp"
#include "engine/core/log.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"
#include "server/cli/stop_signals.hpp"
#include "server/http/auth.hpp"
#include "server/http/token_file.hpp"

#include "server/onboard_server.hpp"

namespace relnwm::cli {

namespace fs = std::filesystem;

namespace {

std::string resolve(const std::string& path, const fs::path& base) {
  if (path.empty() || fs::path(path).is_absolute()) return path;
  return (base / path).lexically_normal().string();
}

fs::path default_token_file() {
  if (const char* x = std::getenv("XDG_STATE_HOME"); x && *x) return fs::path(x) / "relnwm" / "token";
  if (const char* h = std::getenv("HOME"); h && *h) return fs::path(h) / ".local" / "state" / "relnwm" / "token";
  throw Error("no HOME to keep the control token in: pass --token, set RELNWM_TOKEN or token_file");
}

// The control token, first match wins: --token, RELNWM_TOKEN, http.token, the token file (made,
// mode 0600, when absent; server/http/token_file.hpp). `generated` says whether it is new.
std::string control_token(const ParsedArgs& a, const server::ServeConfig& cfg, const fs::path& base,
                          std::string& source, bool& generated) {
  generated = false;
  std::string t;
  if (a.has("token")) {
    source = "--token", t = a.get("token");
  } else if (const char* e = std::getenv("RELNWM_TOKEN"); e && *e) {
    source = "RELNWM_TOKEN", t = e;
  } else if (!cfg.http.token.empty()) {
    source = "the config's http.token", t = cfg.http.token;
  } else {
    const fs::path file = cfg.token_file.empty() ? default_token_file() : fs::path(resolve(cfg.token_file, base));
    source = file.string();
    auto r = server::http::load_or_create_token(file);
    generated = r.generated;
    return r.token;
  }
  server::http::check_token(t, source);
  return t;
}

}  // namespace

engine::VitEncoder server_encoder(const std::string& weights, const engine::WorldModelConfig& mc, const std::string& model_path,
                                  engine::Precision precision) {
  return encoder_for_model(weights, mc, model_path, "set encoder_weights", precision);
}

int cmd_serve(std::span<const std::string> argv) {
  ArgParser p("serve [--config FILE] [--port P] [--bind ADDR] [--token T] [--model M]",
              "The onboard server: the robot link, the navigator, the HTTP API v1, the live WebSocket streams\n"
              "and the web UI on one port (docs/api.md). Default config: config/default.json, the embedded\n"
              "simulator with the shipped demo model. Stops on SIGINT / SIGTERM (the robot is halted first).");
  p.option("config", "FILE", "server config as JSON (fields below); relative paths in it are relative to its folder")
      .option("port", "P", "TCP port (0: ephemeral; overrides http.port)")
      .option("bind", "ADDR", "address to listen on (overrides http.bind_address; 0.0.0.0: every interface)")
      .option("token", "T", "control token (else RELNWM_TOKEN, http.token, or the token file)")
      .option("view-token", "V", "watch-only token: state, streams and the e-stop, never control (else RELNWM_VIEW_TOKEN, http.view_token)")
      .option("model", "M", "world model (overrides model)")
      .option("replay", "RECORDING", "play a recording back instead of a robot (mode replay; `relnwm replay`)")
      .option("speed", "X", "with --replay: playback speed (1: as recorded)")
      .flag("no-loop", "with --replay: stop at the last frame instead of starting over");
  p.epilog("config fields (--config):\n" + config::describe<server::ServeConfig>(""));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  std::string config_path;
  if (a.has("config")) {
    config_path = a.get("config");
  } else {
    if (config_dir().empty()) throw UsageError("no --config, and no config/ folder beside or above the executable");
    config_path = config_dir() + "/default.json";
  }
  const fs::path base = fs::absolute(config_path).parent_path();
  auto cfg = config::from_json<server::ServeConfig>(config::load_file(config_path), "");
  if (a.has("model")) cfg.model = fs::absolute(a.get("model")).string();
  if (a.has("replay")) {
    cfg.mode = "replay";
    cfg.replay.recording = fs::absolute(a.get("replay")).string();
    if (a.has("speed")) cfg.replay.speed = a.get_double("speed");
    if (a.has("no-loop")) cfg.replay.loop = false;
    cfg.recorder.on_start = false;  // a replay is not a run
  } else if (a.has("speed") || a.has("no-loop")) {
    throw UsageError("--speed and --no-loop go with --replay");
  }
  cfg.replay.recording = resolve(cfg.replay.recording, base);
  if (a.has("port")) cfg.http.port = static_cast<int>(a.get_int("port", 0, 65535));
  if (a.has("bind")) cfg.http.bind_address = a.get("bind");
  cfg.model = resolve(cfg.model, base);
  cfg.encoder_weights = resolve(cfg.encoder_weights, base);
  cfg.recognition_weights = resolve(cfg.recognition_weights, base);
  cfg.http.static_dir = resolve(cfg.http.static_dir, base);
  cfg.dds.cyclone_config = resolve(cfg.dds.cyclone_config, base);
  // recordings: beside the token file unless the config names a folder
  if (cfg.recorder.dir.empty()) {
    const fs::path token_file = cfg.token_file.empty() ? default_token_file() : fs::path(resolve(cfg.token_file, base));
    cfg.recorder.dir = (token_file.parent_path() / "recordings").string();
  } else {
    cfg.recorder.dir = resolve(cfg.recorder.dir, base);
  }
  std::string token_source;
  bool generated = false;
  cfg.http.token = control_token(a, cfg, base, token_source, generated);
  if (a.has("view-token")) cfg.http.view_token = a.get("view-token");
  else if (const char* e = std::getenv("RELNWM_VIEW_TOKEN"); e && *e) cfg.http.view_token = e;
  if (!cfg.http.view_token.empty()) server::http::check_token(cfg.http.view_token, "the view token");
  if (!fs::exists(cfg.model))
    throw Error("model " + cfg.model + " does not exist" +
                (a.has("model") ? "" : " (config/demo/make-demo-model.sh makes the demo model; or pass --model)"));

  const auto [mc, mw] = engine::read_world_model(engine::SafetensorsFile::open(cfg.model));
  const engine::WorldModel model(mc, mw);
  const engine::VitEncoder encoder = server_encoder(cfg.encoder_weights, mc, cfg.model, cfg.navigator.precision);
  std::optional<engine::VitEncoder> recognition_encoder;
  const auto recognizer = load_recognizer(cfg.recognition_weights, recognition_encoder);

  StopSignals signals;  // before any thread of ours starts: SIGINT/SIGTERM go to signals.wait() below

  const std::string bind = cfg.http.bind_address;
  server::OnboardServer srv(cfg, encoder, model, recognizer);
  srv.start();
  const std::string host = bind == "0.0.0.0" || bind == "::" ? "127.0.0.1" : bind;
  const std::string url = "http://" + host + ":" + std::to_string(srv.port()) + "/";
  std::printf("serve: model %s (D %d, depth %d), encoder %s%s%s, %s products, mode %s, world seed %llu\n", cfg.model.c_str(),
              mc.dim, mc.depth, cfg.encoder_weights.empty() ? "random ViT-S/16 seed 0 (not DINOv3)" : cfg.encoder_weights.c_str(),
              recognizer ? ", recognition by " : "", recognizer ? cfg.recognition_weights.c_str() : "",
              std::string(config::enum_name(cfg.navigator.precision)).c_str(), cfg.mode.c_str(),
              static_cast<unsigned long long>(cfg.sim.seed));
  // a new token is shown only on a terminal, never to a log stream (journald, docker logs): read it from the file
  const bool show = generated && ::isatty(STDOUT_FILENO) == 1;
  if (show)
    std::printf("serve: generated a control token, kept in %s (printed this once): %s\n", token_source.c_str(),
                srv.token().c_str());
  else if (generated)
    std::printf("serve: generated a control token, kept in %s (mode 0600; not printed, stdout is not a terminal)\n",
                token_source.c_str());
  else
    std::printf("serve: control token from %s\n", token_source.c_str());
  std::printf("serve: open %s#token=%s\n", url.c_str(), show ? srv.token().c_str() : "<token>");
  std::printf("serve: listening on %s\n", url.c_str());
  std::fflush(stdout);
  log::info("serve_started").kv("port", srv.port()).kv("bind", bind);

  const int sig = signals.wait();
  log::info("serve_stopping").kv("signal", sig == SIGINT ? "SIGINT" : "SIGTERM");
  srv.stop();
  std::printf("serve: stopped\n");
  return 0;
}

int cmd_replay(std::span<const std::string> argv) {
  if (argv.empty() || argv[0] == "--help" || argv[0] == "-h") {
    std::printf("usage: relnwm replay RECORDING [--speed X] [--no-loop] [serve options: --config, --port, --bind, --token, "
                "--model]\n\n"
                "Plays a recording of `relnwm serve` (a folder under recorder.dir, docs/api.md \"Recording runs\")\n"
                "back in the web UI: its camera, its path and its plans at their recorded times, looping. Nothing\n"
                "moves (navigation and driving are refused). The same as relnwm serve --replay RECORDING.\n");
    return argv.empty() ? 2 : 0;
  }
  std::vector<std::string> args = {"--replay", argv[0]};
  args.insert(args.end(), argv.begin() + 1, argv.end());
  return cmd_serve(args);
}

}  // namespace relnwm::cli
