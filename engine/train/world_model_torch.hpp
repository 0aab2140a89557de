// The trainer's world model: the libtorch twin of engine::WorldModel (../shared/spec/world-model.md
// §3), built from the same engine::WorldModelConfig, with parameters registered under exactly the
// tensor names and shapes of engine::world_model_manifest, so one model file loads into both sides.
// Batched over B candidates; gradients flow through the autoregressive rollout (§4).
//
//   torch::manual_seed(seed);
//   relnwm::train::WorldModelTorch model(cfg);            // spec init: film, mix, head.out zero
//   auto pred = model.rollout(history, actions);         // [B,T,M,Ds], [B,H,3] -> [B,H,M,Ds]
//   export_world_model(model, "wm.safetensors", cfg, {{"relnwm.training", recipe_json}});
//
// Include only from train code and tests: this header pulls in libtorch.
#pragma once

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#include <torch/torch.h>
#pragma GCC diagnostic pop

#include <map>
#include <memory>
#include <string>

#include "engine/world_model.hpp"

namespace relnwm::train {

/// Module pieces, named as the tensor paths below them (action_encoder.mlp_x.0.weight, ...).
struct ActionEncoderTorch : torch::nn::Module {
  ActionEncoderTorch(int frequencies, int part);
  torch::nn::Sequential mlp_x{nullptr}, mlp_y{nullptr}, mlp_theta{nullptr};  // Linear(2F→P), SiLU, Linear(P→P)
};

struct TokenLearnerTorch : torch::nn::Module {
  TokenLearnerTorch(const engine::WorldModelConfig& c);
  torch::nn::LayerNorm ln{nullptr};
  torch::nn::Sequential mlp{nullptr};  // Linear(D→H), GELU, Linear(H→K)
};

struct SelfAttentionTorch : torch::nn::Module {
  SelfAttentionTorch(int dim);
  torch::nn::Linear qkv{nullptr}, proj{nullptr};  // qkv rows Q | K | V
};

struct BlockTorch : torch::nn::Module {
  BlockTorch(const engine::WorldModelConfig& c);
  torch::nn::LayerNorm ln1{nullptr}, ln2{nullptr};
  std::shared_ptr<SelfAttentionTorch> attn;
  torch::nn::Sequential mlp{nullptr};  // Linear(D→rD), GELU, Linear(rD→D)
};

struct TokenFuserTorch : torch::nn::Module {
  TokenFuserTorch(const engine::WorldModelConfig& c);
  torch::nn::LayerNorm ln_tf{nullptr}, ln_mix1{nullptr}, ln_mix2{nullptr};
  torch::nn::Sequential mlp{nullptr};  // Linear(D→H), GELU, Linear(H→K)
  torch::nn::Linear mix{nullptr};      // over the token axis, K → K
};

struct CrossAttentionTorch : torch::nn::Module {
  CrossAttentionTorch(const engine::WorldModelConfig& c);
  torch::nn::LayerNorm ln_q{nullptr};
  torch::nn::Linear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr}, o_proj{nullptr};
};

struct CnnBlockTorch : torch::nn::Module {
  CnnBlockTorch(const engine::WorldModelConfig& c);
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};  // 3×3, padding 1: T·D → D → D
};

struct HeadTorch : torch::nn::Module {
  HeadTorch(const engine::WorldModelConfig& c);
  torch::nn::LayerNorm ln{nullptr};
  torch::nn::Sequential mlp{nullptr};  // Linear(D→rD), GELU, Linear(rD→D)
  torch::nn::Linear out{nullptr};      // D → Ds
};

/// The transition model ŝ_{t+1} = p(S_t, a_t). Construction validates the config, registers the
/// selected variant's parameters, initialises them for training (PyTorch defaults; pos_time and
/// pos_space normal(0, 0.02); film, tokenfuser.mix and head.out zero, as §3 says; draw from the
/// torch generator, so seed it with torch::manual_seed), and checks the parameter set against
/// engine::world_model_manifest. Parameters are fp32 on the CPU until the caller moves them.
class WorldModelTorch : public torch::nn::Module {
 public:
  explicit WorldModelTorch(engine::WorldModelConfig config);
  WorldModelTorch(const WorldModelTorch&) = delete;
  WorldModelTorch& operator=(const WorldModelTorch&) = delete;

  const engine::WorldModelConfig& config() const { return config_; }

  /// One step for B candidates: history [B, T, M, Ds] oldest first, action [B, 3] normalised
  /// (x, y in dataset units, θ in radians) → ŝ_{t+1} [B, M, Ds].
  torch::Tensor forward(const torch::Tensor& history, const torch::Tensor& action);

  /// H autoregressive steps: history [B, T, M, Ds], actions [B, H, 3] → [B, H, M, Ds]; each
  /// prediction enters the window as its newest frame (with its gradient).
  torch::Tensor rollout(const torch::Tensor& history, const torch::Tensor& actions);

  torch::nn::Linear input_proj{nullptr};
  torch::Tensor pos_time, pos_space;  // [T, D], [M, D]
  torch::nn::LayerNorm ln_pos{nullptr};
  std::shared_ptr<ActionEncoderTorch> action_encoder;
  std::shared_ptr<TokenLearnerTorch> tokenlearner;
  torch::nn::Linear film{nullptr};    // Dz → 2D, rows γ | β   (action_fusion = film)
  torch::nn::Linear concat{nullptr};  // D + Dz → D             (action_fusion = concat)
  torch::nn::ModuleList blocks{nullptr};
  std::shared_ptr<TokenFuserTorch> tokenfuser;
  std::shared_ptr<CrossAttentionTorch> cross_attn;  // history_block = cross_attention
  std::shared_ptr<CnnBlockTorch> cnn;               // history_block = cnn
  std::shared_ptr<HeadTorch> head;

 private:
  void check_input(const torch::Tensor& history, const torch::Tensor& action, const char* what) const;

  engine::WorldModelConfig config_;
  torch::Tensor omegas_;  // [F], engine::action_frequencies
};

/// Throws relnwm::Error listing every difference (missing, unexpected, misshapen) between the
/// module's named_parameters() and engine::world_model_manifest(config). This is the check that
/// keeps the trainer and the engine from drifting apart.
void check_against_manifest(const torch::nn::Module& module, const engine::WorldModelConfig& config);

/// Copies engine weights into the module (no gradient recorded). Throws relnwm::Error if the
/// weights do not fit the module's config.
void load_from_engine(WorldModelTorch& model, const engine::WorldModelWeights& weights);

/// Reads a model file with engine::read_world_model and builds the torch model from it.
std::shared_ptr<WorldModelTorch> load_world_model_torch(const std::string& path);

/// The module's parameters as engine weights (copied to fp32 on the CPU).
engine::WorldModelWeights to_engine_weights(const WorldModelTorch& model);

/// Writes a model file the engine reads (engine::write_world_model). `config` must describe the
/// module's architecture (its recipe fields may differ, e.g. metric_waypoint_spacing).
void export_world_model(const WorldModelTorch& model, const std::string& path, const engine::WorldModelConfig& config,
                        const std::map<std::string, std::string>& extra_metadata = {});

}  // namespace relnwm::train
