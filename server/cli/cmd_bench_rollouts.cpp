// relnwm-train bench-rollouts: the libtorch side of `relnwm bench planner`: the same candidate
// rollouts and energies through the libtorch twin of the world model (eval, no grad), on the inputs
// relnwm wrote. Prints one line of JSON.
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cstdio>

#include "engine/safetensors.hpp"
#include "engine/train/world_model_torch.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

namespace relnwm::cli {

int cmd_bench_rollouts(std::span<const std::string> argv) {
  ArgParser p("bench-rollouts --model M --input IN.safetensors [--threads N] [--runs R] [--iterations I]",
              "Times I batches of candidate rollouts (IN: history [T,M,Ds], goal [M,Ds], actions [S,H,3])\n"
              "through the libtorch world model; prints {\"median_ms\": ..., \"peak_rss_mb\": ...}.");
  p.option("model", "M", "world model file")
      .option("input", "IN", "inputs written by relnwm bench planner")
      .option("threads", "N", "libtorch threads", "1")
      .option("runs", "R", "timed runs (after one warm-up)", "10")
      .option("iterations", "I", "rollout batches per run (CEM iterations)", "3");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));
  const int runs = static_cast<int>(a.get_int("runs", 1, 100000));
  const int iterations = static_cast<int>(a.get_int("iterations", 1, 1000));
  at::set_num_threads(threads);
  const auto model = train::load_world_model_torch(a.get("model"));
  const auto& cfg = model->config();
  model->eval();
  const auto in = engine::SafetensorsFile::open(a.get("input"));
  const auto* act = in.find("actions");
  if (!act || act->shape.size() != 3) throw Error(a.get("input") + ": no actions [S,H,3]");
  const int t = cfg.history, m = cfg.state_tokens(), ds = cfg.state_dim;
  const auto samples = act->shape[0], horizon = act->shape[1];
  auto history = in.read_f32("history"), goal = in.read_f32("goal"), actions = in.read_f32("actions");
  torch::NoGradGuard no_grad;
  const auto h = torch::from_blob(history.data(), {1, t, m, ds}, torch::kFloat32).expand({samples, t, m, ds}).contiguous();
  const auto acts = torch::from_blob(actions.data(), {samples, horizon, 3}, torch::kFloat32).clone();
  const auto g = torch::from_blob(goal.data(), {1, 1, m, ds}, torch::kFloat32).clone();
  torch::Tensor e;
  auto once = [&] {
    for (int it = 0; it < iterations; ++it) {
      const auto pred = model->rollout(h, acts);  // [S, H, M, Ds]
      e = 1 - torch::cosine_similarity(pred, g, -1, 1e-8).mean(-1);
    }
  };
  once();
  std::vector<double> ms(runs);
  for (auto& x : ms) {
    const auto t0 = std::chrono::steady_clock::now();
    once();
    x = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  std::sort(ms.begin(), ms.end());
  const double median = runs % 2 ? ms[runs / 2] : 0.5 * (ms[runs / 2 - 1] + ms[runs / 2]);
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  std::printf("{\"median_ms\": %.3f, \"peak_rss_mb\": %.1f, \"runs\": %d, \"threads\": %d}\n", median,
              ru.ru_maxrss / 1024.0, runs, threads);
  return 0;
}

}  // namespace relnwm::cli
