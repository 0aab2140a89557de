// The ReL-NWM transition model ŝ_{t+1} = p(S_t, a_t) (../shared/spec/world-model.md §3): its
// configuration, its weights file (§6), a deterministic random init, and a plain single-candidate
// forward pass that is the reference for the batched, cached rollout of §5.
//
//   auto [cfg, w] = read_world_model(SafetensorsFile::open("wm.safetensors"));
//   check_compatible(cfg, encoder.config());
//   WorldModel model(cfg, std::move(w));
//   auto next = model.predict_naive(history, {x, y, theta});   // [T,M,Ds] -> [M,Ds]
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "engine/core/config.hpp"

namespace relnwm::engine {

class SafetensorsFile;
struct VitConfig;
struct PlannerConfig;

/// How the action enters the tokens (§3 step 5): FiLM, or the "passive concatenation" baseline.
enum class ActionFusion { film, concat };
constexpr std::array<std::pair<ActionFusion, std::string_view>, 2> enum_table(ActionFusion) {
  return {{{ActionFusion::film, "film"}, {ActionFusion::concat, "concat"}}};
}

/// How the newest frame reads the history (§3 step 8): cross-attention, or the CNN baseline. Both
/// are residual to the newest frame's rows q of S_tf: u = q + MHA(LN_q(q), S_tf), or
/// u = q + conv2(GELU(conv1(grid))) with grid = the [√M, √M] map whose T·D channels are the frames'
/// S_tf rows, frame τ (oldest first) in channels [τ·D, (τ+1)·D); 3×3 kernels, zero padding 1.
enum class HistoryBlock { cross_attention, cnn };
constexpr std::array<std::pair<HistoryBlock, std::string_view>, 2> enum_table(HistoryBlock) {
  return {{{HistoryBlock::cross_attention, "cross_attention"}, {HistoryBlock::cnn, "cnn"}}};
}

/// Every hyper-parameter of §3 plus the metadata a model file carries (§6). Defaults are the spec's
/// starting points; tests use much smaller values.
struct WorldModelConfig {
  int history = 4;       // T
  int grid = 14;         // encoder patch grid side at 224² (DINOv3 ViT-S/16: 14)
  int state_pool = 2;    // average-pool factor of the grid; M = (grid / state_pool)²
  int state_dim = 384;   // Ds
  int dim = 128;         // D; the defaults of D, depth and heads: docs/design/world-model.md §Size
  int tokens = 8;        // K
  int depth = 2;
  int heads = 4;
  int mlp_ratio = 4;
  int frequencies = 16;  // F
  int action_dim = 192;  // Dz, three equal parts (x, y, θ)
  int tl_hidden = 64;    // hidden width of the TokenLearner and TokenFuser MLPs
  ActionFusion action_fusion = ActionFusion::film;
  HistoryBlock history_block = HistoryBlock::cross_attention;
  float layer_norm_eps = 1e-5f;
  double metric_waypoint_spacing = 1.0;
  double frame_rate_hz = 4.0;
  std::string encoder_id = "dinov3_vits16";

  int state_side() const { return grid / state_pool; }
  int state_tokens() const { return state_side() * state_side(); }  // M
  int sequence() const { return history * state_tokens(); }         // L = T·M
  int head_dim() const { return dim / heads; }
  int hidden() const { return mlp_ratio * dim; }
  int action_part() const { return action_dim / 3; }

