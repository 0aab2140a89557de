// relnwm encode, relnwm encoder init.
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <thread>

#include "engine/core/config.hpp"
#include "engine/preprocess.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "robot/image_io.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cpus.hpp"

namespace relnwm::cli {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

engine::RopePeriods parse_periods(const std::string& s) {
  if (s == "exact") return engine::RopePeriods::exact;
  if (s == "bf16") return engine::RopePeriods::bf16;
  throw UsageError("--rope-periods: expected exact or bf16, got '" + s + "'");
}

}  // namespace

int default_threads() { return server::available_cpus(); }

int cmd_encode(std::span<const std::string> argv) {
  ArgParser p("encode IMAGE... --weights W [--pool P] [--out FILE.safetensors]",
              "Encodes images with the DINOv3 encoder (HF preprocessing: RGB, antialiased bilinear resize,\n"
              "ImageNet normalisation) and prints the output shapes and timings.");
  p.positionals("IMAGE...", "image files (JPEG, PNG, WebP, BMP, TIFF)", 1, -1)
      .option("weights", "W", "encoder weights (.safetensors, HF or original .pth names)")
      .option("pool", "P", "average-pool the patch grid by P x P (the world model's state_pool)", "1")
      .option("out", "FILE", "write cls [N,D], registers [N,R,D] and patches [N,P,D] as safetensors")
      .option("size", "S", "resize images to S x S (a multiple of the patch size)", "224")
      .option("threads", "N", "threads", std::to_string(default_threads()))
      .option("batch", "B", "images per forward pass", "8")
      .option("rope-periods", "exact|bf16", "RoPE period table: exact (HF model) or bf16 (original .pth)", "exact");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  const std::string weights = a.get("weights");
  const int pool = static_cast<int>(a.get_int("pool", 1, 64));
  const int size = static_cast<int>(a.get_int("size", 16, 4096));
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));
  const int max_batch = static_cast<int>(a.get_int("batch", 1, 256));
  const auto periods = parse_periods(a.get("rope-periods"));
  const auto& images = a.positionals();

  auto t0 = Clock::now();
  const auto enc = engine::VitEncoder::load(weights, periods);
  const double load_ms = ms_since(t0);
  const auto& c = enc.config();
  if (size % c.patch_size) throw UsageError("--size must be a multiple of the patch size " + std::to_string(c.patch_size));
  const int grid = size / c.patch_size;
  if (grid % pool) throw UsageError("--pool " + std::to_string(pool) + " does not divide the " + std::to_string(grid) + "x" + std::to_string(grid) + " patch grid");
  const int batch = std::min<int>(max_batch, static_cast<int>(images.size()));
  engine::VitWorkspace ws(enc, {.max_batch = batch, .max_height = size, .max_width = size, .threads = threads});
  std::printf("encoder %s: dim %d, depth %d, heads %d, %d registers, rope periods %s, loaded in %.1f ms\n",
              weights.c_str(), c.embed_dim, c.depth, c.num_heads, c.num_registers,
              std::string(config::enum_name(c.rope_periods)).c_str(), load_ms);

  const std::size_t d = c.embed_dim, n_img = images.size(), n_reg = c.num_registers;
  const std::size_t n_patch = static_cast<std::size_t>(grid) * grid, pooled = n_patch / (pool * pool);
  std::vector<float> cls(n_img * d), regs(n_img * n_reg * d), patches(n_img * pooled * d);
  const std::size_t frame = static_cast<std::size_t>(3) * size * size;
  std::vector<float> pixels(static_cast<std::size_t>(batch) * frame);
  double decode_ms = 0, prep_ms = 0, encode_ms = 0;
  for (std::size_t first = 0; first < n_img; first += batch) {
    const int nb = static_cast<int>(std::min<std::size_t>(batch, n_img - first));
    for (int b = 0; b < nb; ++b) {
      t0 = Clock::now();
      const auto img = robot::load_image(images[first + b]);
      decode_ms += ms_since(t0);
      t0 = Clock::now();
      engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(b * frame, frame), size, size);
      prep_ms += ms_since(t0);
      std::printf("image %s: %dx%d\n", images[first + b].c_str(), img.width, img.height);
    }
    t0 = Clock::now();
    enc.forward(std::span(pixels).subspan(0, nb * frame), nb, size, size, ws);
    encode_ms += ms_since(t0);
    for (int b = 0; b < nb; ++b) {
      const std::size_t i = first + b;
      std::ranges::copy(ws.cls(b), cls.begin() + i * d);
      std::ranges::copy(ws.registers(b), regs.begin() + i * n_reg * d);
      engine::pool_patch_grid(ws.patches(b), grid, grid, c.embed_dim, pool,
                              std::span(patches).subspan(i * pooled * d, pooled * d));
    }
  }
  const auto n = static_cast<std::int64_t>(n_img);
  std::printf("outputs: cls [%lld,%zu] registers [%lld,%zu,%zu] patches [%lld,%zu,%zu] (grid %dx%d, pool %d)\n",
              static_cast<long long>(n), d, static_cast<long long>(n), n_reg, d, static_cast<long long>(n), pooled, d,
              grid, grid, pool);
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  std::printf("timing: decode %.1f ms, preprocess %.1f ms, encode %.1f ms per image (%d threads, batch %d); "
              "peak RSS %.0f MB\n",
              decode_ms / n, prep_ms / n, encode_ms / n, threads, batch, ru.ru_maxrss / 1024.0);
  if (auto out = a.maybe("out")) {
    const auto dd = static_cast<std::int64_t>(d);
    const engine::TensorToWrite tensors[] = {
        {"cls", {n, dd}, cls},
        {"registers", {n, static_cast<std::int64_t>(n_reg), dd}, regs},
        {"patches", {n, static_cast<std::int64_t>(pooled), dd}, patches},
    };
    config::Json names = config::Json::array();
    for (const auto& im : images) names.push_back(im);
    engine::write_safetensors(*out, tensors,
                              {{"relnwm.images", names.dump()},
                               {"relnwm.weights", weights},
                               {"relnwm.grid", std::to_string(grid / pool) + "x" + std::to_string(grid / pool)},
                               {"relnwm.pool", std::to_string(pool)},
                               {"relnwm.vit_config", config::to_json(c).dump()}});
    std::printf("wrote %s\n", out->c_str());
  }
  return 0;
}

