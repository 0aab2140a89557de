// relnwm eval trajectory: the offline NWM trajectory-prediction planning evaluation
// (../shared/spec/nwm-protocol-facts.md §1.2, §1.5; world-model.md §8; docs/evaluation.md) with this
// project's encoder, world model and CEM planner. Samples and metrics: server/eval/trajectory_eval.hpp.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <numeric>
#include <optional>

#include "engine/cem_planner.hpp"
#include "engine/core/config.hpp"
#include "engine/core/log.hpp"
#include "engine/feature_cache.hpp"
#include "engine/preprocess.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "engine/world_model_rollout.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "robot/plot.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/progress.hpp"
#include "server/eval/trajectory_eval.hpp"

namespace relnwm::cli {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

constexpr robot::Rgb8 kTrueColour{30, 150, 60}, kPlannedColour{215, 60, 40};

// Positions [[x, y], ...] divided by `scale` (1: metres; the spacing: units).
config::Json xy_json(std::span<const engine::Pose2> poses, double scale) {
  config::Json a = config::Json::array();
  for (const auto& p : poses) a.push_back(config::Json::array({p.x / scale, p.y / scale}));
  return a;
}

config::Json stats_json(const eval::Stats& s) { return {{"mean", s.mean}, {"median", s.median}}; }

config::Json summary_json(const eval::MethodSummary& m) {
  return {{"name", m.name},
          {"description", m.description},
          {"samples", m.samples},
          {"ate_units", stats_json(m.ate_units)},
          {"rpe_units", stats_json(m.rpe_units)},
          {"ate_m", stats_json(m.ate_m)},
          {"rpe_m", stats_json(m.rpe_m)}};
}

// A cache's states are usable for this model only when they come from the same encoder, grid and pooling.
void check_cache(const engine::FeatureCacheInfo& c, const engine::WorldModelConfig& m, const std::string& cache,
                 const std::string& model) {
  auto refuse = [&](const std::string& field, const std::string& have, const std::string& want) {
    throw Error(cache + ": the cache's " + field + " is " + have + " but the model " + model + " needs " + want +
                " (encode the dataset again with the model's encoder: relnwm dataset encode)");
  };
  if (c.encoder_id != m.encoder_id) refuse("encoder_id", "'" + c.encoder_id + "'", "'" + m.encoder_id + "'");
  if (c.state_pool != m.state_pool) refuse("state_pool", std::to_string(c.state_pool), std::to_string(m.state_pool));
  if (c.grid != m.grid) refuse("grid", std::to_string(c.grid), std::to_string(m.grid));
  if (c.state_dim != m.state_dim) refuse("state_dim", std::to_string(c.state_dim), std::to_string(m.state_dim));
}

// Where the states come from: the encoder run on the frames, or a feature cache.
class StateSource {
 public:
  StateSource(const engine::WorldModelConfig& mc, int threads, int batch) : mc_(mc), threads_(threads), batch_(batch) {}

  void use_encoder(const std::string& weights) {
    encoder_.emplace(engine::VitEncoder::load(weights));
    image_size_ = engine::image_size_for(mc_, encoder_->config());
    ws_.emplace(*encoder_, engine::VitWorkspaceOptions{
                               .max_batch = batch_, .max_height = image_size_, .max_width = image_size_, .threads = threads_});
    id_ = encoder_id_of(weights);
  }
  void use_cache(const std::string& dir) {
    cache_.emplace(engine::FeatureCache::open(dir));
    for (std::size_t i = 0; i < cache_->trajectories().size(); ++i) cache_index_[cache_->trajectories()[i].name] = i;
    id_ = cache_->info().encoder_id;
  }
  const std::string& encoder_id() const { return id_; }
  const engine::FeatureCache* cache() const { return cache_ ? &*cache_ : nullptr; }

