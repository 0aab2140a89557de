#include "engine/train/encoder_trainer.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <numbers>
#include <unordered_map>

#include "engine/core/error.hpp"
#include "engine/core/log.hpp"
#include "engine/float16.hpp"
#include "engine/preprocess.hpp"
#include "engine/rng.hpp"
#include "engine/se2.hpp"
#include "engine/train/train_util.hpp"
#include "engine/train/vit_torch.hpp"

namespace relnwm::train {

namespace fs = std::filesystem;
using Frame = PlaceFrames::Frame;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr const char* kCheckpointFormat = "relnwm-encoder-checkpoint/1";
constexpr double kDeg = std::numbers::pi / 180.0;
constexpr int kHistoryColumns = 10;
// validation: what eval arrival and the targets measure
constexpr double kNearM = 0.5, kFarM = 2.0, kSuccessM = 1.0, kValHeading = 45 * kDeg, kRecall = 0.6;

double heading_diff(double a, double b) { return std::abs(engine::wrap_angle(a - b)); }
double dist(const Frame& a, const Frame& b) { return std::hypot(a.x - b.x, a.y - b.y); }
// within two frames of each other in one trajectory
bool adjacent(const Frame& a, const Frame& b) {
  return a.trajectory == b.trajectory && std::abs(static_cast<long>(a.index) - static_cast<long>(b.index)) <= 2;
}

// Candidate positives of every training frame: same group, within the radius and heading, not itself.
struct PlaceIndex {
  std::vector<std::vector<std::uint32_t>> positives;        // per frame (indices into frames)
  std::vector<std::vector<std::uint32_t>> group_frames;     // per group, the training frames
  std::vector<std::uint32_t> anchors;                       // training frames with at least one positive
};

PlaceIndex build_index(const std::vector<Frame>& frames, const std::vector<std::uint32_t>& train, std::size_t groups,
                       const EncoderTrainConfig& c) {
  PlaceIndex ix;
  ix.positives.resize(frames.size());
  ix.group_frames.resize(groups);
  for (auto i : train) ix.group_frames[frames[i].group].push_back(i);
  const double cell = std::max(c.positive_radius_m, 1e-3);
  for (const auto& members : ix.group_frames) {
    std::unordered_map<std::int64_t, std::vector<std::uint32_t>> grid;
    auto key = [&](long cx, long cy) { return (static_cast<std::int64_t>(cx) << 32) ^ static_cast<std::uint32_t>(cy); };
    for (auto i : members)
      grid[key(std::lround(std::floor(frames[i].x / cell)), std::lround(std::floor(frames[i].y / cell)))].push_back(i);
    for (auto i : members) {
      const long cx = std::lround(std::floor(frames[i].x / cell)), cy = std::lround(std::floor(frames[i].y / cell));
      for (long dx = -1; dx <= 1; ++dx)
        for (long dy = -1; dy <= 1; ++dy) {
          const auto it = grid.find(key(cx + dx, cy + dy));
          if (it == grid.end()) continue;
          for (auto j : it->second)
            if (j != i && dist(frames[i], frames[j]) <= c.positive_radius_m &&
                heading_diff(frames[i].yaw, frames[j].yaw) <= c.positive_heading_deg * kDeg)
              ix.positives[i].push_back(j);
        }
      auto& pos = ix.positives[i];
      std::sort(pos.begin(), pos.end());
      // revisits over the next frames of the same run: a goal photo is taken at another time
      std::vector<std::uint32_t> revisits;
      for (auto j : pos)
        if (!adjacent(frames[i], frames[j])) revisits.push_back(j);
      if (!revisits.empty()) pos = std::move(revisits);
    }
  }
  for (auto i : train)
    if (!ix.positives[i].empty()) ix.anchors.push_back(i);
  return ix;
}

// The views of one step: anchors, their positives, their hard negatives. A function of (seed, step).
std::vector<std::uint32_t> sample_views(const PlaceIndex& ix, const std::vector<Frame>& frames,
                                        const std::vector<std::uint32_t>& train, const EncoderTrainConfig& c, int step) {
  engine::Rng rng(c.seed, 2'000'000 + static_cast<std::uint64_t>(step));
  const auto n = static_cast<std::size_t>(c.batch);
  std::vector<std::uint32_t> a(n), p(n), q(n);
  for (std::size_t k = 0; k < n; ++k) {
    a[k] = ix.anchors[rng.next_u64() % ix.anchors.size()];
    const auto& pos = ix.positives[a[k]];
    p[k] = pos[rng.next_u64() % pos.size()];
    const Frame& fa = frames[a[k]];
    const auto& members = ix.group_frames[fa.group];
    std::uint32_t pick = 0;
    bool found = false, fallback = false;
    for (int t = 0; t < 64 && !found; ++t) {
      const auto j = members[rng.next_u64() % members.size()];
      if (dist(fa, frames[j]) < c.negative_radius_m) continue;
      if (!fallback) pick = j, fallback = true;  // far, any heading
      if (heading_diff(fa.yaw, frames[j].yaw) <= c.negative_heading_deg * kDeg) pick = j, found = true;
    }
    if (!fallback) pick = train[rng.next_u64() % train.size()];  // a small group: any frame (maybe another group's)
    q[k] = pick;
  }
  std::vector<std::uint32_t> v;
  v.reserve(3 * n);
  for (const auto* part : {&a, &p, &q}) v.insert(v.end(), part->begin(), part->end());
  return v;
}

torch::Tensor pixels_of(const PlaceFrames& d, std::span<const std::uint32_t> views) {
  const std::int64_t s = d.size, frame = 3 * s * s;
  auto t = torch::empty({static_cast<std::int64_t>(views.size()), 3, s, s}, torch::kUInt8);
  auto* dst = t.data_ptr<std::uint8_t>();
  for (std::size_t k = 0; k < views.size(); ++k)
    std::copy_n(d.pixels.data() + static_cast<std::size_t>(views[k]) * frame, frame, dst + k * frame);
  return t;
}

torch::Tensor normalise(torch::Tensor x01) {
  const auto mean = torch::tensor({engine::kImageNetMean[0], engine::kImageNetMean[1], engine::kImageNetMean[2]}).view({1, 3, 1, 1});
  const auto std = torch::tensor({engine::kImageNetStd[0], engine::kImageNetStd[1], engine::kImageNetStd[2]}).view({1, 3, 1, 1});
  return (x01 - mean.to(x01.device())) / std.to(x01.device());
}

// brightness, contrast and saturation, each factor from [1 − a, 1 + a] per view (the torch generator)
torch::Tensor jitter(torch::Tensor x, double a) {
  if (a <= 0) return x;
  const auto b = x.size(0);
  auto factor = [&] { return (1.0 + a * (2 * torch::rand({b, 1, 1, 1}) - 1)).to(x.device()); };
  const auto gray_of = [](const torch::Tensor& y) {
    return (0.299 * y.select(1, 0) + 0.587 * y.select(1, 1) + 0.114 * y.select(1, 2)).unsqueeze(1);
  };
  x = x * factor();
  const auto mean = gray_of(x).mean({2, 3}, true);
  x = (x - mean) * factor() + mean;
  const auto gray = gray_of(x);
  x = (x - gray) * factor() + gray;
  return x.clamp(0, 1);
}

torch::Tensor teacher_of(const PlaceFrames& d, std::span<const std::uint32_t> views) {
  const std::int64_t m = d.teacher_tokens, dt = d.teacher_dim;
  auto t = torch::empty({static_cast<std::int64_t>(views.size()), m, dt}, torch::kFloat32);
  float* dst = t.data_ptr<float>();
  for (std::size_t k = 0; k < views.size(); ++k) {
    const std::uint16_t* src = d.teacher.data() + static_cast<std::size_t>(views[k]) * m * dt;
    for (std::int64_t i = 0; i < m * dt; ++i) dst[k * m * dt + i] = engine::f16_to_f32(src[i]);
  }
  return t;
}

// the pose kernel between the views of a batch: exp(−d²/2σ² − Δψ²/2σψ²) within a group, 0 across, 0 on the diagonal
torch::Tensor pose_kernel(const std::vector<Frame>& frames, std::span<const std::uint32_t> views, const EncoderTrainConfig& c) {
  const auto n = static_cast<std::int64_t>(views.size());
  auto w = torch::zeros({n, n}, torch::kFloat32);
  auto a = w.accessor<float, 2>();
  const double sd = 2 * c.sigma_m * c.sigma_m, sh = 2 * std::pow(c.sigma_heading_deg * kDeg, 2);
  for (std::int64_t i = 0; i < n; ++i)
    for (std::int64_t j = 0; j < n; ++j) {
      const Frame& fi = frames[views[i]];
      const Frame& fj = frames[views[j]];
      if (i == j || fi.group != fj.group) continue;
      const double d = dist(fi, fj), h = heading_diff(fi.yaw, fj.yaw);
      const double k = std::exp(-d * d / sd - h * h / sh);
      if (k >= 1e-3) a[i][j] = static_cast<float>(k);
    }
  return w;
}

struct Losses {
  torch::Tensor total, place, distill;
};

struct Model {
  std::shared_ptr<VitTorch> vit;
  torch::nn::Linear projector{nullptr};  // distillation only, when the widths differ
  std::vector<torch::Tensor> parameters() const {
    auto p = vit->parameters();
    if (projector) {
      auto q = projector->parameters();
      p.insert(p.end(), q.begin(), q.end());
    }
    return p;
  }
};

Losses step_losses(Model& m, const PlaceFrames& d, std::span<const std::uint32_t> views, const EncoderTrainConfig& c,
                   const torch::Device& dev) {
  auto x = pixels_of(d, views).to(dev).to(torch::kFloat32) / 255.0;
  x = normalise(jitter(x, c.color_jitter));
  const int grid = c.image_size / m.vit->config().patch_size;
  const auto patches = m.vit->forward(x);
  const auto pooled = torch::avg_pool2d(
      patches.transpose(1, 2).reshape({patches.size(0), patches.size(2), grid, grid}), c.pool);  // [V, D, g', g']
  const auto cells = pooled.flatten(2).transpose(1, 2);                                          // [V, M, D]
  Losses l;
  l.place = torch::zeros({}, torch::kFloat32).to(dev);
  l.distill = torch::zeros({}, torch::kFloat32).to(dev);
  if (c.place_weight > 0) {
    const auto unit = torch::nn::functional::normalize(cells, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-8));
    const auto f = unit.flatten(1) / std::sqrt(static_cast<double>(cells.size(1)));
    const auto n = f.size(0);
    const auto eye = torch::eye(n, torch::TensorOptions().dtype(torch::kBool).device(dev));
    const auto logits = (f.mm(f.t()) / c.temperature).masked_fill(eye, -1e4);
    const auto w = pose_kernel(d.frames, views, c).to(dev);
    const auto rows = w.sum(1);
    const auto valid = rows > 0;
    const auto p = w / rows.clamp_min(1e-12).unsqueeze(1);
    const auto ce = -(p * torch::log_softmax(logits, 1)).sum(1);
    l.place = ce.masked_select(valid).mean();
  }
  if (c.distill_weight > 0) {
    auto s = cells;
    if (m.projector) s = m.projector->forward(s);
    const auto t = teacher_of(d, views).to(dev);
    l.distill = (1.0 - torch::cosine_similarity(s, t, -1, 1e-8)).mean();
  }
  l.total = c.place_weight * l.place + c.distill_weight * l.distill;
  return l;
}

}  // namespace

