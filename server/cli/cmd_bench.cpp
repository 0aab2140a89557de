// relnwm bench encoder: the encoder's speed next to the GEMM ceiling of the same build and the
// libtorch reference on the same input. relnwm bench planner: one full CEM plan at the robot setting
// (spec §5, §7), its FLOP rate against the same ceiling, and the same rollouts through the libtorch
// twin of the world model. Medians of repeated runs after warm-up.
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>

#include "engine/core/config.hpp"
#include "engine/gemm.hpp"
#include "engine/rng.hpp"
#include "engine/cem_planner.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "engine/world_model_rollout.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

#include "server/cli/dispatch.hpp"

#if RELNWM_WITH_SIM
#include "robot/sim/simulator.hpp"
#endif

#ifndef RELNWM_ARCH
#define RELNWM_ARCH "unknown"
#endif

namespace relnwm::cli {

namespace {

using Clock = std::chrono::steady_clock;

double median_ms(int warmup, int runs, const std::function<void()>& f) {
  for (int i = 0; i < warmup; ++i) f();
  std::vector<double> t(runs);
  for (auto& x : t) {
    const auto t0 = Clock::now();
    f();
    x = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  }
  std::sort(t.begin(), t.end());
  return runs % 2 ? t[runs / 2] : 0.5 * (t[runs / 2 - 1] + t[runs / 2]);
}

// The median of what f returns (a time it measured itself, leaving its own set-up out).
[[maybe_unused]] double median_of(int warmup, int runs, const std::function<double()>& f) {  // bench sim only
  for (int i = 0; i < warmup; ++i) f();
  std::vector<double> t(runs);
  for (auto& x : t) x = f();
  std::sort(t.begin(), t.end());
  return runs % 2 ? t[runs / 2] : 0.5 * (t[runs / 2 - 1] + t[runs / 2]);
}

std::vector<float> random_values(std::size_t n, std::uint64_t seed) {
  engine::Rng rng(seed);
  std::vector<float> v(n);
  for (auto& x : v) x = rng.normal();
  return v;
}

// GFLOPS of the encoder's Linear layers (PackedLinear) on a large product: what the kernels reach
// on this machine and build.
double gemm_gflops(int m, int n, int k, int threads, int runs, engine::Precision pr = engine::Precision::fp32) {
  const auto x = random_values(static_cast<std::size_t>(m) * k, 1), w = random_values(static_cast<std::size_t>(n) * k, 2);
  std::vector<float> y(static_cast<std::size_t>(m) * n);
  std::vector<engine::GemmScratch> s(threads);
  engine::PackedLinear::reserve(m, n, k, s);
  const engine::PackedLinear lin(w, {}, n, k, pr);
  const double ms = median_ms(3, runs, [&] { lin.forward(m, x.data(), k, y.data(), n, s); });
  return 2.0 * m * n * k / (ms * 1e6);
}

// The rollout's way: every thread runs its own m x n x k products (a chunk of candidates each);
// the aggregate rate of `threads` threads doing 50 products each.
double gemm_gflops_per_chunk(int m, int n, int k, int threads, int runs, engine::Precision pr) {
  const auto x = random_values(static_cast<std::size_t>(m) * k, 1), w = random_values(static_cast<std::size_t>(n) * k, 2);
  std::vector<std::vector<float>> y(threads, std::vector<float>(static_cast<std::size_t>(m) * n));
  std::vector<std::vector<engine::GemmScratch>> s(threads, std::vector<engine::GemmScratch>(1));
  for (auto& one : s) engine::PackedLinear::reserve(m, n, k, one);
  const engine::PackedLinear lin(w, {}, n, k, pr);
  constexpr int kRepeats = 50;
  const double ms = median_ms(3, runs, [&] {
#pragma omp parallel for num_threads(threads) schedule(static, 1)
    for (int t = 0; t < threads; ++t)
      for (int i = 0; i < kRepeats; ++i) lin.forward(m, x.data(), k, y[t].data(), n, s[t]);
  });
  return 2.0 * m * n * k * kRepeats * threads / (ms * 1e6);
}

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}


// A temporary directory removed at scope exit.
struct TempDir {
  std::filesystem::path path;
  explicit TempDir(const std::string& stem)
      : path(std::filesystem::temp_directory_path() / (stem + "-" + std::to_string(getpid()))) {
    std::filesystem::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
  std::string file(const std::string& name) const { return (path / name).string(); }
};

// Runs a helper executable that prints one line of JSON (the libtorch sides of the benchmarks) and
// returns the parsed reply.
config::Json run_json(const std::string& cmd) {
  FILE* f = popen(cmd.c_str(), "r");
  if (!f) throw Error("cannot run: " + cmd);
  std::string out;
  char buf[512];
  while (std::fgets(buf, sizeof buf, f)) out += buf;
  if (pclose(f) != 0) throw Error("failed: " + cmd);
  return config::parse(out, "output of " + cmd);
}

int bench_encoder(const ParsedArgs& a) {
  const int runs = a.has("runs") ? static_cast<int>(a.get_int("runs", 1, 100000)) : 20;
  namespace fs = std::filesystem;
  const TempDir tmp("relnwm-bench-encoder");
  std::string weights;
  if (auto w = a.maybe("weights")) {
    weights = *w;
  } else {
    weights = tmp.file("random-vits16.safetensors");
    const engine::VitConfig cfg;
    engine::write_vit_weights(weights, cfg, engine::init_vit_weights(cfg, 0), engine::WeightsLayout::hf);
  }
  const engine::Precision precision = precision_arg(a);
  const bool reduced = precision != engine::Precision::fp32;
  const std::string pname(config::enum_name(precision));
  const auto enc = engine::VitEncoder::load(weights, {}, precision);
  const int size = a.has("size") ? static_cast<int>(a.get_int("size", 8, 4096)) : encoder_defaults_of(weights).image_size;
  const double flops = enc.flops(size, size);
  std::printf("relnwm bench encoder: build %s, micro-kernel %s, Eigen SIMD %s, %d cores\n", RELNWM_ARCH,
              engine::PackedLinear::kernel(),
              Eigen::SimdInstructionSetsInUse(), default_threads());
  std::printf("weights %s (%s), input %dx%d, %.2f GFLOP per frame, median of %d runs after 3 warm-up runs\n",
              a.has("weights") ? weights.c_str() : "random ViT-S/16, seed 0", (pname + " products").c_str(), size,
              size, flops / 1e9, runs);

  // the GEMM ceiling: the encoder's largest product shape at batch 8, same kernels, same build, in
  // fp32 (the figure the targets are relative to) and, with --precision, in that precision too
  const int g = size / enc.config().patch_size, m = 8 * (enc.config().num_prefix() + g * g);
  double ceiling[3] = {0, 0, 0};
  for (int t = 1; t <= 2; ++t) {
    ceiling[t] = gemm_gflops(m, enc.config().ffn_dim, enc.config().embed_dim, t, runs);
    std::printf("gemm ceiling %dx%dx%d, %d thread%s, fp32: %.1f GFLOPS\n", m, enc.config().ffn_dim,
                enc.config().embed_dim, t, t > 1 ? "s" : "", ceiling[t]);
  }
  if (reduced)
    std::printf("gemm ceiling %dx%dx%d, 2 threads, %s: %.1f GFLOPS\n", m, enc.config().ffn_dim, enc.config().embed_dim,
                pname.c_str(), gemm_gflops(m, enc.config().ffn_dim, enc.config().embed_dim, 2, runs, precision));

  double ms_b1_t2 = 0;
  const std::size_t frame = static_cast<std::size_t>(3) * size * size;
  for (int batch : {1, 8}) {
    const auto pixels = random_values(batch * frame, 3);
    for (int t = 1; t <= 2; ++t) {
      engine::VitWorkspace ws(enc, {.max_batch = batch, .max_height = size, .max_width = size, .threads = t});
      const double ms = median_ms(3, runs, [&] { enc.forward(pixels, batch, size, size, ws); }) / batch;
      const double gf = flops / (ms * 1e6);
      std::printf("encoder batch %d, %d thread%s: %.1f ms/frame, %.1f GFLOPS (%.2fx the fp32 ceiling)\n", batch, t,
                  t > 1 ? "s" : "", ms, gf, gf / ceiling[t]);
      if (batch == 1 && t == 2) ms_b1_t2 = ms;
    }
  }

  double ratio = std::nan("");
  const std::string ref = a.has("torch-reference") ? a.get("torch-reference") : self_dir() + "/relnwm-torch-reference";
  if (a.has("no-torch")) {
    std::printf("libtorch reference: skipped (--no-torch)\n");
  } else if (!fs::exists(ref)) {
    std::printf("libtorch reference: not built (%s absent: configure with libtorch)\n", ref.c_str());
  } else {
    const std::string input = tmp.file("input.safetensors");
    const auto pixels = random_values(frame, 3);
    const engine::TensorToWrite t[] = {{"pixel_values", {1, 3, size, size}, pixels}};
    engine::write_safetensors(input, t, {});
    const double ms = run_json(shell_quote(ref) + " --weights " + shell_quote(weights) + " --input " +
                               shell_quote(input) + " --threads 2 --runs " + std::to_string(runs) + " --warmup 3")
                          .at("median_ms")
                          .get<double>();
    ratio = ms / ms_b1_t2;
    std::printf("libtorch reference batch 1, 2 threads: %.1f ms/frame (relnwm is %.2fx faster)\n", ms, ratio);
  }
  std::printf("bench encoder ms_per_frame=%.2f gflops=%.1f ceiling_gflops=%.1f ratio_to_ceiling=%.2f precision=%s "
              "ratio_vs_libtorch=%.2f\n",
              ms_b1_t2, flops / (ms_b1_t2 * 1e6), ceiling[2], flops / (ms_b1_t2 * 1e6) / ceiling[2], pname.c_str(),
              ratio);
  return 0;
}

// FLOPs (multiply-add = 2) of the matrix products of `candidates` rollouts of `horizon` steps as
// WorldModelRollout computes them (spec §5), after observe(): per candidate and step, the action
// MLPs, the TokenLearner pooling Aᵀ·S_pos, FiLM (or the concat Linear), the `depth` token blocks
// (qkv, attention, proj, MLP), the token mix, the history block (cross-attention: B·Y for the
// queries, q/o projections, Y·W_k and Y·W_v, the per-frame B·(Y·W) of the cached keys and values,
// QKᵀ and A·V over L = T·M; or CNN: B·Y per frame and two 3×3 convolutions) and the head MLP and
// output. Each predicted frame in the window also derives its τ-dependent rows at every step
// (TokenLearner and TokenFuser MLPs, S_pos·W_k and S_pos·W_v): at step k (0-based) min(k, T) such
// frames; and each new prediction but the last is projected once (X = ŝ·W_in). Element-wise work
// (LayerNorms, activations, softmax, the energy) is not counted. Linear in `candidates`.
double rollout_flops(const engine::WorldModelConfig& c, int candidates, int horizon, bool every_step) {
  const double t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, k = c.tokens, l = c.sequence();
  const double r = c.hidden(), hh = c.tl_hidden, dz = c.action_dim, p = c.action_part(), f2 = 2.0 * c.frequencies;
  const double hd = c.head_dim(), heads = c.heads;
  const bool cross = c.history_block == engine::HistoryBlock::cross_attention;
  double step = 3 * 2 * (f2 * p + p * p);  // action MLPs
  step += 2 * k * l * d;                   // S_tl = Aᵀ·S_pos
  step += c.action_fusion == engine::ActionFusion::film ? 2 * dz * 2 * d : 2 * k * (d + dz) * d;
  step += c.depth * (2 * k * (3 * d * d + d * d + 2 * r * d) + heads * 2 * (2 * k * k * hd));
  step += 2 * k * k * d;  // token mix
  if (cross)
    step += 2 * m * k * d + 2 * m * d * d + 2 * 2 * k * d * d + t * 2 * (2 * m * k * d) + heads * 2 * (2 * m * l * hd) +
            2 * m * d * d;
  else
    step += t * 2 * m * k * d + 9 * 2 * m * (t * d) * d + 9 * 2 * m * d * d;
  step += 2 * 2 * m * d * r;  // head MLP
  // a frame at a new window position: the second layers of the TokenLearner and TokenFuser MLPs
  // (the first layers and K, V are per frame, engine/world_model_rollout.hpp)
  const double entry = 2 * 2 * m * hh * k;
  double entries = 0;
  for (int s = 0; s < horizon; ++s) entries += std::min<double>(s, t);
  // a new frame's projection (from the last one's: D x D) and products
  const double frame = 2 * m * d * d + 2 * m * d * (2 * hh + (cross ? 2 * d : 0.0));
  const double head_out = (every_step ? horizon : 1) * 2 * m * d * ds;  // states formed
  const double per_candidate = horizon * step + entries * entry + std::max(horizon - 1, 0) * frame + head_out;
  return per_candidate * candidates;
}

double peak_rss_mb() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return ru.ru_maxrss / 1024.0;
}

int bench_planner(const ParsedArgs& a) {
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // progress line by line when piped: a full run takes minutes
  const int runs = a.has("runs") ? static_cast<int>(a.get_int("runs", 1, 100000)) : 10;
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));
  const bool overrides =
      a.has("dim") || a.has("depth") || a.has("heads") || a.has("mlp-ratio") || a.has("state-pool");
  if (a.has("model") && overrides)
    throw UsageError("--dim, --depth, --heads, --mlp-ratio and --state-pool apply to random weights, not --model");
  if (a.has("weights")) throw UsageError("--weights is for bench encoder; bench planner takes --model");

  engine::WorldModelConfig cfg;
  engine::WorldModelWeights weights;
  std::string source;
  if (auto path = a.maybe("model")) {
    auto [c, w] = engine::read_world_model(engine::SafetensorsFile::open(*path));
    cfg = std::move(c);
    weights = std::move(w);
    source = *path;
  } else {
    if (a.has("dim")) cfg.dim = static_cast<int>(a.get_int("dim", 1, 1 << 16));
    if (a.has("depth")) cfg.depth = static_cast<int>(a.get_int("depth", 1, 1024));
    if (a.has("heads")) cfg.heads = static_cast<int>(a.get_int("heads", 1, 1024));
    if (a.has("mlp-ratio")) cfg.mlp_ratio = static_cast<int>(a.get_int("mlp-ratio", 1, 64));
    if (a.has("state-pool")) cfg.state_pool = static_cast<int>(a.get_int("state-pool", 1, 2));
    cfg.validate();
    weights = engine::init_world_model_weights(cfg, 0, false);
    source = "random weights, seed 0";
  }
  const engine::WorldModel model(cfg, weights);
  const int t = cfg.history, m = cfg.state_tokens(), ds = cfg.state_dim;

  // the robot setting of spec §7: 120 samples x 3 iterations x 8 steps
  const engine::PlannerConfig pc = engine::fit_to_model({}, cfg);
  const int samples = pc.samples, iterations = pc.iterations, horizon = pc.horizon;
  const double plan_flops = iterations * rollout_flops(cfg, samples, horizon, pc.energy == engine::EnergyMode::all);
  std::printf("relnwm bench planner: build %s, micro-kernel %s, Eigen SIMD %s, %d cores, %d thread%s\n", RELNWM_ARCH,
              engine::PackedLinear::kernel(),
              Eigen::SimdInstructionSetsInUse(), default_threads(), threads, threads > 1 ? "s" : "");
  std::printf("world model (%s): T %d, M %d, Ds %d, D %d, K %d, depth %d, heads %d, mlp_ratio %d, %s, %s\n",
              source.c_str(), t, m, ds, cfg.dim, cfg.tokens, cfg.depth, cfg.heads, cfg.mlp_ratio,
              std::string(config::enum_name(cfg.action_fusion)).c_str(),
              std::string(config::enum_name(cfg.history_block)).c_str());
  std::printf("plan: %d samples x %d iterations x %d steps, %.1f GFLOP of rollout products, median of %d plans after "
              "2 warm-up plans\n",
              samples, iterations, horizon, plan_flops / 1e9, runs);

  // the GEMM ceiling: the rollout's largest product shape (head MLP over a chunk's rows), run as
  // the rollout runs it (one chunk per thread), same build
  const engine::Precision precision = precision_arg(a);
  const std::string pname(config::enum_name(precision));
  const engine::RolloutOptions ro{.max_candidates = samples, .horizon = horizon, .threads = threads, .precision = precision};
  const int gm = std::min(ro.chunk, samples) * m;
  const double ceiling = gemm_gflops_per_chunk(gm, cfg.hidden(), cfg.dim, threads, std::max(runs, 5), engine::Precision::fp32);
  std::printf("gemm ceiling %dx%dx%d per thread, %d thread%s, fp32: %.1f GFLOPS\n", gm, cfg.hidden(), cfg.dim, threads,
              threads > 1 ? "s" : "", ceiling);
  if (precision != engine::Precision::fp32)
    std::printf("gemm ceiling %dx%dx%d per thread, %d thread%s, %s: %.1f GFLOPS\n", gm, cfg.hidden(), cfg.dim, threads,
                threads > 1 ? "s" : "", pname.c_str(),
                gemm_gflops_per_chunk(gm, cfg.hidden(), cfg.dim, threads, std::max(runs, 5), precision));

  const auto history = random_values(static_cast<std::size_t>(t) * m * ds, 11);
  const auto goal = random_values(static_cast<std::size_t>(m) * ds, 12);
  engine::WorldModelRollout rollout(model, ro);
  engine::CemPlanner planner(pc);
  engine::Plan plan;
  const double plan_ms = median_ms(2, runs, [&] {
    planner.reset();
    rollout.observe(history);
    plan = planner.plan([&](std::span<const float> actions, int s, std::span<float> energies) {
      rollout.rollout(actions, s, horizon, goal, energies, pc.energy == engine::EnergyMode::all);
    });
  });
  const double sample_steps = static_cast<double>(samples) * iterations * horizon;
  const double gflops = plan_flops / (plan_ms * 1e6);
  std::printf("plan: %.1f ms (last: rollouts %.1f ms, sampling %.2f ms, refit %.2f ms), %.0f sample-steps/s, "
              "%.1f GFLOPS (%.2fx the fp32 ceiling), best energy %.4f\n",
              plan_ms, plan.timings.energy_ms, plan.timings.sampling_ms, plan.timings.refit_ms,
              sample_steps / (plan_ms / 1e3), gflops, gflops / ceiling, plan.best_energy);

  // the same rollouts alone: one plan's worth of candidates (iterations x samples), as the planner calls them
  engine::Rng rng(13);
  std::vector<float> actions(static_cast<std::size_t>(samples) * horizon * 3);
  for (std::size_t i = 0; i < actions.size(); ++i) {
    const int j = static_cast<int>(i % 3);
    actions[i] = planner.lower_bound()[j] + rng.uniform() * (planner.upper_bound()[j] - planner.lower_bound()[j]);
  }
  std::vector<float> energies(static_cast<std::size_t>(samples) * horizon);
  rollout.observe(history);
  const double engine_ms = median_ms(1, runs, [&] {
    for (int it = 0; it < iterations; ++it) rollout.rollout(actions, samples, horizon, goal, energies);
  });
  std::printf("engine rollouts: %d x %d candidates x %d steps in %.1f ms\n", iterations, samples, horizon, engine_ms);
  const double rss_mb = peak_rss_mb();

  // the same rollouts through the libtorch twin, in relnwm-train (this binary never loads libtorch)
  double ratio = std::nan("");
  const std::string trainer = self_dir() + "/relnwm-train";
  if (a.has("no-torch")) {
    std::printf("libtorch world model: skipped (--no-torch)\n");
  } else if (!std::filesystem::exists(trainer)) {
    std::printf("libtorch world model: not built (%s absent: configure with libtorch)\n", trainer.c_str());
  } else {
    const TempDir tmp("relnwm-bench-planner");
    const std::string model_path = tmp.file("model.safetensors"), input = tmp.file("input.safetensors");
    engine::write_world_model(model_path, cfg, weights);
    const engine::TensorToWrite tensors[] = {
        {"history", {t, m, ds}, history},
        {"goal", {m, ds}, goal},
        {"actions", {samples, horizon, 3}, actions},
    };
    engine::write_safetensors(input, tensors, {});
    const std::string cmd = shell_quote(trainer) + " bench-rollouts --model " + shell_quote(model_path) + " --input " +
                            shell_quote(input) + " --threads " + std::to_string(threads) + " --runs " +
                            std::to_string(runs) + " --iterations " + std::to_string(iterations);
    const auto j = run_json(cmd);
    const double torch_ms = j.at("median_ms").get<double>();
    ratio = torch_ms / engine_ms;
    std::printf("libtorch world model (eval, no grad, %d thread%s): %d x %d candidates x %d steps in %.1f ms "
                "(relnwm is %.2fx faster; libtorch's process peaked at %.0f MB)\n",
                threads, threads > 1 ? "s" : "", iterations, samples, horizon, torch_ms, ratio,
                j.at("peak_rss_mb").get<double>());
  }
  std::printf("bench planner plan_ms=%.1f sample_steps_per_s=%.0f gflops=%.1f ceiling_gflops=%.1f ratio_to_ceiling=%.2f "
              "precision=%s peak_rss_mb=%.0f ratio_vs_libtorch=%.2f\n",
              plan_ms, sample_steps / (plan_ms / 1e3), gflops, ceiling, gflops / ceiling, pname.c_str(), rss_mb,
              ratio);
  return 0;
}