  /// states[f] for each frame f in `frames` (others left empty), [M, Ds] each.
  std::vector<std::vector<float>> states(const robot::GnmTrajectory& traj, const std::vector<int>& frames) {
    const std::size_t state = static_cast<std::size_t>(mc_.state_tokens()) * mc_.state_dim;
    std::vector<std::vector<float>> out(traj.frames);
    const auto t0 = Clock::now();
    if (cache_) {
      const auto it = cache_index_.find(traj.name);
      if (it == cache_index_.end()) throw Error(cache_->dir() + ": the cache has no trajectory '" + traj.name + "'");
      const int cached = cache_->trajectories()[it->second].frames;
      if (cached != traj.frames)
        throw Error(cache_->dir() + ": trajectory '" + traj.name + "' has " + std::to_string(cached) +
                    " frames in the cache but " + std::to_string(traj.frames) + " in the dataset");
      for (int f : frames) cache_->read_states(it->second, f, 1, out[f] = std::vector<float>(state));
    } else {
      const auto& vc = encoder_->config();
      const int grid = image_size_ / vc.patch_size;
      const std::size_t px = static_cast<std::size_t>(3) * image_size_ * image_size_;
      std::vector<float> pixels(static_cast<std::size_t>(batch_) * px);
      for (std::size_t first = 0; first < frames.size(); first += batch_) {
        const int nb = static_cast<int>(std::min<std::size_t>(batch_, frames.size() - first));
        for (int b = 0; b < nb; ++b) {
          const auto img = robot::load_image(traj.frame_path(frames[first + b]));
          engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(b * px, px), image_size_,
                                 image_size_);
        }
        encoder_->forward(std::span(pixels).subspan(0, nb * px), nb, image_size_, image_size_, *ws_);
        for (int b = 0; b < nb; ++b)
          engine::pool_patch_grid(ws_->patches(b), grid, grid, vc.embed_dim, mc_.state_pool,
                                  out[frames[first + b]] = std::vector<float>(state));
      }
    }
    ms_ += ms_since(t0);
    frames_ += static_cast<long>(frames.size());
    return out;
  }
  double ms() const { return ms_; }
  long frames() const { return frames_; }

 private:
  const engine::WorldModelConfig& mc_;
  int threads_, batch_;
  int image_size_ = 0;
  std::optional<engine::VitEncoder> encoder_;
  std::optional<engine::VitWorkspace> ws_;
  std::optional<engine::FeatureCache> cache_;
  std::map<std::string, std::size_t> cache_index_;
  std::string id_;
  double ms_ = 0;
  long frames_ = 0;
};

std::vector<engine::Pose2> to_pose2(const std::vector<robot::GnmPose>& poses) {
  std::vector<engine::Pose2> out;
  for (const auto& q : poses) out.push_back({q.x, q.y, q.yaw});
  return out;
}

struct Record {
  const eval::Sample* sample = nullptr;
  std::vector<engine::Pose2> planned_m, truth_m;
  eval::SampleErrors planner_m, zero_m, straight_m;
  float best_energy = 0;
  float true_energy = 0;  // the same energy for the recorded motion's actions
  double plan_ms = 0, observe_ms = 0;
};

}  // namespace