torch::Tensor pooled_unit_states(const torch::Tensor& patches, int grid, int pool) {
  const auto pooled = torch::avg_pool2d(patches.transpose(1, 2).reshape({patches.size(0), patches.size(2), grid, grid}), pool);
  return torch::nn::functional::normalize(pooled.flatten(2).transpose(1, 2),
                                          torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-8));
}

EncoderValidation place_validation(const torch::Tensor& states, const std::vector<Frame>& frames) {
  EncoderValidation v;
  const auto n = static_cast<std::int64_t>(frames.size());
  if (n == 0) return {kNaN, kNaN, kNaN, kNaN, 0, 0};
  const auto m = static_cast<double>(states.size(1));
  const auto flat = states.to(torch::kCPU, torch::kFloat32).flatten(1).contiguous();
  std::map<std::uint32_t, std::vector<std::int64_t>> by_group;
  for (std::int64_t i = 0; i < n; ++i) by_group[frames[i].group].push_back(i);
  std::vector<float> near_all, far_all;
  struct Labelled {
    float e;
    double d;
  };
  std::vector<Labelled> all;
  double ordered = 0, pairs = 0;
  for (const auto& [g, idx] : by_group) {
    const auto sel = flat.index_select(0, torch::tensor(idx, torch::kInt64));
    const auto energy = (1.0 - sel.mm(sel.t()) / m).contiguous();
    auto e = energy.accessor<float, 2>();
    for (std::size_t a = 0; a < idx.size(); ++a) {
      const Frame& goal = frames[idx[a]];
      std::vector<float> near, far;
      for (std::size_t b = 0; b < idx.size(); ++b) {
        const Frame& o = frames[idx[b]];
        if (a == b || heading_diff(goal.yaw, o.yaw) > kValHeading) continue;
        if (adjacent(goal, o)) continue;
        const double d = dist(goal, o);
        const float en = e[static_cast<std::int64_t>(a)][static_cast<std::int64_t>(b)];
        all.push_back({en, d});
        if (d <= kNearM) near.push_back(en);
        else if (d > kFarM) far.push_back(en);
      }
      std::sort(far.begin(), far.end());
      for (float en : near) {
        const auto lo = std::lower_bound(far.begin(), far.end(), en), hi = std::upper_bound(far.begin(), far.end(), en);
        ordered += static_cast<double>(far.end() - hi) + 0.5 * static_cast<double>(hi - lo);
      }
      pairs += static_cast<double>(near.size()) * static_cast<double>(far.size());
      near_all.insert(near_all.end(), near.begin(), near.end());
      far_all.insert(far_all.end(), far.begin(), far.end());
    }
  }
  v.near_pairs = near_all.size();
  v.far_pairs = far_all.size();
  auto median = [](std::vector<float> x) {
    if (x.empty()) return kNaN;
    std::nth_element(x.begin(), x.begin() + static_cast<std::ptrdiff_t>(x.size() / 2), x.end());
    return static_cast<double>(x[x.size() / 2]);
  };
  v.auc = pairs > 0 ? ordered / pairs : kNaN;
  v.near_energy = median(near_all);
  v.far_energy = median(far_all);
  v.precision = kNaN;
  if (!near_all.empty()) {
    std::sort(near_all.begin(), near_all.end());
    const float thr = near_all[static_cast<std::size_t>(std::ceil(kRecall * near_all.size())) - 1];
    double declared = 0, good = 0;
    for (const auto& s : all)
      if (s.e <= thr) declared += 1, good += s.d <= kSuccessM;
    v.precision = declared > 0 ? good / declared : kNaN;
  }
  return v;
}

