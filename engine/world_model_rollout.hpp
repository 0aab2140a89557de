// Batched, cached rollouts of the world model (../shared/spec/world-model.md §5): the hot path of
// the CEM planner. Everything that depends only on the observed frames is computed once per plan
// (observe()); a predicted frame's products once per candidate; candidates run in chunks, one
// chunk per thread, so that the products are large and the threads never wait for each other.
//
//   WorldModelRollout r(model, {.max_candidates = 120, .horizon = 8, .threads = 2});
//   r.observe(history);                                    // [T, M, Ds], once per plan
//   r.rollout(actions, 120, 8, goal, energies);            // [B, H, 3] -> energies [B, H]
//   r.final_state(b)                                       // ŝ after the last step [M, Ds]
//
// A frame's rows depend on its window position τ through P_time inside LN_pos, and a predicted
// frame takes a new τ at every step. LayerNorm is affine once its row statistics are known, so
// every product of S_pos that is followed by something linear (K and V of the cross-attention, the
// first layers of the TokenLearner and TokenFuser MLPs) splits into a per-frame product of the
// centred projection, a per-(τ, token) table of the centred positions, and per-row scalars:
//   S_pos·Wᵀ = σ⁻¹·((X − X̄)·(W·diag g)ᵀ + (P − P̄)·(W·diag g)ᵀ) + W·b
// so a frame's matrix products run once, and each new τ costs O(M·D) (docs/design/world-model.md).
// Cross-attention keys and values use S_tf·W = S_pos·W + B·(Y·W): only the K-token part is per
// candidate. The next frame's projection follows from the head's output h without forming the
// state: X_{k+1} = X_k + h·(W_in·W_out)ᵀ + W_in·b_out (a D×D product instead of D×Ds twice). Equal to WorldModel::rollout_naive up to rounding (world_model_rollout_test).
#pragma once

#include <memory>
#include <span>
#include <vector>

#include "engine/gemm.hpp"
#include "engine/world_model.hpp"

namespace relnwm::engine {

struct RolloutOptions {
  int max_candidates = 120;
  int horizon = 8;
  int chunk = 4;  // candidates per pass: 4·M rows keep a pass's activations in L2 (measured: 2–24, best 4)
  int threads = 1;
  Precision precision = Precision::fp32;  // of the Linear layers' products (PackedLinear); bf16 / fp16 need their CPUs
};

class WorldModelRollout {
 public:
  /// Packs the model's Linear layers and sizes every buffer; rollouts then allocate nothing.
  /// `model` must outlive this object.
  WorldModelRollout(const WorldModel& model, const RolloutOptions& options);
  ~WorldModelRollout();

  /// Caches the observed history [T, M, Ds] (oldest first) for the following rollouts.
  void observe(std::span<const float> history);

  /// Rolls out `candidates` action sequences [B, H, 3] (normalised) from the observed history.
  /// With a goal [M, Ds] (else empty), writes energies[b·H + k] = 1 − mean_m cos(ŝ_{k+1}[m], g[m])
  /// for every step k, or with `every_step = false` for the last step only (the planner's `last`
  /// energy; the states in between are then never formed, which saves the output head's product
  /// per step). `energies` may be empty. Throws relnwm::Error on sizes beyond the options or a
  /// missing observe().
  void rollout(std::span<const float> actions, int candidates, int horizon, std::span<const float> goal,
               std::span<float> energies, bool every_step = true);

  /// The last predicted state of candidate b after the last rollout() [M, Ds].
  std::span<const float> final_state(int b) const;

 private:
  struct Workspace;  // one thread's buffers for a chunk of candidates
  struct Frame {     // one frame's τ-independent rows, n·M of each
    float *xc, *u;   // centred projection X − X̄ [rows, D]; its folded products [rows, U]
  };
  struct Entry {     // one frame's rows at one window position τ
    float *spos, *inv_sigma, *tl, *bm;  // S_pos [rows, D], LN_pos 1/σ [rows], logits [rows, K], B [rows, K]
  };
  void project(Workspace& ws, const float* state, int rows, const Frame& f) const;
  void make_entries(Workspace& ws, const Frame& f, int rows, int tau, const Entry& e) const;
  void step(Workspace& ws, int k, int bc, std::span<const float> actions, int horizon, int b0, bool every_step) const;
  Frame obs_frame(int j) const;
  Entry obs_entry(int j, int tau) const;

  const WorldModel& model_;
  RolloutOptions opt_;
  struct Mlp {
    PackedLinear fc0, fc2;
  };
  struct Block {
    PackedLinear qkv, proj;
    Mlp mlp;
  };
  PackedLinear in_proj_, film_, concat_, q_proj_, k_nobias_, v_nobias_, o_proj_, head_out_;  // head_out_: no bias
  PackedLinear x_next_;              // centring · W_in · W_out [D, D], bias centring · W_in · b_out
  Mlp act_[3], head_;
  PackedLinear tl_fc2_, tf_fc2_;
  std::vector<Block> blocks_;
  std::vector<PackedLinear> conv1_, conv2_;  // one per 3×3 tap, [D, Cin] each, no bias
  // the LN_pos factorisation: folded first layers [U, D] (TokenLearner | TokenFuser | K | V), their
  // products with the centred positions [T·M, U], and the constant terms
  int u_cols_ = 0;
  PackedLinear u_proj_;
  AlignedFloats pos_c_, pos_u_;  // centred P_time[τ] + P_space[m] [T·M, D]; its products [T·M, U]
  std::vector<float> tl_b_, tl_g_, tl_c_, tf_b_, tf_g_, tf_c_, k_c_, v_c_;

  std::vector<std::unique_ptr<Workspace>> ws_;  // one per thread
  bool observed_ = false;
  AlignedFloats obs_, obs_last_;  // observed frames: Frame and Entry rows; the newest state [M, Ds]
  AlignedFloats final_;  // final states [B, M, Ds]
  std::vector<double> goal_norm_;  // |g| per token
};

}  // namespace relnwm::engine