int eval_trajectory(std::span<const std::string> argv) {
  ArgParser p("eval trajectory --data DIR --model M (--weights E | --cache CACHE) [--split test] [--planner FILE.json] "
              "[--seed N] [--max-samples N] [--out DIR] [--json FILE]",
              "The offline NWM trajectory-prediction planning evaluation (docs/evaluation.md): every trajectory of\n"
              "the split gives samples at curr = T-1 + H*k (NWM: 3 + 8k) while the goal frame curr + H exists;\n"
              "context = the T frames curr-T+1..curr, goal = frame curr+H (T = the model's history, H = the\n"
              "planner's horizon, 8). One CEM plan per sample, planner reset and seeded with seed + sample index;\n"
              "ATE = RMSE of the H planned positions against the true ones (in the frame of curr, no alignment,\n"
              "origin excluded), RPE = RMSE of the consecutive-displacement errors; mean and median over the\n"
              "samples, in dataset units (metres / metric_waypoint_spacing) and metres, beside two baselines:\n"
              "zero motion, and straight ahead at the mean step length of the baseline split. Writes the\n"
              "Markdown table (also printed), the JSON with every sample, and a PNG grid of trajectories.");
  p.option("data", "DIR", "dataset directory (GNM layout, docs/datasets.md)")
      .option("split", "NAME", "split to evaluate (data_splits/<name>/NAME)", "test")
      .option("model", "M", "world model (.safetensors)")
      .option("weights", "E", "encoder weights: encode the frames the samples need")
      .option("cache", "CACHE", "feature cache of the same dataset instead of --weights (relnwm dataset encode)")
      .option("planner", "FILE", "planner configuration as JSON (fields: relnwm plan --help); default: spec §7")
      .option("seed", "N", "base seed: sample i plans with seed + i (overrides the planner file's seed)")
      .option("max-samples", "N", "evaluate N samples spread evenly over the split's list (0: all)", "0")
      .option("out", "DIR", "output directory (trajectory_eval.md, .json, .png)", "trajectory_eval")
      .option("json", "FILE", "JSON output path (default: <out>/trajectory_eval.json)")
      .option("plots", "N", "panels in the PNG grid (spread evenly over the samples; 0: no PNG)", "16")
      .option("baseline-split", "NAME", "split whose mean step length drives the straight-ahead baseline", "train")
      .option("spacing", "M", "metric_waypoint_spacing in metres, for a dataset without relnwm_dataset.json")
      .option("splits", "DIR", "the data_splits directory (default: DIR/data_splits; GNM keeps it elsewhere)")
      .option("batch", "B", "frames per encoder pass", "8")
      .option("threads", "N", "threads", std::to_string(default_threads()))
      .flag("no-progress", "plain log lines even on a terminal");
  const ParsedArgs a = p.parse(argv);
  if (a.help()) {
    std::fputs(p.help_text().c_str(), stdout);
    return 0;
  }
  const std::string data = a.get("data"), model_path = a.get("model"), split = a.get("split");
  if (a.has("weights") == a.has("cache")) throw UsageError("give exactly one of --weights and --cache");
  const auto max_samples = static_cast<std::size_t>(a.get_int("max-samples", 0, std::numeric_limits<int>::max()));
  const auto plots = static_cast<std::size_t>(a.get_int("plots", 0, 1024));
  const int threads = static_cast<int>(a.get_int("threads", 1, 256)), batch = static_cast<int>(a.get_int("batch", 1, 256));
  const std::string out_dir = a.get("out");
  const std::string json_path = a.has("json") ? a.get("json") : out_dir + "/trajectory_eval.json";

  engine::PlannerConfig pc;
  if (auto path = a.maybe("planner")) pc = config::from_json<engine::PlannerConfig>(config::load_file(*path), "planner");
  if (a.has("seed")) pc.seed = static_cast<std::uint64_t>(a.get_int("seed", 0, std::numeric_limits<long long>::max()));
  const std::uint64_t base_seed = pc.seed;

  // the dataset, the model and where the states come from
  robot::GnmOpenOptions open;
  if (a.has("spacing")) open.metric_waypoint_spacing = a.get_double("spacing");
  if (a.has("splits")) open.splits_dir = a.get("splits");
  const auto ds = robot::GnmDataset::open(data, open);
  const double spacing = ds.info().metric_waypoint_spacing;
  auto names = ds.split(split);
  std::sort(names.begin(), names.end());
  if (names.empty()) throw Error(data + ": split '" + split + "' has no trajectories");
  const auto model = engine::WorldModel::load(model_path);
  const auto& mc = model.config();
  pc = engine::fit_to_model(std::move(pc), mc);
  pc.validate();
  if (std::abs(mc.metric_waypoint_spacing - spacing) > 1e-9 * spacing)
    log::warn("spacing_mismatch").kv("model", mc.metric_waypoint_spacing).kv("dataset", spacing).kv(
        "note", "the planner acts in the model's units; positions are compared in metres and the dataset's units");
  if (std::abs(mc.frame_rate_hz - ds.info().frame_rate_hz) > 1e-9 * ds.info().frame_rate_hz)
    log::warn("frame_rate_mismatch").kv("model", mc.frame_rate_hz).kv("dataset", ds.info().frame_rate_hz).kv(
        "note", "the goal is horizon dataset frames ahead, but the planner's steps are the model's frames");
  StateSource source(mc, threads, batch);
  if (a.has("cache")) {
    source.use_cache(a.get("cache"));
    check_cache(source.cache()->info(), mc, a.get("cache"), model_path);
  } else {
    source.use_encoder(a.get("weights"));
    if (source.encoder_id() != mc.encoder_id)
      throw Error(model_path + ": the model was made for encoder '" + mc.encoder_id + "' but " + a.get("weights") +
                  " is '" + source.encoder_id() + "'");
  }

  // samples
  const eval::Protocol protocol{.context = mc.history, .horizon = pc.horizon};
  std::vector<robot::GnmTrajectory> trajs;
  std::vector<eval::TrajectoryFrames> frames;
  for (const auto& n : names) {
    trajs.push_back(ds.trajectory(n));
    frames.push_back({n, trajs.back().frames});
  }
  const auto all = eval::build_samples(frames, protocol);
  if (all.empty())
    throw Error(data + ": no trajectory of split '" + split + "' has the " + std::to_string(protocol.first() + protocol.horizon + 1) +
                " frames one sample needs");
  std::vector<eval::Sample> samples;
  for (std::size_t i : eval::spread_subset(all.size(), max_samples)) samples.push_back(all[i]);

  // the straight-ahead baseline's step: the mean step length of the baseline split
  std::string baseline_split = a.get("baseline-split"), step_source = "split '" + baseline_split + "'";
  std::vector<std::vector<engine::Pose2>> step_trajs;
  try {
    for (const auto& n : ds.split(baseline_split)) step_trajs.push_back(to_pose2(ds.trajectory(n).poses));
  } catch (const Error& e) {
    log::warn("baseline_split_unavailable").kv("split", baseline_split).kv("error", e.what()).kv("using", split);
    step_trajs.clear();
  }
  if (step_trajs.empty()) {
    for (const auto& t : trajs) step_trajs.push_back(to_pose2(t.poses));
    step_source = "split '" + split + "' (the evaluated one: '" + baseline_split + "' was unavailable)";
  }
  const double mean_step_m = eval::mean_step_length(step_trajs);

  std::printf("eval trajectory: %s (%s, %.3f m per unit), split %s: %zu trajectories, %zu samples, evaluating %zu\n",
              ds.dir().c_str(), ds.info().name.c_str(), spacing, split.c_str(), names.size(), all.size(), samples.size());
  std::printf("model %s (T %d, M %d, D %d, depth %d), states from %s; planner %d samples x %d iterations x %d steps, "
              "%s, energy %s, seeds %llu + sample index\n",
              model_path.c_str(), mc.history, mc.state_tokens(), mc.dim, mc.depth,
              a.has("cache") ? ("cache " + a.get("cache")).c_str() : ("encoder " + a.get("weights")).c_str(), pc.samples,
              pc.iterations, pc.horizon, std::string(config::enum_name(pc.parameterization)).c_str(),
              std::string(config::enum_name(pc.energy)).c_str(), static_cast<unsigned long long>(base_seed));
  std::fflush(stdout);

  // plan every sample, one trajectory's states at a time
  engine::WorldModelRollout rollout(model, {.max_candidates = pc.samples, .horizon = pc.horizon, .threads = threads});
  const int T = mc.history, H = pc.horizon;
  const std::size_t state = static_cast<std::size_t>(mc.state_tokens()) * mc.state_dim;
  const auto zero = eval::zero_motion(H), straight = eval::straight_ahead(H, mean_step_m);
  std::vector<Record> records;
  Progress progress("eval trajectory", static_cast<long>(samples.size()), "samples", a.has("no-progress") ? 0 : -1);
  std::vector<float> history(static_cast<std::size_t>(T) * state);
  for (std::size_t first = 0; first < samples.size();) {
    std::size_t last = first;
    while (last < samples.size() && samples[last].trajectory == samples[first].trajectory) ++last;
    const auto& traj = trajs[samples[first].trajectory];
    std::vector<int> needed;
    for (std::size_t i = first; i < last; ++i) {
      for (int f = samples[i].curr_time - T + 1; f <= samples[i].curr_time; ++f) needed.push_back(f);
      needed.push_back(samples[i].curr_time + H);
    }
    std::sort(needed.begin(), needed.end());
    needed.erase(std::unique(needed.begin(), needed.end()), needed.end());
    const auto states = source.states(traj, needed);
    const auto poses = to_pose2(traj.poses);
    for (std::size_t i = first; i < last; ++i) {
      const auto& s = samples[i];
      for (int k = 0; k < T; ++k)
        std::copy(states[s.curr_time - T + 1 + k].begin(), states[s.curr_time - T + 1 + k].end(),
                  history.begin() + static_cast<std::ptrdiff_t>(k * state));
      const auto& goal = states[s.curr_time + H];
      engine::PlannerConfig sample_pc = pc;
      sample_pc.seed = base_seed + s.index;
      engine::CemPlanner planner(sample_pc);  // fresh per sample: no warm start across samples
      auto t0 = Clock::now();
      rollout.observe(history);
      Record r;
      r.observe_ms = ms_since(t0);
      const auto plan = planner.plan([&](std::span<const float> actions, int n, std::span<float> energies) {
        rollout.rollout(actions, n, H, goal, energies, pc.energy == engine::EnergyMode::all);
      });
      r.sample = &s;
      r.planned_m = plan.best_trajectory;
      r.truth_m = eval::ground_truth(poses, s.curr_time, H);
      r.planner_m = eval::sample_errors(r.planned_m, r.truth_m);
      r.zero_m = eval::sample_errors(zero, r.truth_m);
      r.straight_m = eval::sample_errors(straight, r.truth_m);
      r.best_energy = plan.best_energy;
      r.plan_ms = plan.timings.total_ms;
      {  // the energy of what the robot really did: is the model's minimum where the truth is?
        const auto acts = eval::true_actions(poses, s.curr_time, H, spacing);
        std::vector<float> e(static_cast<std::size_t>(H));
        const bool all_steps = pc.energy == engine::EnergyMode::all;
        rollout.rollout(acts, 1, H, goal, e, all_steps);
        r.true_energy = all_steps ? std::accumulate(e.begin(), e.end(), 0.0f) / static_cast<float>(H) : e.back();
      }
      records.push_back(std::move(r));
      char detail[96];
      std::snprintf(detail, sizeof detail, "ate=%.3f rpe=%.3f", records.back().planner_m.ate / spacing,
                    records.back().planner_m.rpe / spacing);
      progress.update(static_cast<long>(records.size()), detail);
    }
    first = last;
  }
  progress.finish(std::to_string(records.size()) + " samples planned (" + std::to_string(source.frames()) + " frames " +
                  (a.has("cache") ? "read" : "encoded") + ")");

  // summaries
  std::vector<eval::SampleErrors> ep, ez, es;
  double plan_ms_sum = 0;
  for (const auto& r : records) {
    ep.push_back(r.planner_m);
    ez.push_back(r.zero_m);
    es.push_back(r.straight_m);
    plan_ms_sum += r.plan_ms;
  }
  char straight_desc[256];
  std::snprintf(straight_desc, sizeof straight_desc,
                "waypoint k at (k * %.4f m, 0): straight ahead at the mean step length of %s", mean_step_m,
                step_source.c_str());
  const std::vector<eval::MethodSummary> methods = {
      eval::summarize("planner (CEM + world model)", "the best plan's positions", ep, spacing),
      eval::summarize("baseline: zero motion", "every waypoint at the origin", ez, spacing),
      eval::summarize("baseline: straight ahead at the mean step", straight_desc, es, spacing)};
  const double mean_plan_ms = plan_ms_sum / static_cast<double>(records.size());
  double best_e = 0, true_e = 0;
  int below = 0;
  for (const auto& r : records) {
    best_e += r.best_energy, true_e += r.true_energy;
    below += r.best_energy < r.true_energy;
  }
  best_e /= static_cast<double>(records.size());
  true_e /= static_cast<double>(records.size());
  const double below_share = static_cast<double>(below) / static_cast<double>(records.size());

  std::string md = "# Trajectory prediction (NWM protocol)\n\n";
  char buf[1024];
  std::snprintf(buf, sizeof buf,
                "Dataset `%s` (%s), split `%s`: %zu of %zu samples (context %d, goal +%d, stride %d), %.3f m per unit. "
                "Model `%s`; planner %d x %d x %d, %s, energy %s, seed %llu + sample index; mean plan %.1f ms.\n\n",
                ds.dir().c_str(), ds.info().name.c_str(), split.c_str(), records.size(), all.size(), T, H,
                protocol.stride(), spacing, model_path.c_str(), pc.samples, pc.iterations, pc.horizon,
                std::string(config::enum_name(pc.parameterization)).c_str(),
                std::string(config::enum_name(pc.energy)).c_str(), static_cast<unsigned long long>(base_seed),
                mean_plan_ms);
  md += buf;
  md += "Mean (median) over samples; ATE = RMSE of the " + std::to_string(H) +
        " positions, RPE = RMSE of consecutive-displacement errors, no alignment.\n\n";
  md += eval::markdown_table(methods);
  std::snprintf(buf, sizeof buf, "\nStraight-ahead step: %.4f m (%.4f units), from %s.\n", mean_step_m,
                mean_step_m / spacing, step_source.c_str());
  md += buf;
  std::snprintf(buf, sizeof buf,
                "\nEnergy (1 - cos of the imagined goal-time state and the goal's): the plan's %.4f, the recorded "
                "motion's %.4f (mean); the plan's is below the recorded motion's in %.1f %% of samples (a high share: "
                "the model's energy has its minimum away from where the robot went).\n",
                best_e, true_e, 100.0 * below_share);
  md += buf;
  std::fputs(("\n" + md).c_str(), stdout);

  // files
  std::filesystem::create_directories(out_dir);
  {
    std::ofstream f(out_dir + "/trajectory_eval.md");
    f << md;
    if (!f) throw Error(out_dir + "/trajectory_eval.md: cannot write");
  }
  config::Json j;
  j["format"] = "relnwm-trajectory-eval/1";
  j["config"] = {{"dataset", ds.dir()},
                 {"dataset_name", ds.info().name},
                 {"split", split},
                 {"metric_waypoint_spacing", spacing},
                 {"model", model_path},
                 {"model_config", config::to_json(mc)},
                 {"states_from", a.has("cache") ? "cache" : "encoder"},
                 {a.has("cache") ? "cache" : "weights", a.has("cache") ? a.get("cache") : a.get("weights")},
                 {"encoder_id", source.encoder_id()},
                 {"planner", config::to_json(pc)},
                 {"seed", base_seed},
                 {"seed_rule", "sample i plans with seed + i (i = index in the split's full sample list)"},
                 {"protocol", {{"context", T}, {"horizon", H}, {"goal_offset", H}, {"stride", protocol.stride()},
                               {"first_curr_time", protocol.first()}}},
                 {"max_samples", max_samples},
                 {"samples_total", all.size()},
                 {"samples_evaluated", records.size()},
                 {"baseline_step_m", mean_step_m},
                 {"baseline_step_source", step_source},
                 {"threads", threads}};
  config::Json js = config::Json::array();
  for (const auto& r : records) {
    const auto& s = *r.sample;
    const double fde = std::hypot(r.planned_m.back().x - r.truth_m.back().x, r.planned_m.back().y - r.truth_m.back().y);
    config::Json context = config::Json::array();
    for (int f = s.curr_time - T + 1; f <= s.curr_time; ++f) context.push_back(f);
    js.push_back({{"index", s.index},
                  {"trajectory", trajs[s.trajectory].name},
                  {"curr_time", s.curr_time},
                  {"context_frames", std::move(context)},
                  {"goal_frame", s.curr_time + H},
                  {"seed", base_seed + s.index},
                  {"ate_units", r.planner_m.ate / spacing},
                  {"rpe_units", r.planner_m.rpe / spacing},
                  {"ate_m", r.planner_m.ate},
                  {"rpe_m", r.planner_m.rpe},
                  {"final_error_units", fde / spacing},
                  {"baselines",
                   {{"zero_motion", {{"ate_units", r.zero_m.ate / spacing}, {"rpe_units", r.zero_m.rpe / spacing}}},
                    {"straight_ahead",
                     {{"ate_units", r.straight_m.ate / spacing}, {"rpe_units", r.straight_m.rpe / spacing}}}}},
                  {"planned_units", xy_json(r.planned_m, spacing)},
                  {"true_units", xy_json(r.truth_m, spacing)},
                  {"planned_m", xy_json(r.planned_m, 1.0)},
                  {"true_m", xy_json(r.truth_m, 1.0)},
                  {"best_energy", r.best_energy},
                  {"true_energy", r.true_energy},
                  {"observe_ms", r.observe_ms},
                  {"plan_ms", r.plan_ms}});
  }
  j["samples"] = std::move(js);
  config::Json summary = config::Json::array();
  for (const auto& m : methods) summary.push_back(summary_json(m));
  j["summary"] = {{"methods", std::move(summary)},
                  {"planner", summary_json(methods[0])},
                  {"mean_plan_ms", mean_plan_ms},
                  {"energy", {{"plan_mean", best_e}, {"true_motion_mean", true_e}, {"plan_below_true_share", below_share}}},
                  {"states_ms", source.ms()},
                  {"states_frames", source.frames()}};
  {
    if (const auto parent = std::filesystem::path(json_path).parent_path(); !parent.empty())
      std::filesystem::create_directories(parent);
    std::ofstream f(json_path);
    f << j.dump(2) << "\n";
    if (!f) throw Error(json_path + ": cannot write");
  }
  std::string written = out_dir + "/trajectory_eval.md, " + json_path;
  if (plots > 0) {
    std::vector<robot::TrajectoryPanel> panels;
    for (std::size_t i : eval::spread_subset(records.size(), plots)) {
      const auto& r = records[i];
      robot::TrajectoryPanel panel;
      std::snprintf(buf, sizeof buf, "%s t=%d ATE %.2f", trajs[r.sample->trajectory].name.c_str(), r.sample->curr_time,
                    r.planner_m.ate / spacing);
      panel.title = buf;
      for (const auto* poses : {&r.truth_m, &r.planned_m}) {
        robot::PlotSeries series{.points = {}, .colour = poses == &r.truth_m ? kTrueColour : kPlannedColour};
        for (const auto& q : *poses) series.points.emplace_back(q.x, q.y);
        panel.series.push_back(std::move(series));
      }
      panels.push_back(std::move(panel));
    }
    robot::write_trajectory_grid(out_dir + "/trajectory_eval.png", panels,
                                 {.columns = 4,
                                  .panel_size = 256,
                                  .min_extent = 4 * spacing,
                                  .unit = "m",
                                  .legend = {{"true", kTrueColour}, {"planned", kPlannedColour}}});
    written += ", " + out_dir + "/trajectory_eval.png";
  }
  std::printf("\nwrote %s\n", written.c_str());
  std::printf("eval trajectory samples=%zu ate_units=%.4f rpe_units=%.4f ate_m=%.4f rpe_m=%.4f\n", records.size(),
              methods[0].ate_units.mean, methods[0].rpe_units.mean, methods[0].ate_m.mean, methods[0].rpe_m.mean);
  return 0;
}

}  // namespace relnwm::cli
