// relnwm eval arrival: where should arrival_energy be? The navigator declares arrival when
// 1 − cos(observation, goal) falls to arrival_energy (spec §7); this measures that energy against
// the true distance to the goal. Goals at free poses of procedural worlds (a seed disjoint from
// eval navigate's), observations at free poses around each goal facing about the same way (the
// hard case: a robot near the goal looking elsewhere is far from it in the features anyway), and
// for each threshold the share of declared arrivals that would be within the success radius.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>

#include "engine/core/config.hpp"
#include "engine/preprocess.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/dispatch.hpp"
#include "server/cli/progress.hpp"
#if RELNWM_WITH_SIM
#include "robot/sim/simulator.hpp"
#include "server/eval/navigate_eval.hpp"
#include "server/navigator.hpp"
#endif

namespace relnwm::cli {

int eval_arrival(std::span<const std::string> argv) {
  ArgParser p("eval arrival --json FILE [--seed S] [--goals N] [--views K] [--model M] [--weights E] [--config FILE]",
              "Calibrates the navigator's arrival_energy: for N goal poses in procedural worlds (seed S, disjoint from\n"
              "eval navigate's) and K free poses around each (0-3.5 m, heading within 45 degrees of the goal's), the\n"
              "energy 1 - cos between the pooled states of the two views; prints the energy by distance and, per\n"
              "threshold, the share of views at or below it that are within the success radius (precision) and the\n"
              "share of views within 0.5 m that are at or below it (recall). Writes FILE with every sample.");
  p.option("seed", "S", "world seed base", "2000")
      .option("goals", "N", "goal poses (one world each)", "40")
      .option("views", "K", "observation poses per goal", "12")
      .option("json", "FILE", "samples and the threshold table as JSON")
      .option("model", "M", "world model: its state pooling and encoder id (default: the shipped demo model)")
      .option("weights", "E", "encoder weights (default: the deterministic random ViT-S/16 of seed 0, as the demo)")
      .option("config", "FILE", "an eval navigate config (its sim, success radius and navigator image size)")
      .option("features", "F", "state (the model's pooled state, what the navigator compares) | patches (every patch) | cls", "state")
      .option("max-heading-deg", "D", "observation headings within this of the goal's (degrees)", "45")
      .option("precision", "P", "the recommended threshold is the largest with at least this precision", "0.95")
      .option("threads", "N", "threads", std::to_string(default_threads()));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
#if !RELNWM_WITH_SIM
  throw Error("this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure)");
#else
  namespace sim = robot::sim;
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const int goals = static_cast<int>(a.get_int("goals", 1, 10000)), views = static_cast<int>(a.get_int("views", 1, 1000));
  const double want = std::stod(a.get("precision"));
  const double max_heading = std::stod(a.get("max-heading-deg")) * M_PI / 180;
  if (!(max_heading >= 0 && max_heading <= M_PI)) throw UsageError("--max-heading-deg: must be in [0, 180]");
  if (!(want > 0 && want <= 1)) throw UsageError("--precision: must be in (0, 1]");
  const std::string model_path = eval_model_path(a);
  server::NavigateEvalConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<server::NavigateEvalConfig>(config::load_file(*path), "");
  const auto [mc, mw] = engine::read_world_model(engine::SafetensorsFile::open(model_path));
  const engine::VitEncoder encoder = eval_encoder(a, mc, model_path);  // refuses a model made for another encoder
  const int size = engine::image_size_for(mc, encoder.config(), cfg.navigator.image_size);
  const int grid = size / encoder.config().patch_size;
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));
  const std::string features = a.get("features");
  if (features != "state" && features != "patches" && features != "cls")
    throw UsageError("--features: state, patches or cls (got '" + features + "')");
  engine::VitWorkspace ws(encoder, {.max_batch = views + 1, .max_height = size, .max_width = size, .threads = threads});
  const std::size_t frame = static_cast<std::size_t>(3) * size * size, state = static_cast<std::size_t>(mc.state_tokens()) * mc.state_dim;
  std::vector<float> pixels((views + 1) * frame), states((views + 1) * state);

  struct Sample {
    int goal;
    double distance, heading;
    float energy;
  };
  std::vector<Sample> samples;
  Progress progress("eval arrival", goals, "goals", -1);
  for (int g = 0; g < goals; ++g) {
    const std::uint64_t world_seed = server::episode_seed(seed, g);
    sim::Simulator s(cfg.sim, world_seed);
    const auto& occ = s.world().grid;
    engine::Rng rng(world_seed, engine::Rng::stream_of("arrival"));
    const sim::Pose2 goal = occ.sample_free_pose(rng, std::max(cfg.goal_clearance_m, cfg.sim.robot.radius));
    std::vector<sim::Pose2> poses = {goal};
    for (int attempt = 0; attempt < 10000 && static_cast<int>(poses.size()) <= views; ++attempt) {
      const double r = 3.5 * std::sqrt(rng.uniform()), phi = 2 * M_PI * rng.uniform();
      const sim::Pose2 o{goal.x + r * std::cos(phi), goal.y + r * std::sin(phi), goal.yaw + (2 * rng.uniform() - 1) * max_heading};
      if (occ.is_free(o.x, o.y, cfg.sim.robot.radius) &&
          std::isfinite(occ.geodesic_distance(goal.x, goal.y, o.x, o.y, cfg.sim.robot.radius)))
        poses.push_back(o);
    }
    const int n = static_cast<int>(poses.size());
    for (int i = 0; i < n; ++i) {
      const auto img = sim::to_rgb_image(s.render_at(poses[i]));
      engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(i * frame, frame), size, size);
    }
    encoder.forward(std::span(pixels).first(n * frame), n, size, size, ws);
    const int dim = encoder.config().embed_dim;
    auto energy = [&](int i) -> float {
      if (features == "patches") return server::Navigator::energy(ws.patches(i), ws.patches(0), grid * grid, dim);
      if (features == "cls") return server::Navigator::energy(ws.cls(i), ws.cls(0), 1, dim);
      return server::Navigator::energy(std::span(states).subspan(i * state, state), std::span(states).first(state),
                                       mc.state_tokens(), mc.state_dim);
    };
    for (int i = 0; i < n; ++i)
      engine::pool_patch_grid(ws.patches(i), grid, grid, dim, mc.state_pool, std::span(states).subspan(i * state, state));
    for (int i = 1; i < n; ++i)
      samples.push_back({g, std::hypot(poses[i].x - goal.x, poses[i].y - goal.y),
                         std::abs(engine::wrap_angle(poses[i].yaw - goal.yaw)), energy(i)});
    progress.update(g + 1, std::to_string(samples.size()) + " views");
  }
  progress.finish(std::to_string(samples.size()) + " views");

  // energy by distance
  const double bins[] = {0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.5};
  std::string md = "| distance (m) | views | energy p10 | median | p90 |\n|---|---|---|---|---|\n";
  config::Json by_distance = config::Json::array();
  for (std::size_t b = 0; b + 1 < std::size(bins); ++b) {
    std::vector<float> e;
    for (const auto& s : samples)
      if (s.distance >= bins[b] && s.distance < bins[b + 1]) e.push_back(s.energy);
    std::sort(e.begin(), e.end());
    auto q = [&](double f) { return e.empty() ? NAN : e[static_cast<std::size_t>(f * (e.size() - 1))]; };
    char buf[160];
    std::snprintf(buf, sizeof buf, "| %.1f-%.1f | %zu | %.4f | %.4f | %.4f |\n", bins[b], bins[b + 1], e.size(), q(0.1), q(0.5), q(0.9));
    md += buf;
    by_distance.push_back({{"from_m", bins[b]}, {"to_m", bins[b + 1]}, {"views", e.size()}, {"p10", q(0.1)},
                           {"median", q(0.5)}, {"p90", q(0.9)}});
  }
  // thresholds
  md += "\n| arrival_energy | declared | precision (within " + std::to_string(cfg.success_radius_m).substr(0, 4) +
        " m) | recall (views within 0.5 m) |\n|---|---|---|---|\n";
  config::Json table = config::Json::array();
  double best = 0;
  int near = 0;
  for (const auto& s : samples) near += s.distance <= 0.5;
  for (int k = 1; k <= 30; ++k) {
    const double thr = 0.005 * k;
    int declared = 0, good = 0, hit = 0;
    for (const auto& s : samples) {
      if (s.energy > thr) continue;
      ++declared;
      good += s.distance <= cfg.success_radius_m;
      hit += s.distance <= 0.5;
    }
    const double precision = declared ? static_cast<double>(good) / declared : 1.0;
    const double recall = near ? static_cast<double>(hit) / near : 0.0;
    if (precision >= want && declared > 0) best = thr;
    char buf[160];
    std::snprintf(buf, sizeof buf, "| %.3f | %d | %.3f | %.3f |\n", thr, declared, precision, recall);
    md += buf;
    table.push_back({{"arrival_energy", thr}, {"declared", declared}, {"precision", precision}, {"recall", recall}});
  }
  char rec[200];
  std::snprintf(rec, sizeof rec, "\nrecommended arrival_energy: %.3f (the largest with precision >= %.2f)\n", best, want);
  md += rec;
  std::printf("%s", md.c_str());
  config::Json out = {{"seed", seed},
                      {"max_heading_deg", max_heading * 180 / M_PI},
                      {"features", features},
                      {"goals", goals},
                      {"model", model_path},
                      {"success_radius_m", cfg.success_radius_m},
                      {"recommended_arrival_energy", best},
                      {"precision_target", want},
                      {"by_distance", by_distance},
                      {"thresholds", table},
                      {"samples", config::Json::array()}};
  for (const auto& s : samples)
    out["samples"].push_back({{"goal", s.goal}, {"distance_m", s.distance}, {"heading_rad", s.heading}, {"energy", s.energy}});
  const std::filesystem::path json_file(a.get("json"));
  if (json_file.has_parent_path()) std::filesystem::create_directories(json_file.parent_path());
  std::ofstream(json_file) << out.dump(1) << "\n";
  std::ofstream(json_file.parent_path() / (json_file.stem().string() + ".md")) << "# relnwm eval arrival\n\n" << md;
  return 0;
#endif
}

}  // namespace relnwm::cli
