// relnwm plan: one CEM plan (../shared/spec/world-model.md §7) from T context images to a goal image:
// encode with the DINOv3 encoder, pool to the world model's states, roll out candidates with the
// batched, cached rollout (§5), print the best action sequence and its trajectory.
#include <chrono>
#include <cstdio>
#include <limits>

#include "engine/cem_planner.hpp"
#include "engine/core/config.hpp"
#include "engine/preprocess.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "engine/world_model_rollout.hpp"
#include "robot/image_io.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"

namespace relnwm::cli {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

config::Json pose_json(const engine::Pose2& p) { return config::Json::array({p.x, p.y, p.theta}); }

config::Json poses_json(std::span<const engine::Pose2> poses) {
  config::Json a = config::Json::array();
  for (const auto& p : poses) a.push_back(pose_json(p));
  return a;
}

// [H, 3] normalised actions as rows.
config::Json actions_json(std::span<const float> a) {
  config::Json out = config::Json::array();
  for (std::size_t i = 0; i + 2 < a.size(); i += 3) out.push_back(config::Json::array({a[i], a[i + 1], a[i + 2]}));
  return out;
}

}  // namespace

int cmd_plan(std::span<const std::string> argv_in) {
  ArgParser p("plan --context IMG... --goal IMG [--model M] [--weights E] [--json] [--config planner.json] [--seed N] "
              "[--threads N] [--precision P]",
              "One CEM plan towards a goal image (spec §7): encodes the T context images (oldest first) and the\n"
              "goal with the encoder, rolls out candidate action sequences with the world model and prints the\n"
              "lowest-energy one (per-step displacements in metres / radians, the trajectory, the energy) and the\n"
              "time of every phase. --json prints the whole plan: best, the final iteration's candidates with\n"
              "their trajectories and energies, the action bounds and the timings. Poses are [x, y, theta]:\n"
              "metres and radians in the robot frame at plan time (x forward, y left); actions are normalised\n"
              "(x, y in metres / metric_waypoint_spacing, theta in radians).");
  p.option("model", "M", "world model (.safetensors, relnwm-world-model/1; default: the shipped demo model)")
      .option("weights", "E", "encoder weights (.safetensors, HF or original .pth names; default: the model's, as eval navigate)")
      .option("context", "IMG...", "the T context images, oldest first (T = the model's history)")
      .option("goal", "IMG", "the goal image")
      .option("config", "FILE", "planner configuration as JSON (fields below); default: spec §7")
      .option("seed", "N", "random seed (overrides the config's seed)")
      .option("threads", "N", "threads", std::to_string(default_threads()))
      .flag("json", "print the whole plan as JSON on stdout")
      .option("precision", "P", "the encoder's and the rollouts' products: fp32, bf16 (AVX512-BF16) or fp16 (Armv8.2-A FP16)", "fp32")
      .epilog("planner fields (--config):\n" + config::describe<engine::PlannerConfig>(""));

  // --context takes every following argument up to the next option
  std::vector<std::string> argv, context;
  bool saw_context = false;
  for (std::size_t i = 0; i < argv_in.size(); ++i) {
    if (argv_in[i] != "--context") {
      argv.push_back(argv_in[i]);
      continue;
    }
    saw_context = true;
    while (i + 1 < argv_in.size() && argv_in[i + 1].rfind("--", 0) != 0) context.push_back(argv_in[++i]);
  }
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  if (!saw_context) throw UsageError("missing required option --context");
  if (context.empty()) throw UsageError("--context needs the T context images (IMG...)");
  const std::string goal_path = a.get("goal");
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));
  const bool json = a.has("json");

  engine::PlannerConfig pc;
  if (auto path = a.maybe("config")) pc = config::from_json<engine::PlannerConfig>(config::load_file(*path), "");
  if (a.has("seed")) pc.seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));

  // load and check
  const std::string model_path = eval_model_path(a);
  auto t0 = Clock::now();
  const auto model = engine::WorldModel::load(model_path);
  const double load_model_ms = ms_since(t0);
  t0 = Clock::now();
  // given weights are used as they are (any encoder whose states fit the model); else the model's own
  const engine::Precision precision = precision_arg(a);
  const auto enc = a.has("weights") ? engine::VitEncoder::load(a.get("weights"), {}, precision)
                                    : encoder_for_model("", model.config(), model_path, "pass --weights", precision);
  const std::string weights_path = a.has("weights") ? a.get("weights") : "(the model's: " + model.config().encoder_id + ")";
  const double load_encoder_ms = ms_since(t0);
  const auto& mc = model.config();
  const auto& ec = enc.config();
  const int kSize = engine::image_size_for(mc, ec);
  const int t = mc.history, m = mc.state_tokens(), ds = mc.state_dim, grid = kSize / ec.patch_size;
  if (static_cast<int>(context.size()) != t)
    throw UsageError("--context: " + std::to_string(context.size()) + " image" + (context.size() == 1 ? "" : "s") +
                     " given, but the model " + model_path + " needs history T = " + std::to_string(t));
  pc = engine::fit_to_model(std::move(pc), mc);
  pc.validate();

  // decode, preprocess, encode the T context images and the goal in one batch
  std::vector<std::string> images = context;
  images.push_back(goal_path);
  const int n_img = static_cast<int>(images.size());
  const std::size_t frame = static_cast<std::size_t>(3) * kSize * kSize;
  std::vector<float> pixels(n_img * frame);
  double decode_ms = 0, prep_ms = 0;
  for (int i = 0; i < n_img; ++i) {
    t0 = Clock::now();
    const auto img = robot::load_image(images[i]);
    decode_ms += ms_since(t0);
    t0 = Clock::now();
    engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(i * frame, frame), kSize, kSize);
    prep_ms += ms_since(t0);
  }
  engine::VitWorkspace ws(enc, {.max_batch = n_img, .max_height = kSize, .max_width = kSize, .threads = threads});
  t0 = Clock::now();
  enc.forward(pixels, n_img, kSize, kSize, ws);
  const std::size_t state = static_cast<std::size_t>(m) * ds;
  std::vector<float> history(t * state), goal(state);
  for (int i = 0; i < n_img; ++i)
    engine::pool_patch_grid(ws.patches(i), grid, grid, ec.embed_dim, mc.state_pool,
                            i < t ? std::span(history).subspan(i * state, state) : std::span(goal));
  const double encode_ms = ms_since(t0);

  // plan
  engine::WorldModelRollout rollout(model, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = threads, .precision = precision});
  t0 = Clock::now();
  rollout.observe(history);
  const double observe_ms = ms_since(t0);
  engine::CemPlanner planner(pc);
  const int horizon = pc.horizon;
  const engine::Plan plan = planner.plan([&](std::span<const float> actions, int samples, std::span<float> energies) {
    rollout.rollout(actions, samples, horizon, goal, energies, pc.energy == engine::EnergyMode::all);
  });

  const auto& tm = plan.timings;
  if (json) {
    config::Json j;
    j["horizon"] = plan.horizon;
    j["samples"] = plan.samples;
    j["iterations"] = plan.iterations;
    j["seed"] = pc.seed;
    j["metric_waypoint_spacing"] = pc.metric_waypoint_spacing;
    j["step_seconds"] = pc.step_seconds;
    j["bounds"] = {{"lower", planner.lower_bound()}, {"upper", planner.upper_bound()}};
    j["best"] = {{"actions", actions_json(plan.best_actions)},
                 {"actions_metric", poses_json(plan.best_actions_metric)},
                 {"trajectory", poses_json(plan.best_trajectory)},
                 {"energy", plan.best_energy}};
    config::Json cands = config::Json::array();
    const std::size_t h = static_cast<std::size_t>(plan.horizon);
    for (int s = 0; s < plan.samples; ++s)
      cands.push_back({{"actions", actions_json(std::span(plan.candidate_actions).subspan(s * h * 3, h * 3))},
                       {"trajectory", poses_json(std::span(plan.candidate_trajectories).subspan(s * h, h))},
                       {"energy", plan.candidate_energies[s]}});
    j["candidates"] = std::move(cands);
    j["timings"] = {{"load_encoder_ms", load_encoder_ms}, {"load_model_ms", load_model_ms},
                    {"decode_ms", decode_ms},             {"preprocess_ms", prep_ms},
                    {"encode_ms", encode_ms},             {"observe_ms", observe_ms},
                    {"sampling_ms", tm.sampling_ms},      {"energy_ms", tm.energy_ms},
                    {"refit_ms", tm.refit_ms},            {"plan_ms", tm.total_ms}};
    j["threads"] = threads;
    j["precision"] = config::enum_name(precision);
    j["image_size"] = kSize;
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }

  std::printf("encoder %s: dim %d, depth %d; world model %s: T %d, M %d, Ds %d, D %d, depth %d (%s, %s)\n",
              weights_path.c_str(), ec.embed_dim, ec.depth, model_path.c_str(), t, m, ds, mc.dim, mc.depth,
              std::string(config::enum_name(mc.action_fusion)).c_str(),
              std::string(config::enum_name(mc.history_block)).c_str());
  std::printf("planner: %d samples x %d iterations x %d steps, %d elites, %s, energy %s, seed %llu, "
              "%.3f m per unit, %.3f s per step\n",
              pc.samples, pc.iterations, pc.horizon, pc.elites, std::string(config::enum_name(pc.parameterization)).c_str(),
              std::string(config::enum_name(pc.energy)).c_str(), static_cast<unsigned long long>(pc.seed),
              pc.metric_waypoint_spacing, pc.step_seconds);
  std::printf("best plan: energy %.6f\n", plan.best_energy);
  std::printf("  step   dx [m]   dy [m] dtheta [rad]  |   x [m]    y [m] theta [rad]\n");
  for (int k = 0; k < plan.horizon; ++k) {
    const auto& d = plan.best_actions_metric[k];
    const auto& q = plan.best_trajectory[k];
    std::printf("  %4d %8.4f %8.4f %12.4f  | %7.4f %8.4f %11.4f\n", k + 1, d.x, d.y, d.theta, q.x, q.y, q.theta);
  }
  float lo = std::numeric_limits<float>::infinity(), hi = -lo;
  for (float e : plan.candidate_energies) lo = std::min(lo, e), hi = std::max(hi, e);
  std::printf("final iteration: %d candidates, energies %.6f .. %.6f\n", plan.samples, lo, hi);
  std::printf("timing: load encoder %.1f ms, load model %.1f ms, decode %.1f ms, preprocess %.1f ms, encode %.1f ms "
              "(%d images), observe %.1f ms; plan %.1f ms (sampling %.1f, rollouts %.1f, refit %.1f) with %d threads\n",
              load_encoder_ms, load_model_ms, decode_ms, prep_ms, encode_ms, n_img, observe_ms, tm.total_ms,
              tm.sampling_ms, tm.energy_ms, tm.refit_ms, threads);
  return 0;
}

}  // namespace relnwm::cli
