// relnwm eval navigate: closed-loop image-goal navigation in simulated worlds never used for
// training (server/eval/navigate_eval.hpp), through the navigator the server runs.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>

#include "engine/core/config.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"
#include "server/cli/progress.hpp"
#include "server/navigator.hpp"

#if RELNWM_WITH_SIM
#include "server/eval/navigate_eval.hpp"
#endif

namespace relnwm::cli {

std::string eval_model_path(const ParsedArgs& a) {
  // the shipped demo model by default (config/demo/, made by config/demo/make-demo-model.sh)
  const std::string shipped = config_dir().empty() ? std::string() : config_dir() + "/demo/model.safetensors";
  if (!a.has("model") && (shipped.empty() || !std::filesystem::exists(shipped)))
    throw UsageError("no --model, and no shipped demo model at " + (shipped.empty() ? std::string("config/demo/model.safetensors") : shipped) +
                     " (config/demo/make-demo-model.sh makes it)");
  return a.has("model") ? a.get("model") : shipped;
}

engine::Precision precision_arg(const ParsedArgs& a) {
  if (!a.has("precision")) return engine::Precision::fp32;
  const auto p = config::enum_value<engine::Precision>(a.get("precision"));
  if (!p) throw UsageError("--precision: expected fp32, bf16 or fp16, got '" + a.get("precision") + "'");
  return *p;
}

engine::VitEncoder encoder_for_model(const std::string& weights, const engine::WorldModelConfig& mc,
                                     const std::string& model_path, const std::string& how_to_set,
                                     engine::Precision precision) {
  constexpr const char* kRandom = "dinov3_vits16_random_seed0";
  std::string path = weights;
  if (path.empty() && mc.encoder_id != kRandom) {
    const std::string shipped = config_dir().empty() ? std::string() : config_dir() + "/demo/encoder.safetensors";
    if (!shipped.empty() && std::filesystem::exists(shipped) && encoder_id_of(shipped) == mc.encoder_id) path = shipped;
  }
  const std::string encoder_id = path.empty() ? kRandom : encoder_id_of(path);
  if (encoder_id != mc.encoder_id)
    throw Error(model_path + ": the model was made for encoder '" + mc.encoder_id + "' but the encoder is '" + encoder_id +
                "'" + (weights.empty() ? " (neither the shipped demo encoder nor the random ViT-S/16: " + how_to_set + ")" : ""));
  return path.empty() ? engine::VitEncoder(engine::VitConfig{}, engine::init_vit_weights(engine::VitConfig{}, 0), precision)
                      : engine::VitEncoder::load(path, {}, precision);
}

std::optional<server::Recognizer> load_recognizer(const std::string& weights, std::optional<engine::VitEncoder>& storage) {
  if (weights.empty()) return std::nullopt;
  storage.emplace(engine::VitEncoder::load(weights));
  const EncoderDefaults d = encoder_defaults_of(weights);
  return server::Recognizer{&*storage, d.image_size, d.state_pool};
}

engine::VitEncoder eval_encoder(const ParsedArgs& a, const engine::WorldModelConfig& mc, const std::string& model_path,
                                engine::Precision precision) {
  return encoder_for_model(a.has("weights") ? a.get("weights") : "", mc, model_path, "pass --weights", precision);
}

int eval_navigate(std::span<const std::string> argv) {
  ArgParser p("eval navigate --seed S --episodes N --json FILE [--model M] [--weights E] [--config FILE]",
              "Image-goal episodes in procedural worlds of seeds training never used: a start pose, a goal photo\n"
              "rendered 2-5 m of free path away, the navigator plans and walks until it declares arrival or the step\n"
              "limit; simulated time runs on while the planner thinks (--clock). Writes FILE (summary + one record per\n"
              "episode), FILE.md and a top-down PNG per episode beside it.\n"
              "Resumable: each finished episode goes to FILE's .episodes.jsonl journal; the same command again (or\n"
              "with more episodes) starts after them.");
  p.option("seed", "S", "evaluation seed (episode i uses the world of a hash of S and i)", "1000")
      .option("episodes", "N", "episodes", "20")
      .option("json", "FILE", "results as JSON")
      .option("model", "M", "world model (default: the shipped demo model, config/demo/model.safetensors)")
      .option("weights", "E", "encoder weights (default: the model's: the shipped demo encoder, or the random ViT-S/16 of seed 0)")
      .option("recognition-weights", "E",
              "a second encoder that decides what looks like the goal (arrival, look-arounds; the config's arrival_* "
              "thresholds are on its energy) while the model plans on its own encoder's states")
      .option("config", "FILE", "evaluation config as JSON (fields below)")
      .option("clock", "C",
              "simulated time while the planner thinks: measured (the plan's compute time x --latency-factor), fixed "
              "(the config's fixed_latency_s), frozen (stands still: a diagnostic); default: the config's (measured)")
      .option("latency-factor", "F", "with --clock measured: latency = F x the plan's compute time (default: the config's, 1)")
      .flag("goal-in-view", "diagnostic: goals in a straight, free line of sight, the start facing them (the config's goal_in_view)")
      .option("threads", "N", "threads of the encoder and the rollouts (they take turns here)", std::to_string(default_threads()))
      .flag("no-progress", "plain log lines even on a terminal");
#if RELNWM_WITH_SIM
  p.epilog("config fields (--config):\n" + config::describe<server::NavigateEvalConfig>(""));
#endif
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
#if !RELNWM_WITH_SIM
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure)");
#else
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const int episodes = static_cast<int>(a.get_int("episodes", 1, 100000));
  const std::string json_path = a.get("json");
  const std::string model_path = eval_model_path(a);
  server::NavigateEvalConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<server::NavigateEvalConfig>(config::load_file(*path), "");
  cfg.navigator.threads = static_cast<int>(a.get_int("threads", 1, 256));
  cfg.navigator.encoder_threads = 0;  // as the rollouts: nothing runs beside the encoder here
  if (auto c = a.maybe("clock")) {
    const auto clock = config::enum_value<server::PlanClock>(*c);
    if (!clock) throw UsageError("--clock: expected measured, fixed or frozen, got '" + *c + "'");
    cfg.clock = *clock;
  }
  if (a.has("latency-factor")) cfg.latency_factor = a.get_double("latency-factor");
  if (a.has("goal-in-view")) cfg.goal_in_view = true;
  cfg.validate();
  const auto [mc, mw] = engine::read_world_model(engine::SafetensorsFile::open(model_path));
  const engine::WorldModel model(mc, mw);
  const engine::VitEncoder encoder = eval_encoder(a, mc, model_path, cfg.navigator.precision);
  const std::string recognition_path = a.has("recognition-weights") ? a.get("recognition-weights") : std::string();
  std::optional<engine::VitEncoder> recognition_encoder;
  const auto recognizer = load_recognizer(recognition_path, recognition_encoder);
  if (recognizer) {
    std::printf("eval navigate: recognition by %s (%d px, pool %d): arrival_* thresholds on its energy\n",
                recognition_path.c_str(), recognizer->image_size, recognizer->state_pool);
  }
  std::printf("eval navigate: %d episodes, seed %llu, model %s (D %d, depth %d), encoder %s\n", episodes,
              static_cast<unsigned long long>(seed), model_path.c_str(), mc.dim, mc.depth,
              a.has("weights") ? a.get("weights").c_str() : "random ViT-S/16 seed 0");
  std::fflush(stdout);

