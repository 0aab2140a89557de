// relnwm dataset encode: a GNM-layout dataset -> the trainer's feature cache (docs/feature-cache.md),
// resumable. relnwm dataset generate: the simulator's recorder (an exploration policy in procedural
// worlds -> a GNM-layout dataset, docs/datasets.md), when the build has the simulator.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>

#include "engine/feature_cache.hpp"
#include "engine/preprocess.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/progress.hpp"

#if RELNWM_WITH_SIM
#include "engine/core/config.hpp"
#include "engine/rng.hpp"
#include "robot/sim/explorer.hpp"
#include "robot/sim/simulator.hpp"
#endif

namespace relnwm::cli {

// The id a cache and the models trained on it carry: what the weights file says it is, else the
// architecture (the official HF file has no relnwm metadata).
std::string encoder_id_of(const std::string& weights) {
  const auto f = engine::SafetensorsFile::open(weights);
  const auto it = f.metadata().find("relnwm.encoder_id");
  return it != f.metadata().end() ? it->second : "dinov3_vits16";
}

EncoderDefaults encoder_defaults_of(const std::string& weights) {
  const auto f = engine::SafetensorsFile::open(weights);
  EncoderDefaults d;
  auto number = [&](const char* key, int& field) {
    const auto it = f.metadata().find(key);
    if (it == f.metadata().end()) return;
    try {
      field = std::stoi(it->second);
    } catch (const std::exception&) {
      throw Error(weights + ": metadata " + key + " is not a number: '" + it->second + "'");
    }
    if (field < 1 || field > 4096) throw Error(weights + ": metadata " + key + " is out of range: " + it->second);
  };
  number("relnwm.image_size", d.image_size);
  number("relnwm.state_pool", d.state_pool);
  return d;
}

namespace {

int dataset_encode(std::span<const std::string> argv) {
  ArgParser p("dataset encode --data DIR --weights W --out CACHE [--split NAME] [--pool P]",
              "Encodes every frame of a GNM-layout dataset (docs/datasets.md) with the frozen encoder into a\n"
              "feature cache for `relnwm train` (docs/feature-cache.md). Resumable: run it again after an\n"
              "interruption and the trajectories already written are kept.");
  p.option("data", "DIR", "dataset directory (GNM layout)")
      .option("weights", "W", "encoder weights (.safetensors)")
      .option("out", "CACHE", "feature cache directory to write")
      .option("split", "NAME", "only the trajectories of data_splits/<name>/NAME (default: all)")
      .option("spacing", "M", "metric_waypoint_spacing in metres, for a dataset without relnwm_dataset.json")
      .option("splits", "DIR", "the data_splits directory (default: DIR/data_splits; GNM keeps it elsewhere)")
      .option("pool", "P", "average-pool the patch grid by P x P (the world model's state_pool; default: the encoder file's relnwm.state_pool, else 2)")
      .option("size", "S", "resize frames to S x S (default: the encoder file's relnwm.image_size, else 224)")
      .option("batch", "B", "frames per forward pass", "8")
      .option("threads", "N", "threads", std::to_string(default_threads()))
      .flag("no-progress", "plain log lines even on a terminal");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  const std::string data = a.get("data"), weights = a.get("weights"), out = a.get("out");  // usage first
  robot::GnmOpenOptions open;
  if (a.has("spacing")) open.metric_waypoint_spacing = a.get_double("spacing");
  if (a.has("splits")) open.splits_dir = a.get("splits");
  const auto ds = robot::GnmDataset::open(data, open);
  const auto names = a.has("split") ? ds.split(a.get("split")) : ds.trajectories();
  if (names.empty()) throw Error(data + ": no trajectories to encode");
  const EncoderDefaults defaults = encoder_defaults_of(weights);
  const int pool = a.has("pool") ? static_cast<int>(a.get_int("pool", 1, 64)) : defaults.state_pool;
  const int size = a.has("size") ? static_cast<int>(a.get_int("size", 8, 4096)) : defaults.image_size;
  const int batch = static_cast<int>(a.get_int("batch", 1, 256));
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));

