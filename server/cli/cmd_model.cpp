// relnwm model init: deterministic random world-model weights (for tests and the demo while no
// trained model exists).
#include <chrono>
#include <cstdio>
#include <limits>

#include "engine/core/config.hpp"
#include "engine/world_model.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

namespace relnwm::cli {

int cmd_model(std::span<const std::string> argv) {
  ArgParser p("model init --out FILE [--seed N] [--config FILE.json] [--spec-init]",
              "Writes deterministic random world-model weights (../shared/spec/world-model.md §6; a portable\n"
              "generator: the same file on every platform). Not a trained model. By default every tensor is\n"
              "random, so that a plan exercises every path; --spec-init zeroes film, tokenfuser.mix and\n"
              "head.out as spec §3 does (the model then predicts \"no change\").");
  p.positionals("init", "the action", 1, 1)
      .option("seed", "N", "random seed", "0")
      .option("out", "FILE", "output .safetensors")
      .option("config", "FILE", "architecture as JSON (fields below); default: the spec's starting point")
      .flag("spec-init", "zero-initialise film, tokenfuser.mix and head.out (spec §3)")
      .epilog("architecture fields (--config):\n" + config::describe<engine::WorldModelConfig>(""));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  if (a.positionals()[0] != "init") throw UsageError("unknown action '" + a.positionals()[0] + "' (expected init)");
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const std::string out = a.get("out");
  engine::WorldModelConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<engine::WorldModelConfig>(config::load_file(*path), "");
  cfg.validate();
  const auto t0 = std::chrono::steady_clock::now();
  const bool spec_init = a.has("spec-init");
  const auto w = engine::init_world_model_weights(cfg, seed, spec_init);
  engine::write_world_model(out, cfg, w,
                            {{"relnwm.init_seed", std::to_string(seed)},
                             {"relnwm.init", spec_init ? "random, spec zero-init" : "random, all tensors"}});
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  std::printf("wrote %s: random world model (seed %llu, T %d, M %d, Ds %d, D %d, depth %d%s) in %.0f ms\n", out.c_str(),
              static_cast<unsigned long long>(seed), cfg.history, cfg.state_tokens(), cfg.state_dim, cfg.dim, cfg.depth,
              spec_init ? ", spec zero-init" : "", ms);
  return 0;
}

}  // namespace relnwm::cli