  const std::filesystem::path json_file(json_path);
  if (json_file.has_parent_path()) std::filesystem::create_directories(json_file.parent_path());
  const std::string stem = (json_file.parent_path() / json_file.stem()).string();
  std::vector<server::EpisodeResult> results;
  // The journal: one line per finished episode, so that an interrupted evaluation resumes (a run
  // of 50 episodes takes hours on two cores). Its first line names the run; another run's is refused.
  const std::string journal_path = stem + ".episodes.jsonl";
  const config::Json run_id = {{"journal", 1},
                               {"seed", seed},
                               {"model", model_path},
                               {"model_bytes", std::filesystem::file_size(model_path)},
                               {"weights", a.has("weights") ? a.get("weights") : std::string()},
                               {"recognition_weights", recognition_path},
                               {"config", config::to_json(cfg)}};
  if (std::filesystem::exists(journal_path)) {
    std::ifstream in(journal_path);
    std::string line;
    int n = 0;
    while (std::getline(in, line)) {
      ++n;
      config::Json j;
      try {
        j = config::Json::parse(line);
      } catch (const std::exception&) {
        if (in.peek() == EOF) break;  // a last line cut short by the interruption
        throw Error(journal_path + ":" + std::to_string(n) + ": not JSON");
      }
      if (n == 1) {
        if (j != run_id)
          throw Error(journal_path + ": a journal of another run (seed, model or config differ): delete it to start over");
        continue;
      }
      server::EpisodeResult e;
      try {
        e = server::episode_from_json(j);
      } catch (const std::exception& x) {  // a journal of an older relnwm, or edited by hand
        throw Error(journal_path + ":" + std::to_string(n) + ": not an episode record (" + x.what() +
                    "): delete the journal to start over");
      }
      if (e.index == static_cast<int>(results.size()) && e.index < episodes) results.push_back(std::move(e));
    }
    if (!results.empty())
      std::printf("eval navigate: resuming after %zu finished episodes (%s)\n", results.size(), journal_path.c_str());
  }
  {  // rewrite what was read (drops a torn last line), then append
    std::ofstream out(journal_path, std::ios::trunc);
    out << run_id.dump() << "\n";
    for (const auto& e : results) out << server::episode_json(e).dump() << "\n";
    if (!out) throw Error(journal_path + ": cannot write");
  }
  std::ofstream journal(journal_path, std::ios::app);
  Progress progress("eval navigate", episodes, "episodes", a.has("no-progress") ? 0 : -1);
  for (int i = static_cast<int>(results.size()); i < episodes; ++i) {
    results.push_back(server::run_episode(cfg, encoder, model, server::episode_seed(seed, i), i, recognizer));
    journal << server::episode_json(results.back()).dump() << "\n" << std::flush;
    server::write_episode_png(stem + "_episode_" + std::to_string(i) + ".png", cfg, results.back());
    const auto s = server::summarize(results);
    char detail[96];
    std::snprintf(detail, sizeof detail, "success=%.0f%% spl=%.2f reached=%.0f%%", 100 * s.success_rate, s.spl,
                  100 * s.reached_rate);
    progress.update(i + 1, detail);
  }
  const auto summary = server::summarize(results);
  const std::string md = server::navigate_markdown(summary, results);
  std::ofstream(json_path) << server::navigate_json(cfg, summary, results).dump(2) << "\n";
  std::ofstream(stem + ".md") << "# relnwm eval navigate\n\nseed " << seed << ", model " << model_path << "\n\n" << md;
  progress.finish("success rate " + std::to_string(summary.success_rate) + ", SPL " + std::to_string(summary.spl));
  std::printf("%s\nwrote %s, %s.md and %s_episode_<i>.png\n", md.c_str(), json_path.c_str(), stem.c_str(), stem.c_str());
  return 0;
#endif
}

}  // namespace relnwm::cli