// relnwm bench sim: world generation, model load, chest-camera frames (render only, median over
// frames at changing poses as the robot drives) and physics steps.
int bench_sim(const ParsedArgs& a) {
#if RELNWM_WITH_SIM
  namespace sim = robot::sim;
  const int frames = a.has("runs") ? static_cast<int>(a.get_int("runs", 1, 100000)) : 100;
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, 1ll << 62));
  sim::SimConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<sim::SimConfig>(config::load_file(*path), "");
  if (a.has("size")) cfg.camera.width = cfg.camera.height_px = static_cast<int>(a.get_int("size", 8, 4096));
  if (a.has("samples")) cfg.camera.samples = static_cast<int>(a.get_int("samples", 0, 16));
  auto t0 = Clock::now();
  const sim::World world = sim::generate_world(cfg.world, seed);
  const double gen_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  engine::Rng rng(seed, 1);
  const auto start = world.grid.sample_free_pose(rng, cfg.start_clearance);
  t0 = Clock::now();
  sim::Simulator s(cfg, world, start);
  const double load_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  std::printf("relnwm bench sim: %d cores, world seed %llu (%s, %zu rooms, %zu obstacles, %.1f x %.1f m), "
              "camera %dx%d, %d MSAA samples\n",
              default_threads(), static_cast<unsigned long long>(seed), std::string(config::enum_name(world.family)).c_str(),
              world.rooms.size(), world.obstacles.size(), world.bounds.width(), world.bounds.depth(), cfg.camera.width,
              cfg.camera.height_px, cfg.camera.samples);
  std::printf("world generation %.1f ms, model compile + GL context %.1f ms\n", gen_ms, load_ms);

  // frames as the robot drives (a slow turn, so every frame differs), render only
  const sim::Command drive{0.5, 0.0, 0.4};
  const double frame_ms = median_of(5, frames, [&] {
    s.step(0.05, drive);
    const auto t = Clock::now();
    s.render();
    return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
  });
  std::vector<sim::Pose2> poses;
  for (int i = 0; i < 16; ++i) poses.push_back(world.grid.sample_free_pose(rng, cfg.start_clearance));
  int k = 0;
  const double at_ms = median_of(2, std::min(frames, 50), [&] {
    const auto t = Clock::now();
    s.render_at(poses[k++ % poses.size()]);
    return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
  });
  const double step_ms = median_of(10, 200, [&] {
    const auto t = Clock::now();
    s.step(cfg.timestep, drive);
    return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
  });
  std::printf("render: %.2f ms per frame (%.1f frames/s), render_at a sampled pose %.2f ms; median of %d frames after 5\n",
              frame_ms, 1000 / frame_ms, at_ms, frames);
  std::printf("physics: %.3f ms per %.3f s step (%.0fx real time), %d collisions so far\n", step_ms, cfg.timestep,
              cfg.timestep * 1000 / step_ms, s.collisions());
  const double scan_ms = median_of(5, 100, [&] {
    const auto t = Clock::now();
    (void)s.scan();
    return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
  });
  std::printf("scan: %.3f ms per scan (%d beams x %zu heights)\n", scan_ms, cfg.scan.beams, cfg.scan.heights.size());
  std::printf("bench sim frame_ms=%.2f fps=%.1f step_ms=%.3f scan_ms=%.3f\n", frame_ms, 1000 / frame_ms, step_ms, scan_ms);
  return 0;