void EncoderTrainConfig::validate() const {
  auto need = [](bool ok, const char* what) {
    if (!ok) throw Error(what);
  };
  need(steps >= 1, "steps: must be >= 1");
  need(batch >= 2, "batch: must be >= 2");
  need(lr > 0, "lr: must be > 0");
  need(min_lr >= 0 && min_lr <= lr, "min_lr: must be in [0, lr]");
  need(weight_decay >= 0, "weight_decay: must be >= 0");
  need(beta1 >= 0 && beta1 < 1, "beta1: must be in [0, 1)");
  need(beta2 >= 0 && beta2 < 1, "beta2: must be in [0, 1)");
  need(warmup_steps >= 0, "warmup_steps: must be >= 0");
  need(clip >= 0, "clip: must be >= 0");
  need(image_size >= 8 && image_size <= 1024, "image_size: must be in [8, 1024]");
  need(pool >= 1, "pool: must be >= 1");
  need(place_weight >= 0 && distill_weight >= 0, "place_weight, distill_weight: must be >= 0");
  need(place_weight > 0 || distill_weight > 0, "place_weight, distill_weight: at least one must be > 0");
  need(temperature > 0, "temperature: must be > 0");
  need(sigma_m > 0 && sigma_heading_deg > 0, "sigma_m, sigma_heading_deg: must be > 0");
  need(positive_radius_m > 0 && positive_heading_deg > 0, "positive_radius_m, positive_heading_deg: must be > 0");
  need(negative_radius_m > positive_radius_m, "negative_radius_m: must be > positive_radius_m");
  need(negative_heading_deg > 0 && negative_heading_deg <= 180, "negative_heading_deg: must be in (0, 180]");
  need(color_jitter >= 0 && color_jitter < 1, "color_jitter: must be in [0, 1)");
  need(val_fraction >= 0 && val_fraction < 1, "val_fraction: must be in [0, 1)");
  need(val_every >= 1, "val_every: must be >= 1");
  need(val_max_frames >= 0, "val_max_frames: must be >= 0");
  need(checkpoint_every >= 0, "checkpoint_every: must be >= 0");
  need(log_every >= 1, "log_every: must be >= 1");
  need(threads >= 0, "threads: must be >= 0");
  if (device != "cpu" && device != "cuda") throw Error("device: expected cpu or cuda, got '" + device + "'");
}

