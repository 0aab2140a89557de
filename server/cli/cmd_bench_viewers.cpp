// relnwm bench viewers: the onboard server under watching (issue 5 §7). The server of the config
// runs in this process on a loopback port, navigating toward a goal it never reaches (so it plans
// all the time); first with no viewer, then with N WebSocket viewers that take the camera at its
// full rate. Prints the navigator's plan time in both phases, the delay from a plan's publication
// to its arrival at the viewers, the camera rate each viewer got, and the process's memory over the
// viewer phase. The viewers are Beast clients on threads of this process (their reading costs CPU
// beside the server's, as a second process on the same cores would).
#include <sys/socket.h>

#include <utility>  // before Boost.Asio 1.74 (std::exchange in C++20 mode)
#include <algorithm>
#include <atomic>
#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>

#include "engine/core/config.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "robot/image_io.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"
#include "server/http/auth.hpp"

#if RELNWM_WITH_SIM
#include "server/cli/bench_server.hpp"
#include "server/onboard_server.hpp"
#endif

namespace relnwm::cli {

#if RELNWM_WITH_SIM
namespace {

namespace beast = boost::beast;
namespace bhttp = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;

long rss_kb() {
  std::ifstream in("/proc/self/status");
  for (std::string line; std::getline(in, line);)
    if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
  return -1;
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * (v.size() - 1) + 0.5))];
}