#else
  (void)a;
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure with -DRELNWM_WITH_SIM=ON)");
#endif
}

}  // namespace

int cmd_bench(std::span<const std::string> argv) {
  if (!argv.empty() && argv[0] == "viewers") return bench_viewers(argv.subspan(1));
  if (!argv.empty() && argv[0] == "navigator") return bench_navigator(argv.subspan(1));
  ArgParser p("bench encoder|planner|sim|viewers|navigator [--weights W] [--model M] [--runs N]",
              "Benchmarks that print figures, ending with one summary line.\n"
              "encoder: a 224x224 frame at batch 1 and 8 with 1 and 2 threads, the GEMM ceiling of this build,\n"
              "and the libtorch reference on the same input.\n"
              "planner: one full CEM plan at the robot setting (120 samples x 3 iterations x 8 steps) with the\n"
              "batched rollouts, its FLOP rate against the GEMM ceiling, peak RSS, and the same rollouts through\n"
              "the libtorch world model (when built with the trainer). Random weights of the default model\n"
              "unless --model; --dim, --depth, --heads, --mlp-ratio and --state-pool change the random model's size.\n"
              "sim: the simulator's chest-camera frame (render only) and physics step, on the world of --seed.\n"
              "viewers: the onboard server with N WebSocket viewers (relnwm bench viewers --help).\n"
              "navigator: the navigator in real time through the server's API (relnwm bench navigator --help).");
  p.positionals("encoder|planner|sim", "what to benchmark", 1, 1)
      .option("weights", "W", "encoder: weights (default: random ViT-S/16 weights, seed 0)")
      .option("model", "M", "planner: world model (default: random weights of the default config, seed 0)")
      .option("runs", "N", "timed runs per case, the median is reported (default: encoder 20, planner 10, sim 100)")
      .option("size", "S", "encoder: input size S x S (default: the file's relnwm.image_size, else 224); sim: camera S x S (default: the config's)")
      .option("seed", "S", "sim: world seed", "1")
      .option("config", "FILE", "sim: simulator configuration as JSON")
      .option("samples", "N", "sim: multisample anti-aliasing samples (default: the config's)")
      .option("threads", "N", "planner: threads", std::to_string(default_threads()))
      .option("dim", "D", "planner: model width of the random model")
      .option("depth", "N", "planner: token blocks of the random model")
      .option("heads", "N", "planner: attention heads of the random model")
      .option("precision", "P",
              "encoder, planner: the products in fp32, bf16 (bfloat16, fp32 accumulation: AVX512-BF16, native build) or "
              "fp16 (half-precision FMLA, fp32 every 32 k: aarch64 with Armv8.2-A FP16)",
              "fp32")
      .option("mlp-ratio", "R", "planner: MLP width / D of the random model")
      .option("state-pool", "P", "planner: state_pool of the random model (1 or 2)")
      .option("torch-reference", "PATH", "encoder: the relnwm-torch-reference executable (default: next to relnwm)")
      .flag("no-torch", "do not time libtorch");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  if (a.positionals()[0] == "encoder") return bench_encoder(a);
  if (a.positionals()[0] == "planner") return bench_planner(a);
  if (a.positionals()[0] == "sim") return bench_sim(a);
  throw UsageError("unknown benchmark '" + a.positionals()[0] + "' (expected encoder, planner or sim)");
}

}  // namespace relnwm::cli
