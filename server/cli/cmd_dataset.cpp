// relnwm dataset encode: a GNM-layout dataset -> the trainer's feature cache (docs/feature-cache.md),
// resumable. (`dataset generate`, the simulator's recorder, lives beside it when the build has the
// simulator.)
#include <cstdio>
#include <filesystem>

#include "engine/feature_cache.hpp"
#include "engine/preprocess.hpp"
#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "robot/image_io.hpp"
#include "server/cli/args.hpp"
#include "server/cli/commands.hpp"
#include "server/cli/progress.hpp"

namespace relnwm::cli {

// The id a cache and the models trained on it carry: what the weights file says it is, else the
// architecture (the official HF file has no relnwm metadata).
std::string encoder_id_of(const std::string& weights) {
  const auto f = engine::SafetensorsFile::open(weights);
  const auto it = f.metadata().find("relnwm.encoder_id");
  return it != f.metadata().end() ? it->second : "dinov3_vits16";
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
      .option("pool", "P", "average-pool the patch grid by P x P (the world model's state_pool)", "2")
      .option("size", "S", "resize frames to S x S", "224")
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
  const auto ds = robot::GnmDataset::open(data, open);
  const auto names = a.has("split") ? ds.split(a.get("split")) : ds.trajectories();
  if (names.empty()) throw Error(data + ": no trajectories to encode");
  const int pool = static_cast<int>(a.get_int("pool", 1, 64));
  const int size = static_cast<int>(a.get_int("size", 16, 4096));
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

}  // namespace

int cmd_dataset(std::span<const std::string> args) {
  const std::string usage = "dataset encode ... (see relnwm dataset encode --help)";
  if (args.empty()) throw UsageError("expected an action: " + usage);
  if (args[0] == "--help" || args[0] == "-h") {
    std::printf("usage: relnwm %s\n\nactions:\n  encode   a GNM-layout dataset -> feature cache\n", usage.c_str());
    return 0;
  }
  if (args[0] == "encode") return dataset_encode(args.subspan(1));
  throw UsageError("unknown action '" + args[0] + "': " + usage);
}

}  // namespace relnwm::cli