  const auto enc = engine::VitEncoder::load(weights);
  const auto& vc = enc.config();
  if (size % vc.patch_size) throw UsageError("--size must be a multiple of " + std::to_string(vc.patch_size));
  const int grid = size / vc.patch_size;
  if (grid % pool) throw UsageError("--pool " + std::to_string(pool) + " does not divide the patch grid " + std::to_string(grid));
  engine::FeatureCacheInfo info;
  info.encoder_id = encoder_id_of(weights);
  info.state_pool = pool;
  info.grid = grid;
  info.state_dim = vc.embed_dim;
  info.metric_waypoint_spacing = ds.info().metric_waypoint_spacing;
  info.frame_rate_hz = ds.info().frame_rate_hz;
  engine::FeatureCacheWriter writer(out, info);
  engine::VitWorkspace ws(enc, {.max_batch = batch, .max_height = size, .max_width = size, .threads = threads});
  std::printf("dataset %s (%s, %.3f m per unit, %.1f Hz): %zu trajectories -> %s (encoder %s, %dx%d states of %d)\n",
              ds.dir().c_str(), ds.info().name.c_str(), info.metric_waypoint_spacing, info.frame_rate_hz, names.size(),
              out.c_str(), info.encoder_id.c_str(), grid / pool, grid / pool, info.state_dim);
  std::fflush(stdout);

  const std::size_t frame_px = static_cast<std::size_t>(3) * size * size, state = info.state_tokens() * static_cast<std::size_t>(info.state_dim);
  std::vector<float> pixels(static_cast<std::size_t>(batch) * frame_px);
  Progress progress("dataset encode", static_cast<long>(names.size()), "trajectories", a.has("no-progress") ? 0 : -1);
  long frames_done = 0, kept = 0;
  for (std::size_t ti = 0; ti < names.size(); ++ti) {
    const auto traj = ds.trajectory(names[ti]);
    if (writer.resume(traj.name, traj.frames)) {
      ++kept;
      progress.update(static_cast<long>(ti + 1), "kept=" + std::to_string(kept));
      continue;
    }
    std::vector<float> states(static_cast<std::size_t>(traj.frames) * state);
    for (int first = 0; first < traj.frames; first += batch) {
      const int nb = std::min(batch, traj.frames - first);
      for (int b = 0; b < nb; ++b) {
        const auto img = robot::load_image(traj.frame_path(first + b));
        engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(b * frame_px, frame_px), size,
                               size);
      }
      enc.forward(std::span(pixels).subspan(0, nb * frame_px), nb, size, size, ws);
      for (int b = 0; b < nb; ++b)
        engine::pool_patch_grid(ws.patches(b), grid, grid, vc.embed_dim, pool,
                                std::span(states).subspan(static_cast<std::size_t>(first + b) * state, state));
      frames_done += nb;
      progress.update(static_cast<long>(ti), "frames=" + std::to_string(frames_done));
    }
    std::vector<engine::Pose2> poses;
    for (const auto& q : traj.poses) poses.push_back({q.x, q.y, q.yaw});
    writer.add(traj.name, states, poses);
    progress.update(static_cast<long>(ti + 1), "frames=" + std::to_string(frames_done));
  }
  writer.finish();
  progress.finish(std::to_string(names.size()) + " trajectories (" + std::to_string(kept) + " kept from an earlier run, " +
                  std::to_string(frames_done) + " frames encoded)");
  std::printf("wrote %s/cache.json\n", out.c_str());
  return 0;
}


#if RELNWM_WITH_SIM
namespace sim = robot::sim;

constexpr double kStepSeconds = 0.25;     // 4 Hz, NWM's frame rate
constexpr double kSpacing = 0.2;          // metres per unit: the greatest forward step (0.8 m/s x 0.25 s)
constexpr const char* kGenerateName = "relnwm-sim";
constexpr const char* kGenerateReport = "relnwm_generate.json";

struct GenerateConfig {
  sim::SimConfig sim;
  sim::ExplorerConfig explorer;
  int trajectories_per_world = 4;
  int frames = 160;
  int jpeg_quality = 90;