// The plan times of the plans made during `seconds`, read from GET /api/v1/plan.
std::vector<double> plan_times(int port, const std::string& token, double seconds) {
  std::vector<double> ms;
  long last = -1;
  const auto end = Clock::now() + std::chrono::duration<double>(seconds);
  while (Clock::now() < end) {
    try {
      const Json p = Json::parse(http_call(port, "GET", "/api/v1/plan", token));
      if (p["index"].get<long>() != last) {
        if (last >= 0) ms.push_back(p["timings"]["plan_ms"].get<double>());
        last = p["index"].get<long>();
      }
    } catch (const Error&) {  // no plan yet
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return ms;
}

// A WebSocket client of the server on loopback (a subprotocol offered when given).
std::unique_ptr<websocket::stream<beast::tcp_stream>> connect_ws(net::io_context& ioc, int port, const std::string& target,
                                                                 const std::string& subprotocol = "") {
  auto ws = std::make_unique<websocket::stream<beast::tcp_stream>>(ioc);
  beast::get_lowest_layer(*ws).connect({net::ip::make_address("127.0.0.1"), static_cast<unsigned short>(port)});
  ws->read_message_max(64 << 20);
  if (!subprotocol.empty())
    ws->set_option(websocket::stream_base::decorator(
        [subprotocol](websocket::request_type& req) { req.set(beast::http::field::sec_websocket_protocol, subprotocol); }));
  ws->handshake("127.0.0.1:" + std::to_string(port), target);
  return ws;
}

struct Viewer {
  std::atomic<long> frames{0}, plans{0}, bytes{0};
  std::mutex mu;
  std::vector<double> latency_ms;
};

}  // namespace
#endif

int bench_viewers(std::span<const std::string> argv) {
  ArgParser p("bench viewers [--viewers N] [--foxglove N] [--rounds R] [--camera-hz F] [--seconds S] [--config FILE] [--model M]",
              "The onboard server (in this process, on loopback) planning continuously, first with no viewer and\n"
              "then with N WebSocket viewers (and Foxglove clients subscribed to every channel): plan time in both\n"
              "phases (median), the delay from a plan's publication to each viewer (p50 / p99 / max), the camera\n"
              "frames each viewer and Foxglove client got per second, and the memory of the process over the\n"
              "viewer phase (start, end, max).");
  p.option("viewers", "N", "WebSocket viewers", "20")
      .option("foxglove", "N", "Foxglove clients (/foxglove, every channel subscribed)", "0")
      .option("rounds", "R", "phases without and with viewers, alternating, R times each", "1")
      .option("camera-hz", "F", "camera frames streamed per second", "10")
      .option("seconds", "S", "length of each phase (the memory figure needs a long one, e.g. 600)", "60")
      .option("config", "FILE", "server config (default: config/default.json)")
      .option("model", "M", "world model (overrides the config's)");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
#if !RELNWM_WITH_SIM
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure)");
#else
  const int viewers = static_cast<int>(a.get_int("viewers", 0, 1000));
  const int foxgloves = static_cast<int>(a.get_int("foxglove", 0, 1000));
  const int rounds = static_cast<int>(a.get_int("rounds", 1, 100));
  const double camera_hz = a.get_double("camera-hz"), seconds = a.get_double("seconds");
  if (!(camera_hz > 0 && camera_hz <= 60)) throw UsageError("--camera-hz must be in (0, 60]");
  if (!(seconds >= 1)) throw UsageError("--seconds must be >= 1");
  auto cfg = bench_serve_config(a);
  cfg.streams.camera_hz = camera_hz;
  cfg.navigator.arrival_energy = 0;  // never arrives: it plans for the whole run
  BenchServer bench(cfg);
  server::OnboardServer& srv = *bench.server;
  const auto& mc = bench.model_config;
  const int port = bench.port;
  const std::string& token = bench.token();
  cfg.http.max_ws_clients = std::max(cfg.http.max_ws_clients, viewers + foxgloves + 4);
  cfg.http.max_connections = std::max(cfg.http.max_connections, cfg.http.max_ws_clients + 16);
  std::printf("bench viewers: model %s (D %d, depth %d), planner %d samples x %d iterations x %d steps, %d viewers, "
              "%d Foxglove clients, camera %.0f Hz, %.0f s per phase\n",
              cfg.model.c_str(), mc.dim, mc.depth, cfg.navigator.planner.samples, cfg.navigator.planner.iterations,
              cfg.navigator.planner.horizon, viewers, foxgloves, camera_hz, seconds);
  std::fflush(stdout);
  // a goal the robot never reaches (arrival_energy 0): the current view mirrored
  std::string jpeg;
  for (int i = 0; jpeg.empty(); ++i) {
    try {
      jpeg = http_call(port, "GET", "/api/v1/camera.jpg", token);
    } catch (const Error&) {
      if (i == 200) throw;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  robot::RgbImage view = robot::decode_image({reinterpret_cast<const std::uint8_t*>(jpeg.data()), jpeg.size()}, "camera.jpg");
  for (int y = 0; y < view.height; ++y)
    for (int x = 0; x < view.width / 2; ++x)
      for (int c = 0; c < 3; ++c)
        std::swap(view.data[(y * view.width + x) * 3 + c], view.data[(y * view.width + view.width - 1 - x) * 3 + c]);
  const auto mirrored = robot::encode_jpeg(view, 90);
  http_call(port, "POST", "/api/v1/goal", token, std::string(mirrored.begin(), mirrored.end()), "image/jpeg");
  http_call(port, "POST", "/api/v1/navigation/start", token);
  plan_times(port, token, std::min(10.0, seconds / 4));  // warm-up: the history fills, the first plans

  // Phases alternate (none, watched) `rounds` times: this machine's speed drifts by more than the
  // effect measured, so each watched phase has a phase without viewers next to it.
  std::vector<std::unique_ptr<Viewer>> stats;
  for (int v = 0; v < viewers + foxgloves; ++v) stats.push_back(std::make_unique<Viewer>());
  std::vector<double> alone, watched;
  double elapsed = 0;
  long rss_start = -1, rss_end = -1, rss_max = 0;
  for (int round = 0; round < rounds; ++round) {
    const auto none = plan_times(port, token, seconds);
    alone.insert(alone.end(), none.begin(), none.end());
    std::vector<std::thread> threads;
    std::atomic<bool> stop{false};
    std::vector<int> sockets(viewers + foxgloves, -1);
    for (int v = 0; v < viewers; ++v) {
      threads.emplace_back([&, v] {
        Viewer& st = *stats[v];
        try {
          net::io_context ioc;
          auto conn = connect_ws(ioc, port, "/ws");
          auto& ws = *conn;
          sockets[v] = beast::get_lowest_layer(ws).socket().native_handle();
          ws.text(true);
          ws.write(net::buffer(Json{{"token", token}}.dump()));
          beast::flat_buffer b;
          while (!stop.load()) {
            b.clear();
            ws.read(b);
            st.bytes += static_cast<long>(b.size());
            if (ws.got_binary()) {
              ++st.frames;
              continue;
            }
            const std::string text = beast::buffers_to_string(b.data());
            if (text.find("\"type\":\"plan\"") == std::string::npos) continue;
            const Json j = Json::parse(text);
            const double delay = srv.now() - j["published"].get<double>();
            ++st.plans;
            std::lock_guard g(st.mu);
            st.latency_ms.push_back(1000 * delay);
          }
        } catch (const std::exception&) {  // closed at the end
        }
      });
    }
    // Foxglove clients: subscribe to every advertised channel, count the camera's messages
    for (int v = viewers; v < viewers + foxgloves; ++v) {
      threads.emplace_back([&, v] {
        Viewer& st = *stats[v];
        try {
          net::io_context ioc;
          auto conn = connect_ws(ioc, port, "/foxglove?token=" + token, "foxglove.websocket.v1");
          auto& ws = *conn;
          sockets[v] = beast::get_lowest_layer(ws).socket().native_handle();
          beast::flat_buffer b;
          std::uint32_t camera_sub = 0;
          while (!stop.load()) {
            b.clear();
            ws.read(b);
            st.bytes += static_cast<long>(b.size());
            const std::string m = beast::buffers_to_string(b.data());
            if (ws.got_text()) {
              const Json j = Json::parse(m);
              if (j.value("op", "") != "advertise") continue;
              Json subs = Json::array();
              for (const auto& ch : j["channels"]) {
                subs.push_back({{"id", ch["id"]}, {"channelId", ch["id"]}});
                if (ch["topic"] == "/camera") camera_sub = ch["id"].get<std::uint32_t>();
              }
              ws.text(true);
              ws.write(net::buffer(Json{{"op", "subscribe"}, {"subscriptions", subs}}.dump()));
            } else if (m.size() >= 5) {
              std::uint32_t sub = 0;
              for (int k = 3; k >= 0; --k) sub = sub << 8 | static_cast<std::uint8_t>(m[1 + k]);
              if (sub == camera_sub) ++st.frames;
            }
          }
        } catch (const std::exception&) {  // closed at the end
        }
      });
    }
    if (rss_start < 0) rss_start = rss_kb();
    rss_max = std::max(rss_max, rss_kb());
    std::atomic<bool> sampling{true};
    std::thread sampler([&] {
      while (sampling.load()) {
        rss_max = std::max(rss_max, rss_kb());
        std::this_thread::sleep_for(std::chrono::milliseconds(500));
      }
    });
    const auto t0 = Clock::now();
    const auto w = plan_times(port, token, seconds);
    watched.insert(watched.end(), w.begin(), w.end());
    elapsed += std::chrono::duration<double>(Clock::now() - t0).count();
    rss_end = rss_kb();
    sampling = false;
    sampler.join();
    stop = true;
    for (int s : sockets)
      if (s >= 0) ::shutdown(s, SHUT_RDWR);
    for (auto& t : threads) t.join();
  }

  std::vector<double> latency;
  double ui_fps = 0, ui_min = 1e9, fox_fps = 0, fox_min = 1e9;  // camera frames per second in the viewer phase
  for (std::size_t i = 0; i < stats.size(); ++i) {
    const double fps = stats[i]->frames.load() / elapsed;
    const bool fox = static_cast<int>(i) >= viewers;
    (fox ? fox_fps : ui_fps) += fps;
    double& slowest = fox ? fox_min : ui_min;
    slowest = std::min(slowest, fps);
    latency.insert(latency.end(), stats[i]->latency_ms.begin(), stats[i]->latency_ms.end());
  }
  ui_fps = viewers ? ui_fps / viewers : 0;
  fox_fps = foxgloves ? fox_fps / foxgloves : 0;
  const double m0 = percentile(alone, 0.5), m1 = percentile(watched, 0.5);
  std::printf("no viewers: %zu plans, plan median %.0f ms\n", alone.size(), m0);
  std::printf("%d viewers and %d Foxglove clients: %zu plans, plan median %.0f ms (%+.1f %%); plan -> viewer delay p50 %.1f ms, "
              "p99 %.1f ms, max %.1f ms over %zu deliveries; camera %.1f frames/s per viewer (slowest %.1f), %.1f per Foxglove "
              "client (slowest %.1f)\n",
              viewers, foxgloves, watched.size(), m1, 100 * (m1 / m0 - 1), percentile(latency, 0.5), percentile(latency, 0.99),
              percentile(latency, 1.0), latency.size(), ui_fps, viewers ? ui_min : 0.0, fox_fps, foxgloves ? fox_min : 0.0);
  std::printf("memory over the viewer phase: RSS %.1f MB at its start, %.1f MB at its end, %.1f MB max\n", rss_start / 1024.0,
              rss_end / 1024.0, rss_max / 1024.0);
  std::printf("bench viewers: viewers=%d foxglove=%d rounds=%d camera_hz=%.0f seconds=%.0f plan_ms_alone=%.0f plan_ms_watched=%.0f "
              "plan_rise_pct=%.1f delay_ms_p50=%.1f delay_ms_p99=%.1f camera_fps=%.1f foxglove_camera_fps=%.1f rss_mb_start=%.1f "
              "rss_mb_end=%.1f rss_mb_max=%.1f\n",
              viewers, foxgloves, rounds, camera_hz, seconds, m0, m1, 100 * (m1 / m0 - 1), percentile(latency, 0.5),
              percentile(latency, 0.99), ui_fps, fox_fps, rss_start / 1024.0, rss_end / 1024.0, rss_max / 1024.0);
  return 0;
#endif
}

}  // namespace relnwm::cli
