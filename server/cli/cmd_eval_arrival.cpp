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
#include <optional>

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
#include "robot/view_match.hpp"
#if RELNWM_WITH_SIM
#include "robot/sim/simulator.hpp"
#include "server/eval/navigate_eval.hpp"
#include "server/navigator.hpp"
#endif

namespace relnwm::cli {

#if RELNWM_WITH_SIM
namespace {

// The share of (near, far) pairs of one goal with E_near < E_far (ties half), summed over goals.
struct Ordering {
  double ordered = 0, pairs = 0;
  double auc() const { return pairs > 0 ? ordered / pairs : NAN; }
};
void add_goal(Ordering& o, std::vector<float> near, std::vector<float> far) {
  std::sort(far.begin(), far.end());
  for (float e : near) {
    const auto lo = std::lower_bound(far.begin(), far.end(), e), hi = std::upper_bound(far.begin(), far.end(), e);
    o.ordered += static_cast<double>(far.end() - hi) + 0.5 * static_cast<double>(hi - lo);
  }
  o.pairs += static_cast<double>(near.size()) * static_cast<double>(far.size());
}

}  // namespace
#endif

int eval_arrival(std::span<const std::string> argv) {
  ArgParser p("eval arrival --json FILE [--seed S] [--goals N] [--views K] [--model M] [--weights E] [--config FILE]",
              "Measures the navigator's arrival decision against the true distance to the goal. For N goal poses in\n"
              "procedural worlds (seed S, disjoint from eval navigate's and from training) and K free poses around each\n"
              "(0-3.5 m, heading within 45 degrees of the goal's), the energy 1 - cos between the pooled states of the\n"
              "two views, and the verified decision the navigator takes: the view's energy at or below arrival_energy\n"
              "(the candidate), then a look-around over +-arrival_look_deg whose lowest energy must be at or below\n"
              "arrival_confirm_energy. Prints, per decision, the share of declared views within the success radius\n"
              "(precision) and of views within 0.5 m declared (recall), and the near-below-far ordering. Writes FILE.");
  p.option("seed", "S", "world seed base", "2000")
      .option("goals", "N", "goal poses (one world each)", "40")
      .option("views", "K", "observation poses per goal", "12")
      .option("json", "FILE", "samples and the tables as JSON")
      .option("model", "M", "world model: its state pooling and encoder (default: the shipped demo model; with --weights alone "
                            "the encoder file's own input size and pooling)")
      .option("weights", "E", "encoder weights (default: the model's)")
      .option("config", "FILE", "an eval navigate config (its sim, success radius and navigator arrival settings)")
      .option("features", "F", "state (the model's pooled state, what the navigator compares) | patches (every patch) | cls", "state")
      .option("max-heading-deg", "D", "observation headings within this of the goal's (degrees)", "45")
      .option("look-deg", "L", "the look-around's half-width (degrees; default: the config's navigator.arrival_look_deg)")
      .option("candidate-energy", "E", "the candidate threshold of the verified decision (default: the config's navigator.arrival_energy)")
      .option("look-step-deg", "S", "headings of the look-around, this far apart (degrees; about a frame of the turn)", "10")
      .flag("geometric", "also match the look-around's best view with the goal photo (ORB + RANSAC homography) and report "
                         "the decision gated by its inliers")
      .option("precision", "P", "the recommended thresholds are the largest with at least this precision", "0.9")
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
  server::NavigateEvalConfig cfg;
  if (auto path = a.maybe("config")) cfg = config::from_json<server::NavigateEvalConfig>(config::load_file(*path), "");
  const double look = (a.has("look-deg") ? std::stod(a.get("look-deg")) : cfg.navigator.arrival_look_deg) * M_PI / 180;
  const double look_step = std::stod(a.get("look-step-deg")) * M_PI / 180;
  if (!(look >= 0 && look <= M_PI)) throw UsageError("--look-deg: must be in [0, 180]");
  if (!(look_step > 0)) throw UsageError("--look-step-deg: must be > 0");
  const int look_half = static_cast<int>(std::floor(look / look_step + 1e-9)), n_look = 2 * look_half + 1;

  // the encoder and the states it is compared in: the model's, or the encoder file's own
  std::string model_path = "(none: the encoder file's input size and pooling)";
  std::optional<engine::VitEncoder> encoder;
  int size = 0, pool = 0;
  if (a.has("weights") && !a.has("model")) {
    encoder.emplace(engine::VitEncoder::load(a.get("weights")));
    const auto d = encoder_defaults_of(a.get("weights"));
    size = cfg.navigator.image_size > 0 ? cfg.navigator.image_size : d.image_size;
    pool = d.state_pool;
  } else {
    model_path = eval_model_path(a);
    const auto [mc, mw] = engine::read_world_model(engine::SafetensorsFile::open(model_path));
    encoder.emplace(eval_encoder(a, mc, model_path, engine::Precision::fp32));  // refuses a model made for another encoder
    size = engine::image_size_for(mc, encoder->config(), cfg.navigator.image_size);
    pool = mc.state_pool;
  }
  const int patch = encoder->config().patch_size, dim = encoder->config().embed_dim;
  if (size % patch) throw UsageError("the input size " + std::to_string(size) + " is not a multiple of the patch size");
  const int grid = size / patch;
  if (grid % pool) throw UsageError("the patch grid does not divide by the pooling");
  const int tokens = (grid / pool) * (grid / pool);
  const int threads = static_cast<int>(a.get_int("threads", 1, 256));
  const std::string features = a.get("features");
  if (features != "state" && features != "patches" && features != "cls")
    throw UsageError("--features: state, patches or cls (got '" + features + "')");
  constexpr int kBatch = 16;
  engine::VitWorkspace ws(*encoder, {.max_batch = kBatch, .max_height = size, .max_width = size, .threads = threads});
  const std::size_t frame = static_cast<std::size_t>(3) * size * size;
  const std::size_t width = features == "state" ? static_cast<std::size_t>(tokens) * dim
                            : features == "patches" ? static_cast<std::size_t>(grid) * grid * dim
                                                    : static_cast<std::size_t>(dim);
  const int compared = features == "state" ? tokens : features == "patches" ? grid * grid : 1;
  std::vector<float> pixels(kBatch * frame);
  const bool geometric = a.has("geometric");
  // the compared features of a list of rendered views, kBatch at a time
  auto encode_views = [&](const std::vector<robot::RgbImage>& images) {
    std::vector<float> out(images.size() * width);
    for (std::size_t b = 0; b < images.size(); b += kBatch) {
      const int nb = static_cast<int>(std::min<std::size_t>(kBatch, images.size() - b));
      for (int i = 0; i < nb; ++i) {
        const auto& img = images[b + i];
        engine::preprocess_rgb(img.data, img.height, img.width, std::span(pixels).subspan(i * frame, frame), size, size);
      }
      encoder->forward(std::span(pixels).first(nb * frame), nb, size, size, ws);
      for (int i = 0; i < nb; ++i) {
        const auto dst = std::span(out).subspan((b + i) * width, width);
        if (features == "state") engine::pool_patch_grid(ws.patches(i), grid, grid, dim, pool, dst);
        else if (features == "patches") std::copy(ws.patches(i).begin(), ws.patches(i).end(), dst.begin());
        else std::copy(ws.cls(i).begin(), ws.cls(i).end(), dst.begin());
      }
    }
    return out;
  };

  struct Sample {
    int goal;
    double distance, heading;
    float energy;       // the view itself
    float look_energy;  // the lowest over the look-around (the view's own heading included)
    double look_heading;  // the look-around heading of the lowest, relative to the goal's
    int inliers = -1;     // --geometric: homography inliers of that view against the goal photo
    double geo_yaw = 0;   // ... the turn it says would face the goal's view
    double zoom = 0;      // ... the homography's zoom at the goal view's centre
    double baseline = -1;  // ... the translation over the plane's distance
    int goal_features = 0;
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
    // every observation pose turned through the look-around; offset 0 is the view itself
    std::vector<sim::Pose2> turned = {goal};
    for (std::size_t i = 1; i < poses.size(); ++i)
      for (int k = -look_half; k <= look_half; ++k) turned.push_back({poses[i].x, poses[i].y, poses[i].yaw + k * look_step});
    std::vector<robot::RgbImage> images;
    for (const auto& pose : turned) images.push_back(sim::to_rgb_image(s.render_at(pose)));
    const auto f = encode_views(images);
    const auto goal_f = std::span(f).first(width);
    for (std::size_t i = 1; i < poses.size(); ++i) {
      Sample smp{g, std::hypot(poses[i].x - goal.x, poses[i].y - goal.y), std::abs(engine::wrap_angle(poses[i].yaw - goal.yaw)),
                 0, 2, 0};
      for (int k = 0; k < n_look; ++k) {
        const std::size_t at = 1 + (i - 1) * n_look + k;
        const float e = server::Navigator::energy(std::span(f).subspan(at * width, width), goal_f, compared,
                                                  static_cast<int>(width) / compared);
        if (k == look_half) smp.energy = e;
        if (e < smp.look_energy) smp.look_energy = e, smp.look_heading = engine::wrap_angle(turned[at].yaw - goal.yaw);
      }
      if (geometric) {
        std::size_t best = 1 + (i - 1) * n_look + look_half;
        for (int k = 0; k < n_look; ++k)
          if (engine::wrap_angle(turned[1 + (i - 1) * n_look + k].yaw - goal.yaw) == smp.look_heading) best = 1 + (i - 1) * n_look + k;
        const auto m = robot::match_views(images[best], images[0], {.hfov_deg = cfg.sim.camera.hfov_deg});
        smp.inliers = m.inliers;
        smp.geo_yaw = m.yaw_rad;
        smp.zoom = m.scale;
        smp.baseline = m.baseline;
        smp.goal_features = m.features_b;
      }
      samples.push_back(smp);
    }
    progress.update(g + 1, std::to_string(samples.size()) + " views");
  }
  progress.finish(std::to_string(samples.size()) + " views");

  // energy by distance
  const double bins[] = {0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.5};
  std::string md = "| distance (m) | views | energy p10 | median | p90 | look-around min median |\n|---|---|---|---|---|---|\n";
  config::Json by_distance = config::Json::array();
  for (std::size_t b = 0; b + 1 < std::size(bins); ++b) {
    std::vector<float> e, l;
    for (const auto& s : samples)
      if (s.distance >= bins[b] && s.distance < bins[b + 1]) e.push_back(s.energy), l.push_back(s.look_energy);
    std::sort(e.begin(), e.end());
    std::sort(l.begin(), l.end());
    auto q = [](const std::vector<float>& v, double f) { return v.empty() ? NAN : v[static_cast<std::size_t>(f * (v.size() - 1))]; };
    char buf[200];
    std::snprintf(buf, sizeof buf, "| %.1f-%.1f | %zu | %.4f | %.4f | %.4f | %.4f |\n", bins[b], bins[b + 1], e.size(), q(e, 0.1),
                  q(e, 0.5), q(e, 0.9), q(l, 0.5));
    md += buf;
    by_distance.push_back({{"from_m", bins[b]}, {"to_m", bins[b + 1]}, {"views", e.size()}, {"p10", q(e, 0.1)},
                           {"median", q(e, 0.5)}, {"p90", q(e, 0.9)}, {"look_median", q(l, 0.5)}});
  }

  // near-below-far ordering (per goal) of both scores
  Ordering single, looked;
  for (int g = 0; g < goals; ++g) {
    std::vector<float> sn, sf, ln, lf;
    for (const auto& s : samples) {
      if (s.goal != g) continue;
      if (s.distance <= 0.5) sn.push_back(s.energy), ln.push_back(s.look_energy);
      else if (s.distance > 2.0) sf.push_back(s.energy), lf.push_back(s.look_energy);
    }
    add_goal(single, sn, sf);
    add_goal(looked, ln, lf);
  }
  char buf[400];
  std::snprintf(buf, sizeof buf,
                "\nnear-below-far (a view within 0.5 m has a lower energy than one more than 2 m away, per goal): single view "
                "%.4f, look-around %.4f (%.0f pairs)\n",
                single.auc(), looked.auc(), single.pairs);
  md += buf;

  // the decisions: precision and recall at thresholds; the candidate is the navigator's arrival_energy
  int near = 0;
  for (const auto& s : samples) near += s.distance <= 0.5;
  const double candidate = a.has("candidate-energy") ? std::stod(a.get("candidate-energy")) : cfg.navigator.arrival_energy;
  {
    int declared = 0, hit = 0;
    for (const auto& s : samples) declared += s.energy <= candidate, hit += s.energy <= candidate && s.distance <= 0.5;
    std::snprintf(buf, sizeof buf, "candidate energy %.4f: %d views are candidates, recall %.3f (the verified decision's ceiling)\n",
                  candidate, declared, near ? static_cast<double>(hit) / near : 0.0);
    md += buf;
  }
  struct Point {
    double threshold, precision, recall;
    int declared;
  };
  auto decide = [&](bool verified, double thr) {
    int declared = 0, good = 0, hit = 0;
    for (const auto& s : samples) {
      const bool yes = verified ? (look > 0 ? s.energy <= candidate && s.look_energy <= thr : s.energy <= thr) : s.energy <= thr;
      if (!yes) continue;
      ++declared;
      good += s.distance <= cfg.success_radius_m;
      hit += s.distance <= 0.5;
    }
    return Point{thr, declared ? static_cast<double>(good) / declared : 1.0, near ? static_cast<double>(hit) / near : 0.0, declared};
  };
  config::Json tables = config::Json::object();
  config::Json recommended = config::Json::object();
  for (const bool verified : {false, true}) {
    std::vector<float> cands;
    for (const auto& s : samples) cands.push_back(verified ? s.look_energy : s.energy);
    std::sort(cands.begin(), cands.end());
    cands.erase(std::unique(cands.begin(), cands.end()), cands.end());
    // the best precision at recall >= 0.6, and the largest threshold with precision >= want
    Point best_at_06{NAN, 0, 0, 0}, largest{NAN, 0, 0, 0};
    for (float t : cands) {
      const Point pt = decide(verified, t);
      if (pt.recall >= 0.6 && pt.precision > best_at_06.precision) best_at_06 = pt;
      if (pt.precision >= want && pt.declared > 0) largest = pt;
    }
    const std::string name = verified ? "verified" : "single";
    md += std::string("\n**") + (verified ? "verified decision" : "single view") + "**" +
          (verified ? " (candidate energy <= " + std::to_string(candidate).substr(0, 5) + ", then the look-around's lowest <= T over +-" +
                          std::to_string(static_cast<int>(std::lround(look * 180 / M_PI))) + " deg)"
                    : std::string(" (energy <= T)")) +
          "\n\n| T | declared | precision (within " + std::to_string(cfg.success_radius_m).substr(0, 4) +
          " m) | recall (views within 0.5 m) |\n|---|---|---|---|\n";
    config::Json rows = config::Json::array();
    std::vector<float> near_e;
    for (const auto& s : samples)
      if (s.distance <= 0.5) near_e.push_back(verified ? s.look_energy : s.energy);
    std::sort(near_e.begin(), near_e.end());
    for (int r = 1; r <= 10 && !near_e.empty(); ++r) {  // the thresholds that recall 10 %, 20 %, ... of the near views
      const double t = near_e[std::min(near_e.size() - 1, static_cast<std::size_t>(std::ceil(0.1 * r * near_e.size())) - 1)];
      const Point pt = decide(verified, t);
      std::snprintf(buf, sizeof buf, "| %.4f | %d | %.3f | %.3f |\n", pt.threshold, pt.declared, pt.precision, pt.recall);
      md += buf;
      rows.push_back({{"threshold", pt.threshold}, {"declared", pt.declared}, {"precision", pt.precision}, {"recall", pt.recall}});
    }
    std::snprintf(buf, sizeof buf,
                  "\nbest precision at recall >= 0.60: %.3f (T %.4f, recall %.3f); largest T with precision >= %.2f: %.4f "
                  "(recall %.3f)\n",
                  best_at_06.precision, best_at_06.threshold, best_at_06.recall, want, largest.threshold, largest.recall);
    md += buf;
    tables[name] = rows;
    recommended[name] = {{"precision_at_recall_0.6", best_at_06.precision},
                         {"threshold_at_recall_0.6", std::isfinite(best_at_06.threshold) ? config::Json(best_at_06.threshold) : config::Json()},
                         {"largest_threshold_at_precision", std::isfinite(largest.threshold) ? config::Json(largest.threshold) : config::Json()},
                         {"recall_at_that_threshold", largest.recall}};
  }
  config::Json gated = config::Json::array();
  if (geometric) {
    // the verified decision with a geometric gate: the best precision at recall >= 0.6 for each inlier floor
    const double max_zoom = cfg.navigator.arrival_max_zoom;
    md += "\n**verified decision with the geometric check** (homography inliers >= N at a zoom within 1/" +
          std::to_string(max_zoom).substr(0, 4) + ".." + std::to_string(max_zoom).substr(0, 4) +
          ", baseline <= " + std::to_string(cfg.navigator.arrival_max_baseline).substr(0, 4) +
          "; skipped for a goal photo with fewer than F ORB features): best precision at recall >= 0.60\n\n"
          "| N | F | precision | recall | T |\n|---|---|---|---|---|\n";
    std::vector<float> cands;
    for (const auto& s : samples) cands.push_back(s.look_energy);
    std::sort(cands.begin(), cands.end());
    cands.erase(std::unique(cands.begin(), cands.end()), cands.end());
    for (const auto& [floor, min_features] : std::vector<std::pair<int, int>>{
             {10, 10}, {10, 100}, {10, 200}, {20, 20}, {20, 100}, {20, 200}, {30, 100}, {30, 200}, {40, 200}}) {
      Point best{NAN, 0, 0, 0};
      for (float t : cands) {
        int declared = 0, good = 0, hit = 0;
        for (const auto& s : samples) {
          const double max_baseline = cfg.navigator.arrival_max_baseline;
          const bool geo_ok = s.goal_features < std::max(floor, min_features) ||
                              (s.inliers >= floor && s.zoom * max_zoom >= 1 && s.zoom <= max_zoom &&
                               (max_baseline == 0 || (s.baseline >= 0 && s.baseline <= max_baseline)));
          if (!(s.energy <= candidate || look == 0) || s.look_energy > t || !geo_ok) continue;
          ++declared;
          good += s.distance <= cfg.success_radius_m;
          hit += s.distance <= 0.5;
        }
        const Point pt{t, declared ? static_cast<double>(good) / declared : 1.0, near ? static_cast<double>(hit) / near : 0.0, declared};
        if (pt.recall >= 0.6 && pt.precision > best.precision) best = pt;
      }
      std::snprintf(buf, sizeof buf, "| %d | %d | %.3f | %.3f | %.4f |\n", floor, min_features, best.precision, best.recall,
                    best.threshold);
      md += buf;
      gated.push_back({{"min_inliers", floor}, {"min_goal_features", min_features}, {"precision", best.precision}, {"recall", best.recall},
                       {"threshold", std::isfinite(best.threshold) ? config::Json(best.threshold) : config::Json()}});
    }
  }
  std::printf("%s", md.c_str());
  config::Json out = {{"seed", seed},
                      {"max_heading_deg", max_heading * 180 / M_PI},
                      {"features", features},
                      {"goals", goals},
                      {"model", model_path},
                      {"image_size", size},
                      {"success_radius_m", cfg.success_radius_m},
                      {"arrival_energy", candidate},
                      {"look_deg", look * 180 / M_PI},
                      {"look_step_deg", look_step * 180 / M_PI},
                      {"near_below_far", {{"single", single.auc()}, {"look_around", looked.auc()}, {"pairs", single.pairs}}},
                      {"precision_target", want},
                      {"recommended", recommended},
                      {"by_distance", by_distance},
                      {"tables", tables},
                      {"geometric_gate", gated},
                      {"samples", config::Json::array()}};
  for (const auto& s : samples)
    out["samples"].push_back({{"goal", s.goal},
                              {"distance_m", s.distance},
                              {"heading_rad", s.heading},
                              {"energy", s.energy},
                              {"look_energy", s.look_energy},
                              {"look_heading_rad", s.look_heading},
                              {"inliers", s.inliers},
                              {"geometric_yaw_rad", s.geo_yaw},
                              {"zoom", s.zoom},
                              {"baseline", s.baseline},
                              {"goal_features", s.goal_features}});
  const std::filesystem::path json_file(a.get("json"));
  if (json_file.has_parent_path()) std::filesystem::create_directories(json_file.parent_path());
  std::ofstream(json_file) << out.dump(1) << "\n";
  std::ofstream(json_file.parent_path() / (json_file.stem().string() + ".md")) << "# relnwm eval arrival\n\n" << md;
  return 0;
#endif
}

}  // namespace relnwm::cli