  template <class V>
  void visit(V& v) {
    v("sim", sim, "simulator (world, robot, camera)");
    v("explorer", explorer, "exploration policy");
    v("trajectories_per_world", trajectories_per_world, "trajectories recorded in each world");
    v("frames", frames, "frames per trajectory (4 Hz)");
    v("jpeg_quality", jpeg_quality, "JPEG quality of the frames (1..100)");
  }
  void validate() const {
    if (trajectories_per_world < 1 || trajectories_per_world > 99) throw Error("trajectories_per_world: must be in 1..99");
    if (frames < 2) throw Error("frames: must be >= 2");
    if (jpeg_quality < 1 || jpeg_quality > 100) throw Error("jpeg_quality: must be in 1..100");
  }
};

// mean, std, min, max of one quantity
struct Moments {
  long n = 0;
  double sum = 0, sum2 = 0, lo = std::numeric_limits<double>::infinity(), hi = -std::numeric_limits<double>::infinity();
  void add(double v) {
    ++n, sum += v, sum2 += v * v;
    lo = std::min(lo, v), hi = std::max(hi, v);
  }
  double mean() const { return n ? sum / n : 0.0; }
  double std() const { return n ? std::sqrt(std::max(0.0, sum2 / n - mean() * mean())) : 0.0; }
  config::Json json() const { return {{"mean", mean()}, {"std", std()}, {"min", n ? lo : 0.0}, {"max", n ? hi : 0.0}}; }
};

// Per-step actions (robot-frame displacement between consecutive frames) and their kinds.
struct ActionStats {
  Moments dx, dy, dyaw;
  long forward = 0, backward = 0, lateral = 0, turn_in_place = 0, still = 0;
  double path_m = 0;
  long steps = 0;
  void add(std::span<const robot::GnmPose> poses) {
    for (std::size_t i = 1; i < poses.size(); ++i) {
      const auto &a = poses[i - 1], &b = poses[i];
      const double c = std::cos(a.yaw), s = std::sin(a.yaw), wx = b.x - a.x, wy = b.y - a.y;
      const double x = c * wx + s * wy, y = -s * wx + c * wy, t = std::remainder(b.yaw - a.yaw, 2 * 3.14159265358979323846);
      dx.add(x), dy.add(y), dyaw.add(t);
      path_m += std::hypot(wx, wy);
      ++steps;
      const bool moving = std::hypot(x, y) >= 0.025;
      if (x >= 0.05) ++forward;
      if (x <= -0.025) ++backward;
      if (std::abs(y) >= 0.025) ++lateral;
      if (!moving && std::abs(t) >= 0.05) ++turn_in_place;
      if (!moving && std::abs(t) < 0.05) ++still;
    }
  }
};

// Worlds w with w % 10 == 9 are test worlds; with fewer than 10 worlds (and at least 2) the last
// one is.
bool is_test_world(int w, int worlds) { return w % 10 == 9 || (worlds >= 2 && worlds < 10 && w == worlds - 1); }

std::string trajectory_name(int w, int k) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "w%04d_t%02d", w, k);
  return buf;
}

void write_text_file(const std::filesystem::path& path, const std::string& text) {
  const auto tmp = path.string() + ".tmp";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    f << text;
    if (!f) throw Error(tmp + ": cannot write");
  }
  std::filesystem::rename(tmp, path);
}