void PlaceFrames::check() const {
  const std::size_t n = frames.size();
  if (size < 1) throw Error("place frames: no image size");
  if (pixels.size() != n * 3 * static_cast<std::size_t>(size) * size)
    throw Error("place frames: " + std::to_string(pixels.size()) + " pixel bytes for " + std::to_string(n) + " frames of " +
                std::to_string(size) + "x" + std::to_string(size));
  for (const auto& f : frames) {
    if (f.trajectory >= trajectory_names.size() || f.group >= group_names.size())
      throw Error("place frames: a frame names trajectory " + std::to_string(f.trajectory) + " / group " +
                  std::to_string(f.group) + " beyond the lists");
    if (!std::isfinite(f.x) || !std::isfinite(f.y) || !std::isfinite(f.yaw))
      throw Error("place frames: frame " + std::to_string(f.index) + " of " + trajectory_names[f.trajectory] +
                  " has a non-finite pose");
  }
  if (!teacher.empty() && teacher.size() != n * static_cast<std::size_t>(teacher_tokens) * teacher_dim)
    throw Error("place frames: teacher states do not match the frames");
}

namespace {

std::vector<double> row_values(const EncoderHistoryRow& r) {
  return {static_cast<double>(r.step), r.train_loss, r.place_loss, r.distill_loss, r.val_auc, r.val_precision,
          r.val_near_energy, r.val_far_energy, r.lr, 0.0};
}
EncoderHistoryRow row_of(const std::vector<double>& v) {
  return {static_cast<int>(v[0]), v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]};
}
constexpr const char* kCsvHeader = "step,train_loss,place_loss,distill_loss,val_auc,val_precision,val_near_energy,val_far_energy,lr";

