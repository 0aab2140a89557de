// The DINOv3 ViT-S/16 image encoder (../shared/spec/dinov3-vits16.md), exact in fp32 on Eigen.
//
//   auto enc = VitEncoder::load("dinov3-vits16.safetensors");   // HF or original .pth names
//   VitWorkspace ws(enc, {.max_batch = 1, .max_height = 224, .max_width = 224, .threads = 2});
//   enc.forward(pixels, 1, 224, 224, ws);   // pixels: [B,3,H,W] normalised (see preprocess.hpp)
//   ws.patches(0)                            // [P,384] row-major, patch p = row*Wp + col
//
// The encoder is immutable after loading and may be shared by threads; each thread owns a
// VitWorkspace, sized once, and forward() allocates nothing.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "engine/core/config.hpp"
#include "engine/gemm.hpp"
#include "engine/safetensors.hpp"

namespace relnwm::engine {

/// Which RoPE period table to use (spec §5): `exact` = fp32 100^(k/16), what the HF model
/// computes (the default); `bf16` = those values rounded to bfloat16, what the original .pth stores.
enum class RopePeriods { exact, bf16 };
constexpr std::array<std::pair<RopePeriods, std::string_view>, 2> enum_table(RopePeriods) {
  return {{{RopePeriods::exact, "exact"}, {RopePeriods::bf16, "bf16"}}};
}

/// Architecture hyper-parameters. The defaults are DINOv3 ViT-S/16; smaller values exist for tests.
struct VitConfig {
  int patch_size = 16;
  int embed_dim = 384;
  int depth = 12;
  int num_heads = 6;
  int ffn_dim = 1536;
  int num_registers = 4;
  float layer_norm_eps = 1e-5f;
  float rope_base = 100.0f;
  RopePeriods rope_periods = RopePeriods::exact;

  int head_dim() const { return embed_dim / num_heads; }
  int num_prefix() const { return 1 + num_registers; }

  template <class V>
  void visit(V& v) {
    v("patch_size", patch_size, "pixels per patch side");
    v("embed_dim", embed_dim, "token width");
    v("depth", depth, "number of transformer blocks");
    v("num_heads", num_heads, "attention heads");
    v("ffn_dim", ffn_dim, "MLP hidden width");
    v("num_registers", num_registers, "register (storage) tokens");
    v("layer_norm_eps", layer_norm_eps, "LayerNorm epsilon");
    v("rope_base", rope_base, "RoPE period base");
    v("rope_periods", rope_periods, "RoPE period table: exact (HF) | bf16 (original .pth)");
  }
  void validate() const;
  bool same_architecture(const VitConfig& o) const;
};

/// The weights, row-major fp32, in the engine's own layout (Linear weights [out, in]).
struct VitWeights {
  struct Block {
    std::vector<float> norm1_w, norm1_b;  // blocks.{i}.norm1 (D)
    std::vector<float> qkv_w;             // blocks.{i}.attn.qkv.weight (3D x D), rows Q|K|V
    std::vector<float> qkv_b;             // blocks.{i}.attn.qkv.bias ⊙ bias_mask (3D)
    std::vector<float> proj_w, proj_b;    // blocks.{i}.attn.proj (D x D), (D)
    std::vector<float> ls1;               // blocks.{i}.ls1.gamma (D)
    std::vector<float> norm2_w, norm2_b;  // blocks.{i}.norm2 (D)
    std::vector<float> fc1_w, fc1_b;      // blocks.{i}.mlp.fc1 (F x D), (F)
    std::vector<float> fc2_w, fc2_b;      // blocks.{i}.mlp.fc2 (D x F), (D)
    std::vector<float> ls2;               // blocks.{i}.ls2.gamma (D)
  };
  std::vector<float> patch_w;    // patch_embed.proj.weight (D x 3·p·p), inner index c·p² + ky·p + kx
  std::vector<float> patch_b;    // patch_embed.proj.bias (D)
  std::vector<float> cls;        // cls_token (D)
  std::vector<float> registers;  // storage_tokens (R x D)
  std::vector<Block> blocks;
  std::vector<float> norm_w, norm_b;  // final norm (D)
};

/// Tensor naming of a weights file: the HF port (`layer.{i}.attention.q_proj.weight`, …, §8.2)
/// or the original checkpoint's state_dict names (`blocks.{i}.attn.qkv.weight`, …, §8.1).
enum class WeightsLayout { hf, pth };
constexpr std::array<std::pair<WeightsLayout, std::string_view>, 2> enum_table(WeightsLayout) {
  return {{{WeightsLayout::hf, "hf"}, {WeightsLayout::pth, "pth"}}};
}

/// Reads weights from an open file in either layout (detected from the names). The architecture
/// comes from the file's `relnwm.vit_config` metadata when present, else ViT-S/16 is assumed; any
/// missing tensor or wrong shape is an error listing what was expected.
std::pair<VitConfig, VitWeights> read_vit_weights(const SafetensorsFile& file);
WeightsLayout detect_layout(const SafetensorsFile& file);

/// Deterministic random weights from a portable generator: the same numbers on every platform and
/// compiler. Not a trained model: every tensor (biases, K bias, layer scales) is non-trivial so
/// that tests exercise every path. Activations stay in the range of a trained ViT.
VitWeights init_vit_weights(const VitConfig& config, std::uint64_t seed);

/// Checks every tensor size against `config`; throws relnwm::Error naming the first that differs.
void check_vit_weights(const VitConfig& config, const VitWeights& weights);

/// Writes weights in `layout` with the config in `relnwm.vit_config` metadata, every tensor stored
/// as `storage` (F32, F16 or BF16; the reader converts to fp32). The HF layout has no K bias, so
/// writing it requires the K part of every qkv_b to be zero.
void write_vit_weights(const std::string& path, const VitConfig& config, const VitWeights& weights,
                       WeightsLayout layout, const std::map<std::string, std::string>& extra_metadata = {},
                       DType storage = DType::F32);

struct VitWorkspaceOptions {
  int max_batch = 1;
  int max_height = 224;
  int max_width = 224;
  int threads = 1;
};

class VitEncoder;

/// Per-caller scratch memory and outputs, sized once for the largest batch and image.
class VitWorkspace {
 public:
  VitWorkspace(const VitEncoder& encoder, const VitWorkspaceOptions& options);