int dataset_generate(std::span<const std::string> argv) {
  ArgParser p("dataset generate --worlds N --seed S --out DIR [--trajectories-per-world K] [--frames L] [--config FILE]",
              "Records a GNM-layout dataset (docs/datasets.md) in the simulator: N procedural worlds (world w has\n"
              "seed dataset_world_seed(S, w)), K trajectories of L frames at 4 Hz in each, driven by a\n"
              "collision-aware exploration policy (robot/sim/explorer.hpp). Splits by world: every 10th world\n"
              "(w % 10 == 9; with 2..9 worlds the last) is test. Resumable: trajectories already complete are kept.");
  p.option("worlds", "N", "number of worlds")
      .option("seed", "S", "dataset seed", "0")
      .option("out", "DIR", "dataset directory to write")
      .option("trajectories-per-world", "K", "trajectories per world (overrides the config)")
      .option("frames", "L", "frames per trajectory (overrides the config)")
      .option("config", "FILE", "generator configuration as JSON (sim, explorer, trajectories_per_world, frames, jpeg_quality)")
      .flag("no-progress", "plain log lines even on a terminal");
  p.epilog("generator fields (--config):\n" + config::describe<GenerateConfig>(""));
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  const int worlds = static_cast<int>(a.get_int("worlds", 1, 9999));
  const auto seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const std::filesystem::path out = a.get("out");
  config::Json cj = config::Json::object();
  if (auto path = a.maybe("config")) cj = config::load_file(*path);
  if (a.has("trajectories-per-world")) cj["trajectories_per_world"] = a.get_int("trajectories-per-world", 1, 99);
  if (a.has("frames")) cj["frames"] = a.get_int("frames", 2, 100000);
  const auto cfg = config::from_json<GenerateConfig>(cj, "");
  const config::Json cfg_json = config::to_json(cfg);

  // a resumed run must be the same generator, or kept and new trajectories would differ in kind
  std::map<std::string, config::Json> earlier;
  if (std::filesystem::exists(out / kGenerateReport)) {
    const auto prev = config::load_file((out / kGenerateReport).string());
    if (prev.value("seed", std::uint64_t{0}) != seed || prev.value("config", config::Json()) != cfg_json)
      throw Error((out / kGenerateReport).string() +
                  ": an earlier run used another seed or configuration; write to another --out");
    for (const auto& w : prev.value("worlds", config::Json::array()))
      for (const auto& t : w.value("trajectories", config::Json::array())) earlier[t.value("name", "")] = t;
  }

  robot::GnmDatasetInfo info;
  info.name = kGenerateName;
  info.metric_waypoint_spacing = kSpacing;
  info.frame_rate_hz = 1.0 / kStepSeconds;
  info.source = "relnwm dataset generate --seed " + std::to_string(seed) + " --worlds " + std::to_string(worlds) +
                " (MuJoCo simulator, exploration policy; configuration in " + kGenerateReport + ")";
  robot::GnmDatasetWriter writer(out.string(), info);
  std::printf("generating %d worlds x %d trajectories x %d frames (seed %llu) -> %s\n", worlds,
              cfg.trajectories_per_world, cfg.frames, static_cast<unsigned long long>(seed), out.c_str());
  std::fflush(stdout);

  const long total = static_cast<long>(worlds) * cfg.trajectories_per_world;
  Progress progress("dataset generate", total, "trajectories", a.has("no-progress") ? 0 : -1);
  ActionStats actions;
  std::map<std::string, std::vector<std::string>> splits{{"train", {}}, {"test", {}}};
  config::Json world_reports = config::Json::array();
  long frames_made = 0, frames_kept = 0, kept = 0, done = 0;
  long collisions = 0;
  double contact_s = 0, sim_seconds = 0;
  sim::ExplorerStats policy;
  const auto t0 = std::chrono::steady_clock::now();
  double render_s = 0;

  for (int w = 0; w < worlds; ++w) {
    const std::uint64_t wseed = sim::dataset_world_seed(seed, static_cast<std::uint64_t>(w));
    sim::World world = sim::generate_world(cfg.sim.world, wseed);
    const std::string split = is_test_world(w, worlds) ? "test" : "train";
    config::Json wr = {{"index", w},
                       {"seed", wseed},
                       {"family", std::string(config::enum_name(world.family))},
                       {"rooms", world.rooms.size()},
                       {"size_m", {world.bounds.width(), world.bounds.depth()}},
                       {"split", split}};
    config::Json trajs = config::Json::array();
    long w_frames = 0, w_collisions = 0;
    double w_path = 0;
    std::unique_ptr<sim::Simulator> s;  // made when a trajectory of this world must be recorded
    for (int k = 0; k < cfg.trajectories_per_world; ++k) {
      const std::string name = trajectory_name(w, k);
      splits[split].push_back(name);
      config::Json tr;
      std::vector<robot::GnmPose> poses;
      if (std::filesystem::exists(out / name / robot::kTrajDataName)) {
        poses = robot::GnmDataset::open(out.string()).trajectory(name).poses;
        const auto it = earlier.find(name);
        tr = it != earlier.end() ? it->second : config::Json{{"name", name}, {"collisions", 0}, {"contact_s", 0.0}};
        tr["kept"] = true;
        ++kept;
        frames_kept += static_cast<long>(poses.size());
      } else {
        // the start and the policy's randomness depend on (world seed, k) only, so a resumed run
        // records what an uninterrupted one would have
        engine::Rng start_rng(wseed, engine::Rng::stream_of("trajectory") + static_cast<std::uint64_t>(k));
        const sim::Pose2 start = world.grid.sample_free_pose(start_rng, cfg.sim.start_clearance);
        if (!s) s = std::make_unique<sim::Simulator>(cfg.sim, world, start);
        s->reset(start);
        sim::Explorer ex(cfg.explorer, cfg.sim.robot, s->world().grid, sim::dataset_world_seed(wseed, static_cast<std::uint64_t>(k)));
        ex.start(start);
        const int c0 = s->collisions();
        const double ct0 = s->contact_seconds();
        std::vector<std::vector<std::uint8_t>> jpegs;
        for (int i = 0; i < cfg.frames; ++i) {
          if (i > 0) s->step(kStepSeconds, ex.next(s->pose(), s->commanded(), kStepSeconds));
          const auto r0 = std::chrono::steady_clock::now();
          const auto frame = s->render();
          render_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - r0).count();
          jpegs.push_back(robot::encode_jpeg(sim::to_rgb_image(frame), cfg.jpeg_quality));
          const auto q = s->pose();
          poses.push_back({q.x, q.y, q.yaw});
          if (i % 16 == 0) progress.update(done, "frames=" + std::to_string(frames_made + i));
        }
        writer.add_trajectory(name, std::span<const std::vector<std::uint8_t>>(jpegs), poses);
        frames_made += cfg.frames;
        const auto& st = ex.stats();
        tr = {{"name", name},
              {"start", {start.x, start.y, start.yaw}},
              {"collisions", s->collisions() - c0},
              {"contact_s", s->contact_seconds() - ct0},
              {"goals", st.goals},
              {"goals_reached", st.goals_reached},
              {"goals_dropped", st.goals_dropped},
              {"safety_slowdowns", st.safety_slowdowns},
              {"safety_stops", st.safety_stops},
              {"behaviours", {{"look_around", st.look_arounds}, {"pause", st.pauses}, {"sidestep", st.sidesteps},
                              {"backstep", st.backsteps}}}};
        policy.goals += st.goals, policy.goals_reached += st.goals_reached, policy.goals_dropped += st.goals_dropped;
        policy.safety_slowdowns += st.safety_slowdowns, policy.safety_stops += st.safety_stops;
        policy.look_arounds += st.look_arounds, policy.pauses += st.pauses, policy.sidesteps += st.sidesteps;
        policy.backsteps += st.backsteps;
      }
      ActionStats one;
      one.add(poses);
      actions.add(poses);
      tr["frames"] = poses.size();
      tr["path_m"] = one.path_m;
      w_frames += static_cast<long>(poses.size());
      w_collisions += tr.value("collisions", 0L);
      contact_s += tr.value("contact_s", 0.0);
      w_path += one.path_m;
      sim_seconds += (static_cast<double>(poses.size()) - 1) * kStepSeconds;
      trajs.push_back(tr);
      progress.update(++done, "frames=" + std::to_string(frames_made));
    }
    collisions += w_collisions;
    wr["frames"] = w_frames;
    wr["collisions"] = w_collisions;
    wr["path_m"] = w_path;
    wr["trajectories"] = trajs;
    world_reports.push_back(wr);
  }
  writer.write_splits(splits);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double hours = sim_seconds / 3600.0;
  config::Json report = {{"format", "relnwm-generate/1"},
                         {"seed", seed},
                         {"worlds_count", worlds},
                         {"world_seed", "dataset_world_seed(seed, w): SplitMix64 finaliser of seed + 0x9E3779B97F4A7C15*(w+1)"},
                         {"split_rule", "test: w % 10 == 9, or the last world when 2 <= worlds < 10"},
                         {"config", cfg_json},
                         {"statistics",
                          {{"frames", actions.steps + static_cast<long>(total)},
                           {"simulated_s", sim_seconds},
                           {"collisions", collisions},
                           {"collisions_per_hour", hours > 0 ? collisions / hours : 0.0},
                           {"contact_s", contact_s},
                           {"mean_speed_mps", sim_seconds > 0 ? actions.path_m / sim_seconds : 0.0},
                           {"action_dx_m", actions.dx.json()},
                           {"action_dy_m", actions.dy.json()},
                           {"action_dyaw_rad", actions.dyaw.json()}}},
                         {"worlds", world_reports}};
  write_text_file(out / kGenerateReport, report.dump(1) + "\n");
  progress.finish(std::to_string(total) + " trajectories (" + std::to_string(kept) + " kept from an earlier run, " +
                  std::to_string(frames_made) + " frames recorded)");

  const double steps = std::max(1L, actions.steps);
  std::printf("frames %ld (%ld recorded, %ld kept) in %zu train + %zu test trajectories; %.0f s simulated\n",
              frames_made + frames_kept, frames_made, frames_kept, splits["train"].size(), splits["test"].size(), sim_seconds);
  if (frames_made > 0)
    std::printf("generation: %.1f frames/s (%.1f s wall, %.1f s rendering)\n", frames_made / wall, wall, render_s);
  std::printf("collisions %ld (%.1f per hour of simulated time), %.1f s in contact\n", collisions,
              hours > 0 ? collisions / hours : 0.0, contact_s);
  std::printf("mean speed %.3f m/s (path %.1f m)\n", sim_seconds > 0 ? actions.path_m / sim_seconds : 0.0, actions.path_m);
  std::printf("per-step action (robot frame)   mean      std       min       max\n");
  for (const auto& [label, m] : {std::pair<const char*, const Moments*>{"dx (m, forward)", &actions.dx},
                                 {"dy (m, left)", &actions.dy},
                                 {"dtheta (rad, ccw)", &actions.dyaw}})
    std::printf("  %-22s %9.4f %9.4f %9.4f %9.4f\n", label, m->mean(), m->std(), m->n ? m->lo : 0.0, m->n ? m->hi : 0.0);
  std::printf("steps: forward %.1f%%, backward %.1f%%, lateral %.1f%%, turning in place %.1f%%, still %.1f%%\n",
              100 * actions.forward / steps, 100 * actions.backward / steps, 100 * actions.lateral / steps,
              100 * actions.turn_in_place / steps, 100 * actions.still / steps);
  if (policy.goals > 0)
    std::printf("policy: %d goals (%d reached, %d dropped), safety slowdowns %d, stops %d; look-arounds %d, pauses %d, "
                "sidesteps %d, backsteps %d\n",
                policy.goals, policy.goals_reached, policy.goals_dropped, policy.safety_slowdowns, policy.safety_stops,
                policy.look_arounds, policy.pauses, policy.sidesteps, policy.backsteps);
  std::printf("wrote %s (splits train/test, %s)\n", out.c_str(), kGenerateReport);
  return 0;
}
#endif

}  // namespace

int cmd_dataset(std::span<const std::string> args) {
  const std::string usage = "dataset encode|generate ... (see relnwm dataset <action> --help)";
  if (args.empty()) throw UsageError("expected an action: " + usage);
  if (args[0] == "--help" || args[0] == "-h") {
#if RELNWM_WITH_SIM
    const char* generate_note = "";
#else
    const char* generate_note = " (not in this build: no simulator)";
#endif
    std::printf("usage: relnwm %s\n\nactions:\n  encode     a GNM-layout dataset -> feature cache\n"
                "  generate   record a GNM-layout dataset in the simulator%s\n",
                usage.c_str(), generate_note);
    return 0;
  }
  if (args[0] == "encode") return dataset_encode(args.subspan(1));
  if (args[0] == "generate") {
#if RELNWM_WITH_SIM
    return dataset_generate(args.subspan(1));
#else
    throw Error("dataset generate: this build has no simulator (install libmujoco-dev libosmesa6-dev and reconfigure "
                "with -DRELNWM_WITH_SIM=ON)");
#endif
  }
  throw UsageError("unknown action '" + args[0] + "': " + usage);
}

}  // namespace relnwm::cli