void write_history(const std::string& path, const std::vector<EncoderHistoryRow>& rows) {
  std::vector<std::vector<double>> out;
  for (const auto& r : rows) {
    auto v = row_values(r);
    v.pop_back();
    out.push_back(v);
  }
  write_csv_atomic(path, kCsvHeader, out);
}

struct State {
  int step = 0;
  std::vector<EncoderHistoryRow> history;
  double acc[3] = {0, 0, 0};
  int acc_n = 0;
  EncoderValidation initial;
};

std::string config_json(const engine::VitConfig& v) { return config::to_json(v).dump(); }

void save(const std::string& path, Model& m, torch::optim::AdamW& opt, const State& s, const engine::VitConfig& vc,
          const EncoderTrainConfig& tc) {
  torch::serialize::OutputArchive archive, am, ap, ao;
  m.vit->save(am);
  archive.write("model", am);
  if (m.projector) {
    m.projector->save(ap);
    archive.write("projector", ap);
  }
  opt.save(ao);
  archive.write("optimizer", ao);
  archive.write("format", c10::IValue(std::string(kCheckpointFormat)));
  archive.write("vit_config", c10::IValue(config_json(vc)));
  archive.write("train_config", c10::IValue(config::to_json(tc).dump()));
  archive.write("step", torch::tensor(static_cast<std::int64_t>(s.step)));
  std::vector<std::vector<double>> rows;
  for (const auto& r : s.history) rows.push_back(row_values(r));
  archive.write("history", rows_to_tensor(rows, kHistoryColumns));
  archive.write("acc", torch::tensor({s.acc[0], s.acc[1], s.acc[2], static_cast<double>(s.acc_n), s.initial.auc,
                                      s.initial.precision, s.initial.near_energy, s.initial.far_energy},
                                     torch::kFloat64));
  save_torch_rng(archive);
  save_archive_atomic(archive, path);
}

State load(const std::string& path, Model& m, torch::optim::AdamW& opt, const engine::VitConfig& vc,
           const EncoderTrainConfig& tc) {
  if (!fs::exists(path)) throw Error(path + ": no such checkpoint");
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path);
  } catch (const c10::Error& e) {
    throw Error(path + ": not a readable checkpoint: " + e.what_without_backtrace());
  }
  State s;
  try {
    c10::IValue v;
    archive.read("format", v);
    if (!v.isString() || v.toStringRef() != kCheckpointFormat) throw Error(std::string("format is not ") + kCheckpointFormat);
    archive.read("vit_config", v);
    if (!v.isString() || v.toStringRef() != config_json(vc))
      throw Error("was trained with encoder config " + (v.isString() ? v.toStringRef() : std::string("?")) +
                  ", not this run's " + config_json(vc));
    archive.read("train_config", v);
    if (v.isString() && v.toStringRef() != config::to_json(tc).dump())
      log::warn("encoder_resume_recipe_changed").kv("checkpoint", path).kv("was", v.toStringRef()).kv("now", config::to_json(tc).dump());
    torch::serialize::InputArchive am, ap, ao;
    archive.read("model", am);
    m.vit->load(am);
    if (m.projector) {
      archive.read("projector", ap);
      m.projector->load(ap);
    }
    archive.read("optimizer", ao);
    opt.load(ao);
    auto read_tensor = [&](const char* key) {
      torch::Tensor t;
      archive.read(key, t);
      return t;
    };
    s.step = static_cast<int>(read_tensor("step").item<std::int64_t>());
    for (const auto& r : tensor_to_rows(read_tensor("history"))) s.history.push_back(row_of(r));
    const auto acc = read_tensor("acc").to(torch::kFloat64).contiguous();
    auto a = acc.accessor<double, 1>();
    s.acc[0] = a[0], s.acc[1] = a[1], s.acc[2] = a[2];
    s.acc_n = static_cast<int>(a[3]);
    s.initial = {a[4], a[5], a[6], a[7], 0, 0};
    load_torch_rng(archive);
  } catch (const c10::Error& e) {
    throw Error(path + ": " + e.what_without_backtrace());
  } catch (const Error& e) {
    throw e.with_context(path);
  }
  return s;
}

}  // namespace