  template <class V>
  void visit(V& v) {
    v("history", history, "context frames T, oldest first");
    v("grid", grid, "encoder patch grid side at 224x224 (14 for ViT-S/16)");
    v("state_pool", state_pool, "average-pool factor of the patch grid (1 or 2); M = (grid/state_pool)^2");
    v("state_dim", state_dim, "state channels Ds (the encoder's embed_dim)");
    v("dim", dim, "model width D");
    v("tokens", tokens, "TokenLearner tokens K");
    v("depth", depth, "transformer blocks on the K tokens");
    v("heads", heads, "attention heads (token transformer and cross-attention)");
    v("mlp_ratio", mlp_ratio, "MLP hidden width / D");
    v("frequencies", frequencies, "sinusoid frequencies F per action scalar (1..100, geometric)");
    v("action_dim", action_dim, "action embedding width Dz (3 equal parts)");
    v("tl_hidden", tl_hidden, "hidden width of the TokenLearner and TokenFuser MLPs");
    v("action_fusion", action_fusion, "film | concat (ablation)");
    v("history_block", history_block, "cross_attention | cnn (ablation)");
    v("layer_norm_eps", layer_norm_eps, "LayerNorm epsilon");
    v("metric_waypoint_spacing", metric_waypoint_spacing,
      "metres per dataset unit of x, y actions; 1 when unknown (dataset units are metres)");
    v("frame_rate_hz", frame_rate_hz, "frames per second of the training data (one step = one frame)");
    v("encoder_id", encoder_id, "identifier of the frozen encoder the states come from");
  }
  /// Throws relnwm::Error naming the first invalid field.
  void validate() const;
};

/// The weights, row-major fp32. Linear weights are [out, in] as in PyTorch; each member's comment
/// is its tensor name. Tensors of the variant not selected by the config stay empty.
struct WorldModelWeights {
  struct Linear {
    std::vector<float> weight, bias;
  };
  struct Norm {
    std::vector<float> weight, bias;
  };
  struct Mlp {  // Linear -> activation -> Linear, PyTorch Sequential indices 0 and 2
    Linear fc0, fc2;
  };
  struct Block {
    Norm ln1;        // blocks.{i}.ln1
    Linear qkv;      // blocks.{i}.attn.qkv [3D, D], rows Q | K | V
    Linear proj;     // blocks.{i}.attn.proj [D, D]
    Norm ln2;        // blocks.{i}.ln2
    Mlp mlp;         // blocks.{i}.mlp.0 [rD, D], .2 [D, rD]
  };
  Linear input_proj;           // input_proj [D, Ds]
  std::vector<float> pos_time;   // pos_time [T, D]
  std::vector<float> pos_space;  // pos_space [M, D]
  Norm ln_pos;                 // ln_pos
  std::array<Mlp, 3> action;   // action_encoder.mlp_x / mlp_y / mlp_theta: .0 [Dz/3, 2F], .2 [Dz/3, Dz/3]
  Norm tl_ln;                  // tokenlearner.ln
  Mlp tl_mlp;                  // tokenlearner.mlp.0 [H, D], .2 [K, H]
  Linear film;                 // film [2D, Dz], rows γ | β          (action_fusion = film)
  Linear concat;               // concat [D, D + Dz]                 (action_fusion = concat)
  std::vector<Block> blocks;   // blocks.{i}
  Norm tf_ln;                  // tokenfuser.ln_tf
  Mlp tf_mlp;                  // tokenfuser.mlp.0 [H, D], .2 [K, H]
  Norm mix_ln1;                // tokenfuser.ln_mix1
  Linear mix;                  // tokenfuser.mix [K, K], bias [K]
  Norm mix_ln2;                // tokenfuser.ln_mix2
  Norm ln_q;                   // cross_attn.ln_q                    (history_block = cross_attention)
  Linear q_proj, k_proj, v_proj, o_proj;  // cross_attn.{q,k,v,o}_proj [D, D]
  Linear conv1;                // cnn.conv1 [D, T·D, 3, 3]           (history_block = cnn)
  Linear conv2;                // cnn.conv2 [D, D, 3, 3]
  Norm head_ln;                // head.ln
  Mlp head_mlp;                // head.mlp.0 [rD, D], .2 [D, rD]
  Linear head_out;             // head.out [Ds, D]
};

/// One tensor of a model file.
struct WorldModelTensor {
  std::string name;
  std::vector<std::int64_t> shape;
};

/// Every tensor a model file of `config` holds, in a fixed order (the one table that init, read,
/// write and the size check all use).
std::vector<WorldModelTensor> world_model_manifest(const WorldModelConfig& config);

/// Deterministic random weights (one engine::Rng stream per tensor name, the same numbers on every
/// platform). With `zero_init_as_spec` the tensors §3 zero-initialises (film, tokenfuser.mix,
/// head.out) are zero, so the model predicts "no change"; without it they are random too, so that
/// tests exercise every path.
WorldModelWeights init_world_model_weights(const WorldModelConfig& config, std::uint64_t seed,
                                           bool zero_init_as_spec = true);

/// Checks every tensor size against `config`; throws relnwm::Error naming the first that differs.
void check_world_model_weights(const WorldModelConfig& config, const WorldModelWeights& weights);

constexpr const char* kWorldModelFormat = "relnwm-world-model/1";

/// Writes a model file: F32 tensors, metadata `relnwm.format`, `relnwm.config` (JSON) plus
/// `extra_metadata` (the training recipe, say, under keys of the caller's choosing).
void write_world_model(const std::string& path, const WorldModelConfig& config, const WorldModelWeights& weights,
                       const std::map<std::string, std::string>& extra_metadata = {});

/// Reads a model file. Refuses a wrong or missing format tag, a config with unknown keys or invalid
/// fields, missing, misshapen, unexpected or non-finite tensors, each named.
std::pair<WorldModelConfig, WorldModelWeights> read_world_model(const SafetensorsFile& file);

/// Refuses a model that cannot consume this encoder's states at `image_size`²: state_dim must be the
/// encoder's embed_dim and grid its patch grid side. The message names the differing field.
void check_compatible(const WorldModelConfig& model, const VitConfig& encoder, int image_size = 224);

/// The encoder input side whose patch grid is the model's: model.grid × encoder.patch_size (224 for
/// ViT-S/16 with grid 14; 112 for a patch-8 encoder). `requested` > 0 is checked against it instead.
int image_size_for(const WorldModelConfig& model, const VitConfig& encoder, int requested = 0);

/// `planner` in the model's units and time step: metric_waypoint_spacing from the model file and
/// step_seconds = 1 / frame_rate_hz, since one action step is one frame of the model's training
/// data. Every planner that rolls this model out takes its config through here (the config
/// files' values of the two are overridden).
PlannerConfig fit_to_model(PlannerConfig planner, const WorldModelConfig& model);

/// The action encoding's F frequencies ω_i = exp(i/(F-1)·ln 100), 1 … 100 geometric (§3 step 3),
/// computed in double and rounded to float once.
std::vector<float> action_frequencies(int frequencies);

/// ε(v) = [sin(ω_0 v) … sin(ω_{F-1} v), cos(ω_0 v) … cos(ω_{F-1} v)] (2F values), in float.
std::vector<float> action_encoding(std::span<const float> omegas, float v);

/// The transition model. Immutable; may be shared by threads.
class WorldModel {
 public:
  WorldModel(WorldModelConfig config, WorldModelWeights weights);
  /// Reads, validates and builds a model from a file.
  static WorldModel load(const std::string& path);

