// An independent libtorch implementation of the DINOv3 ViT forward pass and the HF preprocessing,
// written from ../shared/spec/dinov3-vits16.md in the style of the HF model (DINOv3ViTModel:
// separate q/k/v projections under their HF names, torch ops throughout). It shares nothing with
// the Eigen engine but the safetensors reader, so the parity tests compare two implementations,
// and `relnwm bench encoder` times libtorch through relnwm-torch-reference.
//
//   auto weights = load_hf_weights("w.safetensors");          // HF tensor names (spec §8.2)
//   TorchDinov3 model(weights, torch_config(engine_config));
//   auto out = model.forward(pixel_values);                   // [B,3,H,W] normalised float32
//   out.cls  // [B,D]     out.registers  // [B,R,D]     out.patches  // [B,P,D]
#pragma once

#include <torch/torch.h>

#include <map>
#include <string>
#include <vector>

#include "engine/vit_encoder.hpp"

namespace relnwm::testref {

/// Architecture hyper-parameters of the reference. The defaults are DINOv3 ViT-S/16.
struct TorchVitConfig {
  int patch_size = 16;
  int embed_dim = 384;
  int depth = 12;
  int num_heads = 6;
  int ffn_dim = 1536;
  int num_registers = 4;
  double eps = 1e-5;
  double rope_base = 100;
  /// false: fp32 periods 100^(k/16) (HF); true: those rounded to bfloat16 (the original .pth).
  bool bf16_periods = false;
};

/// The same architecture as an engine config (including its choice of RoPE periods).
TorchVitConfig torch_config(const engine::VitConfig& config);

/// The float tensors of a safetensors file under their stored names, as fp32 CPU tensors of their
/// stored shapes. Throws relnwm::Error when the file cannot be read.
std::map<std::string, torch::Tensor> load_hf_weights(const std::string& safetensors_path);

/// The architecture of an HF-layout weights file: sizes from the tensor shapes, num_heads, eps,
/// rope_base and rope_periods from the `relnwm.vit_config` metadata when present (else ViT-S/16's).
TorchVitConfig infer_torch_config(const std::string& safetensors_path);

/// DINOv3ViTModel in eval mode: patch conv, [CLS, registers, patches], pre-LN blocks with
/// LayerScale and axial RoPE, final LayerNorm on all tokens.
class TorchDinov3 {
 public:
  /// Takes HF-named tensors (spec §8.2); throws relnwm::Error naming a missing or misshapen tensor.
  /// An `attention.k_proj.bias` is used when present (HF key_bias=True; DINOv3 files have none).
  TorchDinov3(std::map<std::string, torch::Tensor> hf_weights, TorchVitConfig config);

  struct Output {
    torch::Tensor cls;        // [B,D]
    torch::Tensor registers;  // [B,R,D]
    torch::Tensor patches;    // [B,P,D], patch p = row*Wp + col
  };

  /// pixel_values: [B,3,H,W] float32, H and W multiples of the patch size.
  Output forward(const torch::Tensor& pixel_values) const;

  /// The RoPE (sin, cos), each [Hp*Wp, head_dim], for a grid of hp x wp patches.
  std::pair<torch::Tensor, torch::Tensor> rope_sin_cos(int64_t hp, int64_t wp) const;
  /// The period table in use (head_dim / 4 values).
  torch::Tensor periods() const;

  const TorchVitConfig& config() const { return config_; }

 private:
  struct Layer {
    torch::Tensor norm1_w, norm1_b;  // layer.{i}.norm1
    torch::Tensor q_w, q_b;          // layer.{i}.attention.q_proj
    torch::Tensor k_w, k_b;          // layer.{i}.attention.k_proj (no bias in DINOv3: k_b undefined)
    torch::Tensor v_w, v_b;          // layer.{i}.attention.v_proj
    torch::Tensor o_w, o_b;          // layer.{i}.attention.o_proj
    torch::Tensor ls1;               // layer.{i}.layer_scale1.lambda1
    torch::Tensor norm2_w, norm2_b;  // layer.{i}.norm2
    torch::Tensor up_w, up_b;        // layer.{i}.mlp.up_proj
    torch::Tensor down_w, down_b;    // layer.{i}.mlp.down_proj
    torch::Tensor ls2;               // layer.{i}.layer_scale2.lambda1
  };
  torch::Tensor attention(const Layer& l, const torch::Tensor& x, const torch::Tensor& sin,
                          const torch::Tensor& cos) const;

  TorchVitConfig config_;
  torch::Tensor cls_token_;        // embeddings.cls_token [1,1,D]
  torch::Tensor register_tokens_;  // embeddings.register_tokens [1,R,D]
  torch::Tensor patch_w_, patch_b_;  // embeddings.patch_embeddings [D,3,p,p], [D]
  std::vector<Layer> layers_;
  torch::Tensor norm_w_, norm_b_;  // norm
  torch::Tensor inv_freq_;         // [head_dim/4] = 1 / periods
};

/// Sets libtorch's intra-op threads to n and, when its BLAS is OpenBLAS, OpenBLAS's threads too:
/// OpenBLAS keeps a pool of its own that otherwise takes every core whatever at::set_num_threads
/// says (so "1 thread" would not be one) and fights OpenMP's spinning workers for the cores.
void set_torch_threads(int n);

/// The HF processor on a float image: rgb_hwc01 [H,W,3] in [0,1] -> interpolate(bilinear,
/// align_corners=false, antialias=true) to (out_h, out_w) -> ImageNet normalisation -> [3,out_h,out_w].
torch::Tensor torch_preprocess(const torch::Tensor& rgb_hwc01, int out_h, int out_w);

/// interpolate(bilinear, align_corners=false, antialias=true) of a planar [C,H,W] image.
torch::Tensor torch_resize_antialias(const torch::Tensor& chw, int out_h, int out_w);

}  // namespace relnwm::testref
