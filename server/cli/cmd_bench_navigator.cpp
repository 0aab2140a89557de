// relnwm bench navigator: the navigator in real time (issue 14). The server of the config runs in
// this process on a loopback port (on the CPUs this process may use: run it under `taskset -c 0`
// for one core) on the embedded simulator, wall clock. A goal is sampled and navigation started
// through the HTTP API; the state is read at 10 Hz until the plan phase has lasted --seconds. It
// prints how often the history ring was full, how often the robot was moving, and the gap between
// plans against the plan time, with the targets of docs/design/navigator.md.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <thread>

#include "engine/core/config.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"
#include "server/cpus.hpp"

#if RELNWM_WITH_SIM
#include "server/cli/bench_server.hpp"
#endif

namespace relnwm::cli {

#if RELNWM_WITH_SIM
namespace {

using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Sample {
  double t;  // server clock
  double x, y, yaw;
  int history;
};

// Runs `seconds` of POST /api/v1/plan requests back to back (the API's planner beside navigation).
void api_plans(int port, const std::string& token, const std::string& jpeg, int history, std::atomic<bool>& stop,
               std::atomic<int>& done, std::atomic<int>& busy) {
  std::string body;
  const std::string boundary = "relnwm-bench-boundary";
  auto part = [&](const std::string& name) {
    body += "--" + boundary + "\r\nContent-Disposition: form-data; name=\"" + name + "\"; filename=\"" + name +
            ".jpg\"\r\nContent-Type: image/jpeg\r\n\r\n" + jpeg + "\r\n";
  };
  for (int i = 0; i < history; ++i) part("context");
  part("goal");
  body += "--" + boundary + "--\r\n";
  while (!stop.load()) {
    try {
      http_call(port, "POST", "/api/v1/plan", token, body, "multipart/form-data; boundary=" + boundary);
      ++done;
    } catch (const Error&) {
      ++busy;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
}

}  // namespace
#endif

int bench_navigator(std::span<const std::string> argv) {
  ArgParser p("bench navigator [--seconds S] [--config FILE] [--model M] [--api-plans]",
              "The navigator in real time on the embedded simulator: the server of the config in this process (the\n"
              "CPUs it may use: run under taskset -c 0 for one core), a goal sampled and navigation started through\n"
              "the HTTP API (arrival off: it plans the whole run), the state read at 10 Hz over S seconds of the plan\n"
              "phase. Prints the share of samples with a full history ring, the share of 0.5 s windows in which the\n"
              "robot moved, the median gap between plans against the median plan time, the frame age and committed\n"
              "steps at plan start, and whether the targets (>= 95 %, >= 80 %, gap <= plan + 0.4 s) are met.");
  p.option("seconds", "S", "seconds of the plan phase to measure", "45")
      .option("config", "FILE", "server config (default: config/default.json)")
      .option("model", "M", "world model (overrides the config's)")
      .flag("api-plans", "also run POST /api/v1/plan requests back to back beside navigation");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
#if !RELNWM_WITH_SIM
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure)");
#else
  const double seconds = a.get_double("seconds");
  if (!(seconds >= 5)) throw UsageError("--seconds must be >= 5");
  auto cfg = bench_serve_config(a);
  cfg.navigator.arrival_energy = 0;  // never arrives: it plans for the whole run
  BenchServer bench(cfg);
  const int port = bench.port;
  const std::string& token = bench.token();
  const int history = bench.model_config.history;
  std::printf("bench navigator: %d CPUs for this process, model %s (D %d, depth %d, T %d), planner %d x %d x %d, "
              "rollout threads %d, encoder threads %d%s, %.0f s of plan phase\n",
              server::available_cpus(), cfg.model.c_str(), bench.model_config.dim, bench.model_config.depth, history,
              cfg.navigator.planner.samples, cfg.navigator.planner.iterations, cfg.navigator.planner.horizon,
              server::resolve_threads(cfg.navigator.threads),
              cfg.navigator.encoder_threads > 0 ? cfg.navigator.encoder_threads : server::resolve_threads(cfg.navigator.threads),
              a.has("api-plans") ? ", POST /api/v1/plan beside it" : "", seconds);
  std::fflush(stdout);
  Json goal;
  for (int i = 0;; ++i) {  // the simulator's first frame takes a moment
    try {
      goal = Json::parse(http_call(port, "POST", "/api/v1/goal/sample", token));
      break;
    } catch (const Error&) {
      if (i == 100) throw;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  http_call(port, "POST", "/api/v1/navigation/start", token);

  std::atomic<bool> stop{false};
  std::atomic<int> api_done{0}, api_busy{0};
  std::thread api;
  if (a.has("api-plans")) {
    const std::string jpeg = http_call(port, "GET", "/api/v1/camera.jpg", token);
    api = std::thread([&, jpeg] { api_plans(port, token, jpeg, history, stop, api_done, api_busy); });
  }
  std::vector<Sample> samples;
  std::vector<double> plan_ms, plan_published, frame_age, committed, latency, encode_ms;
  long last_index = -1;
  int behind_samples = 0, other_phase = 0;
  double plan_phase = 0, last_t = -1;
  const auto give_up = Clock::now() + std::chrono::duration<double>(3 * seconds + 60);
  auto next = Clock::now();
  while (plan_phase < seconds) {
    if (Clock::now() > give_up) throw Error("bench navigator: the plan phase did not last " + std::to_string(seconds) + " s");
    next += std::chrono::milliseconds(100);
    std::this_thread::sleep_until(next);
    const Json s = Json::parse(http_call(port, "GET", "/api/v1/state", token));
    if (s["mode"] != "navigating") throw Error("bench navigator: navigation ended: " + s["mode"].get<std::string>() + ", " + s["reason"].get<std::string>());
    const double t = s["time"].get<double>();
    if (s["phase"] != "plan" || !s["pose"].is_object()) {  // the look-around before planning (or a rescan)
      ++other_phase;
      last_t = -1;
      continue;
    }
    if (last_t >= 0) plan_phase += t - last_t;
    last_t = t;
    samples.push_back({t, s["pose"]["x"].get<double>(), s["pose"]["y"].get<double>(), s["pose"]["yaw"].get<double>(),
                       s["history_frames"].get<int>()});
    if (s["realtime"]["planner_behind"].get<bool>()) ++behind_samples;
    encode_ms.push_back(s["timings"]["encode_ms"].get<double>());
    if (s["plans"].get<long>() > 0 && s["plans"].get<long>() != last_index) {
      const Json pl = Json::parse(http_call(port, "GET", "/api/v1/plan", token));
      const long index = pl["index"].get<long>();
      if (index == last_index + 1 && last_index >= 0) plan_published.push_back(pl["published"].get<double>());
      else plan_published.push_back(-1);  // a plan was missed between two samples: no gap across it
      last_index = index;
      plan_ms.push_back(pl["timings"]["plan_ms"].get<double>());
      frame_age.push_back(pl["frame_age_s"].get<double>());
      committed.push_back(pl["committed_steps"].get<double>());
      latency.push_back(pl["latency_s"].get<double>());
    }
  }
  stop = true;
  if (api.joinable()) api.join();
  const Json final_state = Json::parse(http_call(port, "GET", "/api/v1/state", token));

  int full = 0;
  for (const auto& s : samples) full += s.history == history;
  int windows = 0, moving = 0;  // 0.5 s windows of consecutive samples
  for (std::size_t i = 0; i + 5 < samples.size(); i += 5) {
    const Sample &u = samples[i], &v = samples[i + 5];
    if (v.t - u.t > 0.75) continue;  // a gap in the sampling (a rescan between)
    ++windows;
    const double moved = std::hypot(v.x - u.x, v.y - u.y), turned = std::abs(std::remainder(v.yaw - u.yaw, 2 * M_PI));
    moving += moved >= 0.02 || turned >= 0.05;
  }
  std::vector<double> gaps;
  for (std::size_t i = 1; i < plan_published.size(); ++i)
    if (plan_published[i] >= 0 && plan_published[i - 1] >= 0) gaps.push_back(plan_published[i] - plan_published[i - 1]);
  const double full_pct = samples.empty() ? 0 : 100.0 * full / static_cast<double>(samples.size());
  const double moving_pct = windows ? 100.0 * moving / windows : 0;
  const double gap = median(gaps), plan_s = median(plan_ms) / 1000;
  const bool ok = full_pct >= 95 && moving_pct >= 80 && gap <= plan_s + 0.4;
  std::printf("plan phase %.1f s (%zu samples at 10 Hz; %d samples of look-around before it)\n", plan_phase, samples.size(), other_phase);
  std::printf("history ring full: %.1f %% of samples (target >= 95 %%)\n", full_pct);
  std::printf("robot moving: %.1f %% of %d 0.5 s windows (target >= 80 %%)\n", moving_pct, windows);
  std::printf("plans: %zu, median gap %.2f s, median plan time %.2f s (target: gap <= plan + 0.4 s), median latency to "
              "waypoints %.2f s, median frame age at start %.3f s, median committed steps %.0f; planner behind in %.0f %% of "
              "samples, still %.1f %% of the time navigating; frame encoding %.0f ms (median)\n",
              plan_ms.size(), gap, plan_s, median(latency), median(frame_age), median(committed),
              samples.empty() ? 0.0 : 100.0 * behind_samples / static_cast<double>(samples.size()),
              100 * final_state["realtime"]["still_ratio"].get<double>(), median(encode_ms));
  if (a.has("api-plans")) std::printf("POST /api/v1/plan beside it: %d plans, %d refused busy\n", api_done.load(), api_busy.load());
  std::printf("bench navigator: cpus=%d history_full_pct=%.1f moving_pct=%.1f plan_gap_median_s=%.2f plan_median_s=%.2f "
              "latency_median_s=%.2f frame_age_median_s=%.3f committed_median=%.0f encode_ms_median=%.0f plans=%zu api_plans=%d "
              "targets=%s\n",
              server::available_cpus(), full_pct, moving_pct, gap, plan_s, median(latency), median(frame_age),
              median(committed), median(encode_ms), plan_ms.size(), api_done.load(), ok ? "met" : "missed");
  return 0;
#endif
}

}  // namespace relnwm::cli