EncoderTrainResult run_encoder_training(const EncoderTrainJob& job) {
  if (!job.data) throw Error("encoder train: no frames");
  const EncoderTrainConfig& cfg = job.train;
  cfg.validate();
  const engine::VitConfig vc = job.vit;
  vc.validate();
  const PlaceFrames& data = *job.data;
  data.check();
  if (data.size != cfg.image_size)
    throw Error("encoder train: the frames are " + std::to_string(data.size) + " px, the recipe's image_size is " +
                std::to_string(cfg.image_size));
  if (cfg.image_size % vc.patch_size)
    throw Error("encoder train: image_size " + std::to_string(cfg.image_size) + " is not a multiple of patch_size " +
                std::to_string(vc.patch_size));
  const int grid = cfg.image_size / vc.patch_size;
  if (grid % cfg.pool)
    throw Error("encoder train: the " + std::to_string(grid) + "x" + std::to_string(grid) + " patch grid does not divide by pool " +
                std::to_string(cfg.pool));
  const int tokens = (grid / cfg.pool) * (grid / cfg.pool);
  if (cfg.distill_weight > 0) {
    if (data.teacher.empty()) throw Error("encoder train: distill_weight > 0 needs teacher states (--teacher)");
    if (data.teacher_tokens != tokens)
      throw Error("encoder train: the teacher's states have " + std::to_string(data.teacher_tokens) +
                  " cells, the student's pooled grid " + std::to_string(tokens));
  }

  torch::Device device(torch::kCPU);
  if (cfg.device == "cuda") {
    if (!torch::cuda::is_available()) throw Error("encoder train: device cuda requested but this libtorch has no usable CUDA device");
    device = torch::Device(torch::kCUDA);
  }
  if (cfg.threads > 0) torch::set_num_threads(cfg.threads);

  // held-out frame groups (by seed), the rest trains
  std::vector<std::uint32_t> order(data.group_names.size());
  for (std::uint32_t g = 0; g < order.size(); ++g) order[g] = g;
  {
    engine::Rng rng(cfg.seed, engine::Rng::stream_of("encoder_val_groups"));
    for (std::size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[rng.next_u64() % i]);
  }
  std::size_t n_val = static_cast<std::size_t>(std::ceil(cfg.val_fraction * static_cast<double>(order.size())));
  if (order.size() < 2) n_val = 0;
  n_val = std::min(n_val, order.size() - 1);
  std::vector<bool> is_val(order.size(), false);
  for (std::size_t i = 0; i < n_val; ++i) is_val[order[i]] = true;
  std::vector<std::uint32_t> train, val_all;
  for (std::uint32_t i = 0; i < data.frames.size(); ++i) (is_val[data.frames[i].group] ? val_all : train).push_back(i);
  std::vector<std::uint32_t> val;
  {
    const std::size_t take =
        cfg.val_max_frames > 0 ? std::min<std::size_t>(val_all.size(), static_cast<std::size_t>(cfg.val_max_frames)) : val_all.size();
    for (std::size_t i = 0; i < take; ++i) val.push_back(val_all[i * val_all.size() / take]);
  }
  const PlaceIndex index = build_index(data.frames, train, data.group_names.size(), cfg);
  if (index.anchors.empty())
    throw Error("encoder train: " + job.data_path + ": no training frame has another view within " +
                std::to_string(cfg.positive_radius_m) + " m and " + std::to_string(cfg.positive_heading_deg) +
                " degrees in its frame group (check the poses, or widen positive_radius_m)");

  torch::manual_seed(cfg.seed);
  Model m;
  m.vit = std::make_shared<VitTorch>(vc);
  if (!job.init.empty()) {
    const auto [ic, iw] = engine::read_vit_weights(engine::SafetensorsFile::open(job.init));
    if (!ic.same_architecture(vc)) throw Error("encoder train: --init " + job.init + " has another architecture than the config");
    m.vit->load_engine_weights(iw);
  }
  if (cfg.distill_weight > 0 && data.teacher_dim != vc.embed_dim)
    m.projector = torch::nn::Linear(torch::nn::LinearOptions(vc.embed_dim, data.teacher_dim).bias(false));
  m.vit->to(device);
  if (m.projector) m.projector->to(device);
  torch::optim::AdamW opt(m.parameters(), torch::optim::AdamWOptions(cfg.lr)
                                              .betas({cfg.beta1, cfg.beta2})
                                              .weight_decay(cfg.weight_decay)
                                              .eps(1e-8));
  const std::string ckpt = stem_path(job.out) + ".ckpt", csv = stem_path(job.out) + ".history.csv";
  {
    std::error_code ec;
    const auto parent = fs::path(job.out).parent_path();
    if (!parent.empty()) fs::create_directories(parent, ec);
  }
  std::vector<Frame> val_frames;
  for (auto i : val) val_frames.push_back(data.frames[i]);
  auto validate_now = [&]() -> EncoderValidation {
    if (val.empty()) return {kNaN, kNaN, kNaN, kNaN, 0, 0};
    torch::NoGradGuard no_grad;
    m.vit->eval();
    std::vector<torch::Tensor> parts;
    for (std::size_t b = 0; b < val.size(); b += 64) {
      const auto views = std::span(val).subspan(b, std::min<std::size_t>(64, val.size() - b));
      const auto x = normalise(pixels_of(data, views).to(device).to(torch::kFloat32) / 255.0);
      parts.push_back(pooled_unit_states(m.vit->forward(x), grid, cfg.pool).to(torch::kCPU));
    }
    m.vit->train();
    return place_validation(torch::cat(parts, 0), val_frames);
  };

  State s;
  const int total = cfg.steps;
  if (!job.resume.empty()) {
    s = load(job.resume, m, opt, vc, cfg);
    if (s.step > total)
      throw Error(job.resume + ": already at step " + std::to_string(s.step) + ", beyond this run's " + std::to_string(total));
    log::info("encoder_train_resume").kv("checkpoint", job.resume).kv("step", s.step);
  } else {
    s.initial = validate_now();
    s.history.push_back({0, kNaN, kNaN, kNaN, s.initial.auc, s.initial.precision, s.initial.near_energy,
                         s.initial.far_energy, cosine_lr(cfg.lr, cfg.min_lr, cfg.warmup_steps, 0, total)});
  }
  log::info("encoder_train_start")
      .kv("data", job.data_path)
      .kv("frames", data.frames.size())
      .kv("train_frames", train.size())
      .kv("anchors", index.anchors.size())
      .kv("val_frames", val.size())
      .kv("val_groups", n_val)
      .kv("steps", total)
      .kv("from_step", s.step)
      .kv("initial_val_auc", s.initial.auc)
      .kv("initial_val_precision", s.initial.precision);

  const int start_step = s.step;
  const int stop = job.stop_after > 0 ? std::min(job.stop_after, total) : total;
  ProgressLine progress(start_step, stop, total);
  EncoderValidation last = s.initial;
  for (const auto& r : s.history)
    if (std::isfinite(r.val_auc)) last = {r.val_auc, r.val_precision, r.val_near_energy, r.val_far_energy, 0, 0};
  double ema = kNaN;
  m.vit->train();
  while (s.step < stop) {
    const double lr = cosine_lr(cfg.lr, cfg.min_lr, cfg.warmup_steps, s.step, total);
    for (auto& g : opt.param_groups()) static_cast<torch::optim::AdamWOptions&>(g.options()).lr(lr);
    const auto views = sample_views(index, data.frames, train, cfg, s.step);
    const Losses l = step_losses(m, data, views, cfg, device);
    const double lv = l.total.item<double>();
    if (!std::isfinite(lv))
      throw Error("encoder train: the loss is " + std::to_string(lv) + " at step " + std::to_string(s.step + 1) +
                  " (the model diverged: lower lr); the step was not applied");
    opt.zero_grad();
    l.total.backward();
    if (cfg.clip > 0) torch::nn::utils::clip_grad_norm_(m.parameters(), cfg.clip);
    opt.step();
    ++s.step;
    s.acc[0] += lv;
    s.acc[1] += l.place.item<double>();
    s.acc[2] += l.distill.item<double>();
    ++s.acc_n;
    ema = std::isfinite(ema) ? 0.95 * ema + 0.05 * lv : lv;

    const bool at_val = s.step % cfg.val_every == 0 || s.step == total;
    const bool at_log = s.step % cfg.log_every == 0;
    if (at_val || at_log) {
      EncoderHistoryRow row{s.step, s.acc[0] / s.acc_n, s.acc[1] / s.acc_n, s.acc[2] / s.acc_n, kNaN, kNaN, kNaN, kNaN, lr};
      s.acc[0] = s.acc[1] = s.acc[2] = 0;
      s.acc_n = 0;
      if (at_val) {
        last = validate_now();
        row.val_auc = last.auc;
        row.val_precision = last.precision;
        row.val_near_energy = last.near_energy;
        row.val_far_energy = last.far_energy;
      }
      s.history.push_back(row);
      if (!job.progress_bar || at_val)
        log::info(at_val ? "encoder_train_validation" : "encoder_train_step")
            .kv("step", s.step)
            .kv("of", total)
            .kv("train_loss", row.train_loss)
            .kv("place_loss", row.place_loss)
            .kv("distill_loss", row.distill_loss)
            .kv("val_auc", row.val_auc)
            .kv("val_precision", row.val_precision)
            .kv("val_near_energy", row.val_near_energy)
            .kv("val_far_energy", row.val_far_energy)
            .kv("lr", lr);
      if (at_val) {
        write_history(csv, s.history);
        if (job.on_validation) job.on_validation(s.history);
      }
    }
    if (job.progress_bar) {
      char text[128];
      std::snprintf(text, sizeof text, "loss %.4f auc %.4f prec %.3f lr %.2e", ema, last.auc, last.precision, lr);
      progress.update(s.step, text);
    }
    if ((cfg.checkpoint_every > 0 && s.step % cfg.checkpoint_every == 0) || s.step == stop) save(ckpt, m, opt, s, vc, cfg);
  }
  if (s.step == start_step) save(ckpt, m, opt, s, vc, cfg);
  write_history(csv, s.history);

  EncoderTrainResult r;
  r.steps = s.step;
  r.total_steps = total;
  r.initial = s.initial;
  r.final = last;
  for (auto it = s.history.rbegin(); it != s.history.rend(); ++it)
    if (std::isfinite(it->train_loss)) {
      r.final_train_loss = it->train_loss;
      break;
    }
  r.history = s.history;
  r.checkpoint_path = ckpt;
  r.csv_path = csv;
  r.train_frames = train.size();
  r.val_frames = val.size();
  r.val_groups = n_val;
  r.train_groups = data.group_names.size() - n_val;
  char id[160];
  std::snprintf(id, sizeof id, "relnwm_vit_p%d_d%d_l%d_%dpx_seed%llu_%dsteps", vc.patch_size, vc.embed_dim, vc.depth,
                cfg.image_size, static_cast<unsigned long long>(cfg.seed), total);
  r.encoder_id = job.encoder_id.empty() ? std::string(id) : job.encoder_id;
  if (s.step < total) return r;

  auto num = [](double v) { return std::isfinite(v) ? config::Json(v) : config::Json(); };
  const config::Json recipe = {{"train", config::to_json(cfg)},
                               {"vit", config::to_json(vc)},
                               {"data", job.data_path},
                               {"init", job.init},
                               {"teacher", data.teacher_id},
                               {"steps", s.step},
                               {"train_frames", train.size()},
                               {"train_groups", r.train_groups},
                               {"val_frames", val.size()},
                               {"val_groups", n_val},
                               {"initial_val_auc", num(r.initial.auc)},
                               {"initial_val_precision", num(r.initial.precision)},
                               {"final_val_auc", num(r.final.auc)},
                               {"final_val_precision", num(r.final.precision)},
                               {"final_val_near_energy", num(r.final.near_energy)},
                               {"final_val_far_energy", num(r.final.far_energy)},
                               {"final_train_loss", r.final_train_loss}};
  m.vit->to(torch::kCPU);
  export_vit(*m.vit, job.out, job.storage,
             {{"relnwm.encoder_id", r.encoder_id},
              {"relnwm.image_size", std::to_string(cfg.image_size)},
              {"relnwm.state_pool", std::to_string(cfg.pool)},
              {"relnwm.encoder_training", recipe.dump()}});
  r.model_path = job.out;
  log::info("encoder_train_done")
      .kv("encoder", job.out)
      .kv("encoder_id", r.encoder_id)
      .kv("steps", s.step)
      .kv("final_val_auc", r.final.auc)
      .kv("final_val_precision", r.final.precision);
  return r;
}

}  // namespace relnwm::train
