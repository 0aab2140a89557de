// The encoder trainer's ViT: a trainable libtorch DINOv3 ViT of any engine::VitConfig (patch
// embedding, [CLS, registers, patches], pre-LN blocks with LayerScale and axial RoPE, final
// LayerNorm), with parameters under the HF port's tensor names (spec §8.2), so an exported file is
// read by engine::VitEncoder through the same loader as the official weights. There is no K bias
// (DINOv3 has none: the HF layout cannot hold one).
//
//   torch::manual_seed(seed);
//   relnwm::train::VitTorch vit(cfg);                   // fresh init (trunc-normal 0.02, LayerScale 0.1)
//   auto patches = vit.forward(pixels);                  // [B,3,H,W] normalised -> [B,P,D]
//   export_vit(vit, "encoder.safetensors", engine::DType::F16, {{"relnwm.encoder_id", "..."}});
//
// Include only from train code and tests: this header pulls in libtorch.
#pragma once

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#include <torch/torch.h>
#pragma GCC diagnostic pop

#include <map>
#include <string>

#include "engine/safetensors.hpp"
#include "engine/vit_encoder.hpp"

namespace relnwm::train {

class VitTorch : public torch::nn::Module {
 public:
  /// Validates the config, registers every parameter under its HF name and initialises them from
  /// the torch generator (seed it with torch::manual_seed).
  explicit VitTorch(engine::VitConfig config);
  VitTorch(const VitTorch&) = delete;
  VitTorch& operator=(const VitTorch&) = delete;

  const engine::VitConfig& config() const { return config_; }

  /// The patch tokens after the final LayerNorm: pixels [B,3,H,W] (H, W multiples of the patch
  /// size) -> [B, (H/p)(W/p), D], patch p = row·Wp + col, as engine::VitWorkspace::patches.
  torch::Tensor forward(const torch::Tensor& pixels);

  /// Copies engine weights in (no gradient recorded); throws relnwm::Error if they do not fit or
  /// hold a K bias.
  void load_engine_weights(const engine::VitWeights& weights);
  /// The parameters as engine weights (fp32, CPU; K bias zero).
  engine::VitWeights to_engine_weights() const;

 private:
  engine::VitConfig config_;
  torch::Tensor inv_freq_;  // [head_dim/4] = 1 / engine::rope_periods
  // (sin, cos) of the last grid, [P, head_dim] each
  int rope_h_ = -1, rope_w_ = -1;
  torch::Tensor rope_sin_, rope_cos_;
};

/// Writes the encoder in the HF layout with `storage` (F32, F16 or BF16) and the config in the
/// `relnwm.vit_config` metadata (engine::write_vit_weights).
void export_vit(const VitTorch& vit, const std::string& path, engine::DType storage,
                const std::map<std::string, std::string>& extra_metadata = {});

}  // namespace relnwm::train