int cmd_encoder(std::span<const std::string> argv) {
  ArgParser p("encoder init --seed N --out FILE [--layout hf|pth] [--config FILE.json]",
              "Writes deterministic random DINOv3 weights (a portable generator: the same file on every\n"
              "platform). Not a trained model; for tests. `relnwm encoder train --help` trains one on posed frames.");
  p.positionals("init", "the action", 1, 1)
      .option("seed", "N", "random seed", "0")
      .option("out", "FILE", "output .safetensors")
      .option("layout", "hf|pth", "tensor names: the HF port or the original checkpoint", "hf")
      .option("config", "FILE", "architecture as JSON (fields below); default DINOv3 ViT-S/16")
      .epilog("architecture fields (--config):\n" + config::describe<engine::VitConfig>(""));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  if (a.positionals()[0] != "init") throw UsageError("unknown action '" + a.positionals()[0] + "' (expected init or train)");
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const std::string out = a.get("out");
  const std::string layout_s = a.get("layout");
  if (layout_s != "hf" && layout_s != "pth") throw UsageError("--layout: expected hf or pth, got '" + layout_s + "'");
  engine::VitConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<engine::VitConfig>(config::load_file(*path), "");
  const auto t0 = Clock::now();
  const auto w = engine::init_vit_weights(cfg, seed);
  engine::write_vit_weights(out, cfg, w, layout_s == "hf" ? engine::WeightsLayout::hf : engine::WeightsLayout::pth,
                            {{"relnwm.encoder_id", "dinov3_vits16_random_seed" + std::to_string(seed)},
                             {"relnwm.init_seed", std::to_string(seed)}});
  std::printf("wrote %s: random %s-layout weights (seed %llu, dim %d, depth %d) in %.0f ms\n", out.c_str(),
              layout_s.c_str(), static_cast<unsigned long long>(seed), cfg.embed_dim, cfg.depth, ms_since(t0));
  return 0;
}

}  // namespace relnwm::cli