  /// Outputs of the last forward(), after the final LayerNorm. Row-major.
  std::span<const float> cls(int b) const;        // [D]
  std::span<const float> registers(int b) const;  // [R, D]
  std::span<const float> patches(int b) const;    // [P, D]
  /// All tokens of image b: [1 + R + P, D] (CLS, registers, patches).
  std::span<const float> tokens(int b) const;
  int batch() const { return batch_; }
  int grid_h() const { return grid_h_; }
  int grid_w() const { return grid_w_; }
  int num_tokens() const { return n_tok_; }
  const VitWorkspaceOptions& options() const { return options_; }

 private:
  friend class VitEncoder;
  VitWorkspaceOptions options_;
  int dim_ = 0;
  int n_prefix_ = 0;
  int batch_ = 0, grid_h_ = 0, grid_w_ = 0, n_tok_ = 0;
  // activations, rows = batch · tokens
  AlignedFloats x_, xn_, qkv_, attn_, mlp_, cols_;
  AlignedFloats scores_;  // per thread [n_tok, n_tok]
  AlignedFloats rope_sin_, rope_cos_;
  int rope_h_ = -1, rope_w_ = -1;
  std::vector<GemmScratch> gemm_;  // per thread
};

class VitEncoder {
 public:
  /// `precision` is that of the blocks' Linear layers (qkv, proj, fc1, fc2; the patch embedding,
  /// attention and norms stay fp32); throws relnwm::Error where this build or CPU has no such
  /// kernel (PackedLinear::supported).
  VitEncoder(VitConfig config, VitWeights weights, Precision precision = Precision::fp32);
  /// Loads a safetensors file (HF or .pth layout). `rope_periods` overrides the file's choice.
  static VitEncoder load(const std::string& path, std::optional<RopePeriods> rope_periods = {},
                         Precision precision = Precision::fp32);

  const VitConfig& config() const { return config_; }
  Precision precision() const { return precision_; }
  /// The RoPE period table in use (head_dim / 4 values).
  const std::vector<float>& periods() const { return periods_; }

  /// Encodes `batch` normalised images [B,3,H,W] (H, W multiples of the patch size, within the
  /// workspace's maxima). Allocates nothing. Results in the workspace.
  void forward(std::span<const float> pixels, int batch, int height, int width, VitWorkspace& ws) const;

  /// FLOPs of one forward pass on an H x W image (multiply-add = 2).
  double flops(int height, int width) const;

 private:
  void block(int i, VitWorkspace& ws, int rows) const;
  VitConfig config_;
  VitWeights weights_;  // the Linear weights are moved into the packed layers below
  struct Linears {
    PackedLinear qkv, proj, fc1, fc2;
  };
  PackedLinear patch_;
  std::vector<Linears> linears_;
  std::vector<float> periods_;
  Precision precision_ = Precision::fp32;
};

/// Average-pools a patch grid [grid_h·grid_w, dim] over pool x pool cells -> [(grid_h/pool)·(grid_w/pool), dim]
/// (the world model's state_pool). The grid must divide by pool.
void pool_patch_grid(std::span<const float> patches, int grid_h, int grid_w, int dim, int pool, std::span<float> out);

}  // namespace relnwm::engine