  const WorldModelConfig& config() const { return config_; }
  const WorldModelWeights& weights() const { return weights_; }
  /// The action encoding's frequencies (action_frequencies(F)).
  const std::vector<float>& omegas() const { return omegas_; }

  /// One step: history [T, M, Ds] oldest first, action (x, y, θ) normalised (x, y in dataset units,
  /// θ in radians); returns ŝ_{t+1} [M, Ds]. The plain reference computation: allocates freely.
  std::vector<float> predict_naive(std::span<const float> history, std::array<float, 3> action) const;

  /// H autoregressive steps from `history` [T, M, Ds] with `actions` [H, 3]: each prediction enters
  /// the window as its newest frame. Returns the H predicted states [H, M, Ds].
  std::vector<float> rollout_naive(std::span<const float> history, std::span<const float> actions) const;

  /// Intermediate results of one step (§3 numbering), row-major, for tests and the batched rollout.
  struct Trace {
    std::vector<float> s_pos;  // [L, D]    step 2
    std::vector<float> z;      // [Dz]      step 3
    std::vector<float> a;      // [L, K]    step 4, softmax over L per token
    std::vector<float> s_tl;   // [K, D]    step 4
    std::vector<float> s_fused;  // [K, D]  step 5
    std::vector<float> s_at;   // [K, D]    step 6
    std::vector<float> s_tf;   // [L, D]    step 7
    std::vector<float> u;      // [M, D]    step 8
    std::vector<float> next;   // [M, Ds]   step 9
  };
  Trace trace_naive(std::span<const float> history, std::array<float, 3> action) const;

 private:
  WorldModelConfig config_;
  WorldModelWeights weights_;
  std::vector<float> omegas_;
};

}  // namespace relnwm::engine
