// relnwm-torch-reference: runs the libtorch DINOv3 reference on a batch of pixel values, for
// `relnwm bench encoder` (timing libtorch) and for dumping reference outputs.
//
//   relnwm-torch-reference --weights W.safetensors --input IN.safetensors --threads N --runs R
//                          [--warmup K] [--rope-periods exact|bf16] [--out OUT.safetensors]
//
// IN holds "pixel_values" [B,3,H,W] float. Prints one JSON line to stdout:
//   {"median_ms":…, "min_ms":…, "runs":R, "threads":N, "batch":B}
// and with --out writes "cls" [B,D], "registers" [B,R,D], "patches" [B,P,D] (F32).
// Exit status: 0 success, 2 usage error, 1 any other failure (one line on stderr).
//
// Threads: --threads sets libtorch's intra-op threads and OpenBLAS's (set_torch_threads), one
// interop thread. Unless OMP_WAIT_POLICY is set, the program re-executes itself once with
// OMP_WAIT_POLICY=PASSIVE: libgomp reads it at load time, and its default (spinning workers)
// starves OpenBLAS's threads on a small machine (ViT-S/16 at 224², 2 threads on 2 cores:
// ~350 ms median spinning, ~95 ms passive).
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <optional>
#include <string>
#include <vector>

#include "engine/safetensors.hpp"
#include "tests/reference/torch_dinov3.hpp"

namespace {

constexpr const char* kUsage =
    "usage: relnwm-torch-reference --weights W.safetensors --input IN.safetensors --threads N --runs R\n"
    "                              [--warmup K] [--rope-periods exact|bf16] [--out OUT.safetensors]\n";

struct Args {
  std::string weights, input, out;
  int threads = 1;
  int runs = 0;
  int warmup = 1;
  std::optional<bool> bf16_periods;
};

struct UsageError {
  std::string message;
};

int parse_int(const std::string& flag, const std::string& value, int min) {
  std::size_t used = 0;
  int v = 0;
  try {
    v = std::stoi(value, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != value.size() || value.empty() || v < min)
    throw UsageError{flag + ": expected an integer >= " + std::to_string(min) + ", got '" + value + "'"};
  return v;
}

Args parse_args(int argc, char** argv) {
  Args a;
  bool have_threads = false;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--help" || flag == "-h") {
      std::fputs(kUsage, stdout);
      std::exit(0);
    }
    if (i + 1 >= argc) throw UsageError{flag + ": missing value"};
    const std::string value = argv[++i];
    if (flag == "--weights") {
      a.weights = value;
    } else if (flag == "--input") {
      a.input = value;
    } else if (flag == "--out") {
      a.out = value;
    } else if (flag == "--threads") {
      a.threads = parse_int(flag, value, 1);
      have_threads = true;
    } else if (flag == "--runs") {
      a.runs = parse_int(flag, value, 1);
    } else if (flag == "--warmup") {
      a.warmup = parse_int(flag, value, 0);
    } else if (flag == "--rope-periods") {
      if (value != "exact" && value != "bf16") throw UsageError{"--rope-periods: expected exact or bf16, got '" + value + "'"};
      a.bf16_periods = value == "bf16";
    } else {
      throw UsageError{"unknown argument '" + flag + "'"};
    }
  }
  if (a.weights.empty()) throw UsageError{"--weights is required"};
  if (a.input.empty()) throw UsageError{"--input is required"};
  if (!have_threads) throw UsageError{"--threads is required"};
  if (a.runs == 0) throw UsageError{"--runs is required"};
  return a;
}

std::string one_line(std::string s) {
  std::replace(s.begin(), s.end(), '\n', ' ');
  return s;
}

// Re-executes this program with OMP_WAIT_POLICY=PASSIVE unless the caller chose a policy; returns
// only when that is not needed or exec failed (then the run goes on with the default policy).
void ensure_omp_wait_policy(char** argv) {
  if (std::getenv("OMP_WAIT_POLICY")) return;
  ::setenv("OMP_WAIT_POLICY", "PASSIVE", 1);
  ::execv("/proc/self/exe", argv);
}

int run(const Args& a) {
  using namespace relnwm;
  testref::set_torch_threads(a.threads);
  at::set_num_interop_threads(1);

  auto config = testref::infer_torch_config(a.weights);
  if (a.bf16_periods) config.bf16_periods = *a.bf16_periods;
  const testref::TorchDinov3 model(testref::load_hf_weights(a.weights), config);

  const auto input = engine::SafetensorsFile::open(a.input);
  const auto* info = input.find("pixel_values");
  if (!info) throw Error(a.input + ": no tensor 'pixel_values'");
  if (info->shape.size() != 4 || info->shape[1] != 3)
    throw Error(a.input + ": pixel_values is " + info->shape_str() + ", expected [B,3,H,W]");
  auto pixels = torch::empty(info->shape, torch::kFloat32);
  input.read_f32(*info, std::span<float>(pixels.data_ptr<float>(), static_cast<std::size_t>(pixels.numel())));
  const auto batch = pixels.size(0);

  testref::TorchDinov3::Output out;
  for (int i = 0; i < a.warmup; ++i) out = model.forward(pixels);
  std::vector<double> ms;
  for (int i = 0; i < a.runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    out = model.forward(pixels);
    const auto t1 = std::chrono::steady_clock::now();
    ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  const auto n = ms.size();
  const double median = n % 2 ? ms[n / 2] : 0.5 * (ms[n / 2 - 1] + ms[n / 2]);

  // outputs first, so that a printed line means the whole run succeeded
  if (!a.out.empty()) {
    auto to_write = [](const std::string& name, const torch::Tensor& t) {
      return engine::TensorToWrite{name, t.sizes().vec(),
                                   std::span<const float>(t.data_ptr<float>(), static_cast<std::size_t>(t.numel())),
                                   engine::DType::F32};
    };
    const std::vector<engine::TensorToWrite> tensors = {to_write("cls", out.cls), to_write("registers", out.registers),
                                                        to_write("patches", out.patches)};
    engine::write_safetensors(a.out, tensors, {{"producer", "relnwm-torch-reference"}});
  }
  std::printf("{\"median_ms\":%.4f,\"min_ms\":%.4f,\"runs\":%d,\"threads\":%d,\"batch\":%lld}\n", median, ms.front(),
              a.runs, a.threads, static_cast<long long>(batch));
  std::fflush(stdout);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  try {
    args = parse_args(argc, argv);
  } catch (const UsageError& e) {
    std::fprintf(stderr, "relnwm-torch-reference: %s (see --help)\n", e.message.c_str());
    return 2;
  }
  ensure_omp_wait_policy(argv);
  try {
    return run(args);
  } catch (const c10::Error& e) {
    std::fprintf(stderr, "relnwm-torch-reference: %s\n", one_line(e.what_without_backtrace()).c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "relnwm-torch-reference: %s\n", one_line(e.what()).c_str());
  }
  return 1;
}
