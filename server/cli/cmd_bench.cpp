// relnwm bench encoder: the encoder's speed next to the GEMM ceiling of the same build and the
// libtorch reference on the same input. Medians of repeated runs after warm-up.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <functional>

#include "engine/core/config.hpp"
#include "engine/gemm.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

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

std::vector<float> random_values(std::size_t n, std::uint64_t seed) {
  engine::Rng rng(seed);
  std::vector<float> v(n);
  for (auto& x : v) x = rng.normal();
  return v;
}

// GFLOPS of the encoder's Linear layers (PackedLinear) on a large product: what the kernels reach
// on this machine and build.
double gemm_gflops(int m, int n, int k, int threads, int runs) {
  const auto x = random_values(static_cast<std::size_t>(m) * k, 1), w = random_values(static_cast<std::size_t>(n) * k, 2);
  std::vector<float> y(static_cast<std::size_t>(m) * n);
  std::vector<engine::GemmScratch> s(threads);
  engine::PackedLinear::reserve(m, n, k, s);
  const engine::PackedLinear lin(w, {}, n, k);
  const double ms = median_ms(3, runs, [&] { lin.forward(m, x.data(), k, y.data(), n, s); });
  return 2.0 * m * n * k / (ms * 1e6);
}

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

std::filesystem::path self_dir() {
  std::error_code ec;
  auto p = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? std::filesystem::path(".") : p.parent_path();
}

// Runs the libtorch reference (tests/reference, built with libtorch) on the same weights and input.
std::optional<double> torch_median_ms(const std::string& exe, const std::string& weights, const std::string& input,
                                      int threads, int runs) {
  const std::string cmd = shell_quote(exe) + " --weights " + shell_quote(weights) + " --input " + shell_quote(input) +
                          " --threads " + std::to_string(threads) + " --runs " + std::to_string(runs) +
                          " --warmup 3";
  FILE* f = popen(cmd.c_str(), "r");
  if (!f) return std::nullopt;
  std::string out;
  char buf[512];
  while (std::fgets(buf, sizeof buf, f)) out += buf;
  if (pclose(f) != 0) throw Error("libtorch reference failed: " + cmd);
  const auto j = config::parse(out, "relnwm-torch-reference output");
  return j.at("median_ms").get<double>();
}

int bench_encoder(const ParsedArgs& a) {
  const int runs = static_cast<int>(a.get_int("runs", 1, 100000));
  const int size = static_cast<int>(a.get_int("size", 16, 4096));
  namespace fs = std::filesystem;
  const fs::path tmp = fs::temp_directory_path() / ("relnwm-bench-" + std::to_string(getpid()));
  fs::create_directories(tmp);
  struct Cleanup {
    fs::path p;
    ~Cleanup() {
      std::error_code ec;
      fs::remove_all(p, ec);
    }
  } cleanup{tmp};

  std::string weights;
  if (auto w = a.maybe("weights")) {
    weights = *w;
  } else {
    weights = (tmp / "random-vits16.safetensors").string();
    const engine::VitConfig cfg;
    engine::write_vit_weights(weights, cfg, engine::init_vit_weights(cfg, 0), engine::WeightsLayout::hf);
  }
  const auto enc = engine::VitEncoder::load(weights);
  const double flops = enc.flops(size, size);
  std::printf("relnwm bench encoder: build %s, Eigen SIMD %s, %d cores\n", RELNWM_ARCH,
              Eigen::SimdInstructionSetsInUse(), default_threads());
  std::printf("weights %s (%s), input %dx%d, %.2f GFLOP per frame, median of %d runs after 3 warm-up runs\n",
              a.has("weights") ? weights.c_str() : "random ViT-S/16, seed 0", "fp32", size, size, flops / 1e9, runs);

  // the GEMM ceiling: the encoder's largest product shape at batch 8, same kernels, same build
  const int g = size / enc.config().patch_size, m = 8 * (enc.config().num_prefix() + g * g);
  double ceiling[3] = {0, 0, 0};
  for (int t = 1; t <= 2; ++t) {
    ceiling[t] = gemm_gflops(m, enc.config().ffn_dim, enc.config().embed_dim, t, runs);
    std::printf("gemm ceiling %dx%dx%d, %d thread%s: %.1f GFLOPS\n", m, enc.config().ffn_dim, enc.config().embed_dim,
                t, t > 1 ? "s" : "", ceiling[t]);
  }

  double ms_b1_t2 = 0;
  const std::size_t frame = static_cast<std::size_t>(3) * size * size;
  for (int batch : {1, 8}) {
    const auto pixels = random_values(batch * frame, 3);
    for (int t = 1; t <= 2; ++t) {
      engine::VitWorkspace ws(enc, {.max_batch = batch, .max_height = size, .max_width = size, .threads = t});
      const double ms = median_ms(3, runs, [&] { enc.forward(pixels, batch, size, size, ws); }) / batch;
      const double gf = flops / (ms * 1e6);
      std::printf("encoder batch %d, %d thread%s: %.1f ms/frame, %.1f GFLOPS (%.0f%% of the ceiling)\n", batch, t,
                  t > 1 ? "s" : "", ms, gf, 100 * gf / ceiling[t]);
      if (batch == 1 && t == 2) ms_b1_t2 = ms;
    }
  }

  double ratio = std::nan("");
  const std::string ref = a.has("torch-reference") ? a.get("torch-reference") : (self_dir() / "relnwm-torch-reference").string();
  if (a.has("no-torch")) {
    std::printf("libtorch reference: skipped (--no-torch)\n");
  } else if (!fs::exists(ref)) {
    std::printf("libtorch reference: not built (%s absent: configure with libtorch)\n", ref.c_str());
  } else {
    const std::string input = (tmp / "input.safetensors").string();
    const auto pixels = random_values(frame, 3);
    const engine::TensorToWrite t[] = {{"pixel_values", {1, 3, size, size}, pixels}};
    engine::write_safetensors(input, t, {});
    if (auto ms = torch_median_ms(ref, weights, input, 2, runs)) {
      ratio = *ms / ms_b1_t2;
      std::printf("libtorch reference batch 1, 2 threads: %.1f ms/frame (relnwm is %.2fx faster)\n", *ms, ratio);
    }
  }
  std::printf("bench encoder ms_per_frame=%.2f gflops=%.1f ceiling_gflops=%.1f ratio_vs_libtorch=%.2f\n", ms_b1_t2,
              flops / (ms_b1_t2 * 1e6), ceiling[2], ratio);
  return 0;
}

}  // namespace

int cmd_bench(std::span<const std::string> argv) {
  ArgParser p("bench encoder [--weights W] [--runs N]",
              "Benchmarks that print figures. encoder: a 224x224 frame at batch 1 and 8 with 1 and 2 threads,\n"
              "the GEMM ceiling of this build, and the libtorch reference on the same input.");
  p.positionals("encoder", "what to benchmark", 1, 1)
      .option("weights", "W", "encoder weights (default: random ViT-S/16 weights, seed 0)")
      .option("runs", "N", "timed runs per case (the median is reported)", "20")
      .option("size", "S", "input size S x S", "224")
      .option("torch-reference", "PATH", "the relnwm-torch-reference executable (default: next to relnwm)")
      .flag("no-torch", "do not time the libtorch reference");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  if (a.positionals()[0] == "encoder") return bench_encoder(a);
  throw UsageError("unknown benchmark '" + a.positionals()[0] + "' (expected encoder)");
}

}  // namespace relnwm::cli
