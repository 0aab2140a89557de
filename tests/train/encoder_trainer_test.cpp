// The encoder trainer (engine/train/encoder_trainer.cpp) and its libtorch ViT (vit_torch.cpp): the
// exported file runs in engine::VitEncoder with the torch model's outputs, gradients reach every
// parameter, the validation figures mean what they say, training on posed views improves the
// place ordering on held-out groups, resuming is bit-identical, and `relnwm encoder train` reads a
// GNM-layout dataset and writes the encoder, checkpoint, CSV and PNG.
#include "engine/train/encoder_trainer.hpp"

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <sstream>

#include "engine/core/error.hpp"
#include "engine/float16.hpp"
#include "engine/rng.hpp"
#include "engine/safetensors.hpp"
#include "engine/train/vit_torch.hpp"
#include "engine/vit_encoder.hpp"
#include "robot/dataset/gnm_dataset.hpp"
#include "tests/test_util.hpp"

namespace relnwm::train {
namespace {

using test::TempDir;

engine::VitConfig tiny_vit() {
  engine::VitConfig c;
  c.patch_size = 4;
  c.embed_dim = 32;
  c.depth = 2;
  c.num_heads = 2;
  c.ffn_dim = 64;
  c.num_registers = 2;
  return c;
}

std::vector<float> values(const torch::Tensor& t) {
  const auto c = t.detach().to(torch::kFloat32).contiguous();
  return {c.data_ptr<float>(), c.data_ptr<float>() + c.numel()};
}

std::string read_text(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

TEST(VitTorch, ExportedWeightsRunInTheEngineWithTheSameOutputs) {
  TempDir d;
  torch::manual_seed(3);
  VitTorch vit(tiny_vit());
  {
    // move every parameter off its init so that LayerScale, biases and LayerNorm affines all matter
    torch::NoGradGuard g;
    for (auto& p : vit.parameters()) p.add_(0.05 * torch::randn_like(p));
  }
  const auto pixels = torch::randn({2, 3, 32, 24});
  const auto want = vit.forward(pixels);  // [2, 48, 32]
  export_vit(vit, d.file("e32.safetensors"), engine::DType::F32, {{"relnwm.encoder_id", "t"}});
  const auto enc = engine::VitEncoder::load(d.file("e32.safetensors"));
  EXPECT_TRUE(enc.config().same_architecture(tiny_vit()));
  engine::VitWorkspace ws(enc, {.max_batch = 2, .max_height = 32, .max_width = 24, .threads = 1});
  const auto px = values(pixels);
  enc.forward(px, 2, 32, 24, ws);
  for (int b = 0; b < 2; ++b)
    EXPECT_LT(test::max_abs_diff(ws.patches(b), values(want[b])), 1e-4f) << "image " << b;
  // F16 storage: half the bytes, outputs within fp16 rounding of the weights
  export_vit(vit, d.file("e16.safetensors"), engine::DType::F16);
  EXPECT_LT(std::filesystem::file_size(d.file("e16.safetensors")), 0.6 * std::filesystem::file_size(d.file("e32.safetensors")));
  const auto enc16 = engine::VitEncoder::load(d.file("e16.safetensors"));
  engine::VitWorkspace ws16(enc16, {.max_batch = 2, .max_height = 32, .max_width = 24, .threads = 1});
  enc16.forward(px, 2, 32, 24, ws16);
  EXPECT_LT(test::max_abs_diff(ws16.patches(0), values(want[0])), 0.05f);
  // and back: engine weights load into a fresh module bit for bit
  VitTorch again(tiny_vit());
  again.load_engine_weights(engine::read_vit_weights(engine::SafetensorsFile::open(d.file("e32.safetensors"))).second);
  EXPECT_EQ(test::max_abs_diff(values(again.forward(pixels)), values(want)), 0.0f);
}

TEST(VitTorch, EveryParameterGetsAGradientAndAKBiasIsRefused) {
  torch::manual_seed(0);
  VitTorch vit(tiny_vit());
  vit.forward(torch::randn({2, 3, 16, 16})).pow(2).mean().backward();
  for (const auto& item : vit.named_parameters()) {
    ASSERT_TRUE(item.value().grad().defined()) << item.key();
    EXPECT_GT(item.value().grad().abs().sum().item<double>(), 0.0) << item.key();
  }
  auto w = engine::init_vit_weights(tiny_vit(), 1);
  w.blocks[1].qkv_b[tiny_vit().embed_dim + 3] = 0.5f;  // a K bias, which DINOv3 (and the HF layout) does not have
  RELNWM_EXPECT_THROW_MESSAGE(vit.load_engine_weights(w), Error, "K bias");
  RELNWM_EXPECT_THROW_MESSAGE(vit.forward(torch::randn({1, 3, 15, 16})), Error, "multiples of the patch size");
}

// states whose energy grows with distance: a unit vector per cell that turns with x
TEST(PlaceValidation, PerfectOrderingIsOneAndNoiseIsAHalf) {
  std::vector<PlaceFrames::Frame> frames;
  for (int i = 0; i < 60; ++i) frames.push_back({0.1f * i, 0.0f, 0.0f, static_cast<std::uint32_t>(i % 3), 0, static_cast<std::uint32_t>(i)});
  auto states = torch::zeros({60, 4, 2});
  for (int i = 0; i < 60; ++i) {
    states.index_put_({i, torch::indexing::Slice(), 0}, std::cos(0.05 * i));
    states.index_put_({i, torch::indexing::Slice(), 1}, std::sin(0.05 * i));
  }
  const auto good = place_validation(states, frames);
  EXPECT_DOUBLE_EQ(good.auc, 1.0);
  EXPECT_DOUBLE_EQ(good.precision, 1.0);
  EXPECT_LT(good.near_energy, good.far_energy);
  EXPECT_GT(good.near_pairs, 0u);
  torch::manual_seed(1);
  const auto noise = torch::nn::functional::normalize(torch::randn({60, 4, 8}),
                                                      torch::nn::functional::NormalizeFuncOptions().dim(-1));
  EXPECT_NEAR(place_validation(noise, frames).auc, 0.5, 0.1);
  // frames facing away (> 45°) are not compared
  for (auto& f : frames) f.yaw = static_cast<float>(f.index % 2 ? std::numbers::pi : 0.0);
  const auto opposite = place_validation(states, frames);
  EXPECT_LT(opposite.near_pairs + opposite.far_pairs, good.near_pairs + good.far_pairs);
}

// An overhead camera over a smooth random colour field per group: views of nearby poses overlap,
// distant ones do not, a turn rotates the view.
struct Overhead {
  double a[3][3], b[3][3], phase[3][3];
  explicit Overhead(std::uint64_t seed) {
    engine::Rng rng(seed, 7);
    for (int c = 0; c < 3; ++c)
      for (int k = 0; k < 3; ++k) {
        const double f = 2 * std::numbers::pi / (0.8 + 1.2 * rng.uniform()), th = 2 * std::numbers::pi * rng.uniform();
        a[c][k] = f * std::cos(th), b[c][k] = f * std::sin(th), phase[c][k] = 2 * std::numbers::pi * rng.uniform();
      }
  }
  // planar [3, s, s] in [0, 1]
  std::vector<float> view(double x, double y, double yaw, int s) const {
    std::vector<float> out(static_cast<std::size_t>(3) * s * s);
    for (int v = 0; v < s; ++v)
      for (int u = 0; u < s; ++u) {
        const double fx = 1.6 * ((u + 0.5) / s - 0.5) + 0.8, fy = 1.6 * ((v + 0.5) / s - 0.5);  // ahead of the robot
        const double wx = x + fx * std::cos(yaw) - fy * std::sin(yaw), wy = y + fx * std::sin(yaw) + fy * std::cos(yaw);
        for (int c = 0; c < 3; ++c) {
          double val = 0;
          for (int k = 0; k < 3; ++k) val += std::sin(a[c][k] * wx + b[c][k] * wy + phase[c][k]);
          out[(static_cast<std::size_t>(c) * s + v) * s + u] = static_cast<float>(0.5 + val / 6.5);
        }
      }
    return out;
  }
};

// groups x trajectories x frames random walks (0.25 m steps) in a 5 m square
struct Walk {
  std::string traj;
  int group;
  std::vector<robot::GnmPose> poses;
};
std::vector<Walk> walks(int groups, int trajs, int frames) {
  std::vector<Walk> out;
  for (int g = 0; g < groups; ++g)
    for (int t = 0; t < trajs; ++t) {
      engine::Rng rng(100 + g, t);
      Walk w{"w" + std::to_string(g) + "_t" + std::to_string(t), g, {}};
      double x = 5 * rng.uniform(), y = 5 * rng.uniform(), yaw = 2 * std::numbers::pi * rng.uniform();
      for (int i = 0; i < frames; ++i) {
        w.poses.push_back({x, y, yaw});
        yaw += 0.5 * rng.uniform_pm1();
        x = std::clamp(x + 0.25 * std::cos(yaw), 0.0, 5.0);
        y = std::clamp(y + 0.25 * std::sin(yaw), 0.0, 5.0);
      }
      out.push_back(std::move(w));
    }
  return out;
}

PlaceFrames overhead_frames(int groups, int trajs, int frames, int size) {
  PlaceFrames d;
  d.size = size;
  for (int g = 0; g < groups; ++g) d.group_names.push_back("w" + std::to_string(g));
  for (const auto& w : walks(groups, trajs, frames)) {
    const Overhead field(w.group);
    const auto ti = static_cast<std::uint32_t>(d.trajectory_names.size());
    d.trajectory_names.push_back(w.traj);
    for (std::size_t i = 0; i < w.poses.size(); ++i) {
      const auto& p = w.poses[i];
      d.frames.push_back({static_cast<float>(p.x), static_cast<float>(p.y), static_cast<float>(p.yaw), ti,
                          static_cast<std::uint32_t>(w.group), static_cast<std::uint32_t>(i)});
      for (float v : field.view(p.x, p.y, p.yaw, size)) d.pixels.push_back(static_cast<std::uint8_t>(std::lround(v * 255)));
    }
  }
  return d;
}

EncoderTrainConfig tiny_recipe() {
  EncoderTrainConfig c;
  c.steps = 60;
  c.batch = 8;
  c.lr = 1e-3;
  c.warmup_steps = 5;
  c.image_size = 32;
  c.pool = 2;
  c.val_fraction = 0.25;
  c.val_every = 30;
  c.checkpoint_every = 0;
  c.threads = 1;
  return c;
}

TEST(EncoderTrainer, PoseSupervisionImprovesThePlaceOrderingOnHeldOutGroups) {
  TempDir d;
  // measured: AUC 0.79 -> 0.87 by step 50 (16 groups, 12 training); 8 groups were too few to generalise
  const PlaceFrames data = overhead_frames(16, 2, 40, 32);
  EncoderTrainJob job{.vit = tiny_vit(), .train = tiny_recipe(), .data = &data, .data_path = "overhead",
                      .out = d.file("enc.safetensors")};
  const auto r = run_encoder_training(job);
  EXPECT_EQ(r.steps, 60);
  EXPECT_EQ(r.val_groups, 4u);
  EXPECT_EQ(r.val_frames, 320u);
  ASSERT_TRUE(std::isfinite(r.initial.auc) && std::isfinite(r.final.auc));
  EXPECT_GT(r.final.auc, r.initial.auc + 0.03) << "initial " << r.initial.auc << " final " << r.final.auc;
  EXPECT_LT(r.history.back().train_loss, r.history[1].train_loss);
  // the file: HF names, the recipe, the run-time input size, readable by the engine
  const auto f = engine::SafetensorsFile::open(r.model_path);
  EXPECT_NE(f.find("layer.1.attention.q_proj.weight"), nullptr);
  EXPECT_EQ(f.find("layer.0.attention.q_proj.weight")->dtype, engine::DType::F16);
  EXPECT_EQ(f.metadata().at("relnwm.image_size"), "32");
  EXPECT_EQ(f.metadata().at("relnwm.encoder_id"), r.encoder_id);
  const auto recipe = config::parse(f.metadata().at("relnwm.encoder_training"), "recipe");
  EXPECT_EQ(recipe["steps"], 60);
  EXPECT_NEAR(recipe["final_val_auc"].get<double>(), r.final.auc, 1e-12);
  EXPECT_NO_THROW(engine::VitEncoder::load(r.model_path));
  EXPECT_TRUE(std::filesystem::exists(d.file("enc.ckpt")));
  EXPECT_NE(read_text(d.file("enc.history.csv")).find("\n60,"), std::string::npos);
}

TEST(EncoderTrainer, ResumeIsBitIdentical) {
  TempDir d;
  const PlaceFrames data = overhead_frames(4, 2, 24, 32);
  auto recipe = tiny_recipe();
  recipe.steps = 12;
  recipe.val_every = 6;
  EncoderTrainJob straight{.vit = tiny_vit(), .train = recipe, .data = &data, .out = d.file("a/enc.safetensors")};
  const auto a = run_encoder_training(straight);
  EncoderTrainJob first = straight;
  first.out = d.file("b/enc.safetensors");
  first.stop_after = 5;
  const auto part = run_encoder_training(first);
  EXPECT_EQ(part.steps, 5);
  EXPECT_TRUE(part.model_path.empty());
  EncoderTrainJob rest = first;
  rest.stop_after = 0;
  rest.resume = part.checkpoint_path;
  const auto b = run_encoder_training(rest);
  EXPECT_EQ(b.steps, 12);
  const auto wa = engine::read_vit_weights(engine::SafetensorsFile::open(a.model_path)).second;
  const auto wb = engine::read_vit_weights(engine::SafetensorsFile::open(b.model_path)).second;
  EXPECT_EQ(wa.blocks[1].fc2_w, wb.blocks[1].fc2_w);
  EXPECT_EQ(wa.patch_w, wb.patch_w);
  EXPECT_EQ(read_text(d.file("a/enc.history.csv")), read_text(d.file("b/enc.history.csv")));
  // another architecture cannot resume it
  EncoderTrainJob other = rest;
  other.vit.depth = 1;
  RELNWM_EXPECT_THROW_MESSAGE(run_encoder_training(other), Error, "was trained with encoder config");
}

TEST(EncoderTrainer, BadInputsAreRefusedWithTheirCause) {
  PlaceFrames data = overhead_frames(2, 1, 8, 32);
  EncoderTrainJob job{.vit = tiny_vit(), .train = tiny_recipe(), .data = &data, .out = "/nonexistent/x.safetensors"};
  job.train.image_size = 64;
  RELNWM_EXPECT_THROW_MESSAGE(run_encoder_training(job), Error, "the recipe's image_size is 64");
  job.train = tiny_recipe();
  job.train.distill_weight = 1;
  RELNWM_EXPECT_THROW_MESSAGE(run_encoder_training(job), Error, "needs teacher states");
  job.train = tiny_recipe();
  job.train.positive_radius_m = 1e-4;
  RELNWM_EXPECT_THROW_MESSAGE(run_encoder_training(job), Error, "no training frame has another view");
  job.train = tiny_recipe();
  data.frames[3].x = NAN;
  RELNWM_EXPECT_THROW_MESSAGE(run_encoder_training(job), Error, "non-finite pose");
  EncoderTrainConfig c;
  c.temperature = 0;
  RELNWM_EXPECT_THROW_MESSAGE(c.validate(), Error, "temperature");
}

TEST(EncoderTrainer, DistillationPullsTheStudentTowardsTheTeacher) {
  TempDir d;
  PlaceFrames data = overhead_frames(4, 1, 24, 32);
  // teacher: a fixed random projection of the pixels per cell, 4 x 4 cells of width 8
  data.teacher_tokens = 16;
  data.teacher_dim = 8;
  data.teacher_id = "synthetic";
  torch::manual_seed(9);
  const auto proj = torch::randn({3 * 8 * 8, 8});
  for (std::size_t i = 0; i < data.count(); ++i) {
    auto img = torch::from_blob(data.pixels.data() + i * 3 * 32 * 32, {3, 32, 32}, torch::kUInt8).to(torch::kFloat32) / 255;
    auto cells = img.reshape({3, 4, 8, 4, 8}).permute({1, 3, 0, 2, 4}).reshape({16, 3 * 64}).mm(proj);  // [16, 8]
    for (float v : values(cells)) data.teacher.push_back(engine::f32_to_f16(v));
  }
  EncoderTrainJob job{.vit = tiny_vit(), .train = tiny_recipe(), .data = &data, .out = d.file("s.safetensors")};
  job.train.place_weight = 0;
  job.train.distill_weight = 1;
  job.train.steps = 40;
  job.train.val_every = 40;
  const auto r = run_encoder_training(job);
  EXPECT_LT(r.history.back().distill_loss, 0.7 * r.history[1].distill_loss);
  EXPECT_EQ(config::parse(engine::SafetensorsFile::open(r.model_path).metadata().at("relnwm.encoder_training"), "r")["teacher"],
            "synthetic");
}

// the demo encoder's shipped architecture and recipe load with no unknown key, validate and fit
TEST(EncoderTrainer, TheShippedDemoConfigsLoadAndFit) {
  const std::string dir = std::string(RELNWM_SOURCE_DIR) + "/config/demo/";
  engine::VitConfig v;
  ASSERT_NO_THROW(v = config::from_json<engine::VitConfig>(config::load_file(dir + "encoder.json"), ""));
  EXPECT_NO_THROW(v.validate());
  EncoderTrainConfig t;
  ASSERT_NO_THROW(t = config::from_json<EncoderTrainConfig>(config::load_file(dir + "encoder-train.json"), ""));
  EXPECT_NO_THROW(t.validate());
  EXPECT_EQ(t.image_size % v.patch_size, 0);
  EXPECT_EQ((t.image_size / v.patch_size) % t.pool, 0);
  EXPECT_EQ((t.image_size / v.patch_size) / t.pool, 7) << "the world model's 7 x 7 states";
}

TEST(EncoderTrainCli, ReadsAGnmDatasetAndWritesEncoderCsvAndPng) {
  TempDir d;
  const std::string data = d.file("ds");
  robot::GnmDatasetWriter w(data, {.name = "overhead", .metric_waypoint_spacing = 0.25});
  std::vector<std::string> names;
  for (const auto& walk : walks(4, 2, 16)) {
    const Overhead field(walk.group);
    std::vector<robot::RgbImage> frames;
    for (const auto& p : walk.poses) {
      const auto planar = field.view(p.x, p.y, p.yaw, 48);
      robot::RgbImage img{48, 48, std::vector<float>(3 * 48 * 48)};
      for (int k = 0; k < 48 * 48; ++k)
        for (int c = 0; c < 3; ++c) img.data[3 * k + c] = planar[c * 48 * 48 + k];
      frames.push_back(std::move(img));
    }
    w.add_trajectory(walk.traj, frames, walk.poses);
    names.push_back(walk.traj);
  }
  w.write_splits({{"train", names}});
  std::ofstream(d.file("vit.json")) << config::to_json(tiny_vit()).dump();
  std::ofstream(d.file("recipe.json")) << R"({"batch": 6, "image_size": 32, "warmup_steps": 2, "val_every": 5,
    "val_fraction": 0.25, "threads": 1, "log_every": 5})";
  const std::string out = d.file("run/enc.safetensors");
  const std::string base = std::string(RELNWM_BINARY) + " encoder train --data " + data + " --config " + d.file("vit.json") +
                           " --train-config " + d.file("recipe.json") + " --frame-groups prefix:_t";
  const std::string cmd = base + " --out " + out + " --steps 10 > " + d.file("stdout.txt") + " 2> " + d.file("stderr.txt");
  ASSERT_EQ(std::system(cmd.c_str()), 0) << read_text(d.file("stderr.txt"));
  const std::string text = read_text(d.file("stdout.txt"));
  EXPECT_NE(text.find("trained 10/10 steps on 96 frames of 3 frame groups (32 validation frames of 1 groups)"), std::string::npos)
      << text;
  EXPECT_NO_THROW(engine::VitEncoder::load(out));
  EXPECT_NE(read_text(d.file("run/enc.history.csv")).find("\n10,"), std::string::npos);
  EXPECT_EQ(read_text(d.file("run/enc.history.png")).substr(1, 3), "PNG");
  EXPECT_NE(read_text(d.file("stderr.txt")).find("event=encoder_train_validation"), std::string::npos);
  // each trajectory its own frame: 8 groups, 2 held out
  const std::string per_traj = base + " --frame-groups trajectory --out " + d.file("t/enc.safetensors") + " --steps 2 > " +
                               d.file("t.txt") + " 2>&1";
  ASSERT_EQ(std::system(per_traj.c_str()), 0) << read_text(d.file("t.txt"));
  EXPECT_NE(read_text(d.file("t.txt")).find("of 6 frame groups (32 validation frames of 2 groups)"), std::string::npos)
      << read_text(d.file("t.txt"));
  // usage errors say what is wrong
  const std::string bad = base + " --frame-groups world --out " + d.file("x.safetensors") + " 2> " + d.file("bad.txt");
  EXPECT_EQ(WEXITSTATUS(std::system(bad.c_str())), 2);
  EXPECT_NE(read_text(d.file("bad.txt")).find("--frame-groups: trajectory or prefix:SEP"), std::string::npos);
}

}  // namespace
}  // namespace relnwm::train
