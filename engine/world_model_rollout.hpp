// Batched, cached rollouts of the world model (../shared/spec/world-model.md §5): the hot path of
// the CEM planner. Everything that depends only on the observed frames is computed once per plan
// (observe()); a predicted frame's input projection once per candidate; the products run over
// candidates in chunks so that they are large.
//
//   WorldModelRollout r(model, {.max_candidates = 120, .horizon = 8, .threads = 2});
//   r.observe(history);                                    // [T, M, Ds], once per plan
//   r.rollout(actions, 120, 8, goal, energies);            // [B, H, 3] -> energies [B, H]
//   r.final_state(b)                                       // ŝ after the last step [M, Ds]
//
// A frame's rows depend on its window position τ (P_time), so each observed frame is cached at
// every τ it will take during the horizon; a predicted frame keeps its projection X = ŝ·W_inᵀ and
// derives its τ-dependent rows (S_pos, TokenLearner logits, fuser weights, S_pos·W_k, S_pos·W_v)
// at each step. Cross-attention keys and values use S_tf·W = S_pos·W + B·(Y·W): only the K-token
// part is per candidate. Equal to WorldModel::rollout_naive up to rounding (world_model_rollout_test).
#pragma once

#include <span>
#include <vector>

#include "engine/gemm.hpp"
#include "engine/world_model.hpp"

namespace relnwm::engine {

struct RolloutOptions {
  int max_candidates = 120;
  int horizon = 8;
  int chunk = 24;  // candidates per batched pass: bounds the buffers, keeps the products large
  int threads = 1;
};

class WorldModelRollout {
 public:
  /// Packs the model's Linear layers and sizes every buffer; rollouts then allocate nothing.
  /// `model` must outlive this object.
  WorldModelRollout(const WorldModel& model, const RolloutOptions& options);

  /// Caches the observed history [T, M, Ds] (oldest first) for the following rollouts.
  void observe(std::span<const float> history);

  /// Rolls out `candidates` action sequences [B, H, 3] (normalised) from the observed history.
  /// With a goal [M, Ds] (else empty), writes energies[b·H + k] = 1 − mean_m cos(ŝ_{k+1}[m], g[m]);
  /// `energies` may be empty. Throws relnwm::Error on sizes beyond the options or a missing observe().
  void rollout(std::span<const float> actions, int candidates, int horizon, std::span<const float> goal,
               std::span<float> energies);

  /// The last predicted state of candidate b after the last rollout() [M, Ds].
  std::span<const float> final_state(int b) const;

 private:
  struct Entry {  // the τ-dependent rows of n frames: n·M rows each
    float *spos, *tl, *bm, *sk, *sv;
  };
  void make_entries(const float* x, int n, int tau, const Entry& e);
  void step(int k, int bc, std::span<const float> actions, int horizon, int b0);
  Entry obs_entry(int j, int tau) const;
  Entry pred_entry(int tau) const;

  const WorldModel& model_;
  RolloutOptions opt_;
  struct Mlp {
    PackedLinear fc0, fc2;
  };
  struct Block {
    PackedLinear qkv, proj;
    Mlp mlp;
  };
  PackedLinear in_proj_, film_, concat_, q_proj_, k_proj_, v_proj_, k_nobias_, v_nobias_, o_proj_, head_out_;
  Mlp act_[3], tl_, tf_, head_;
  std::vector<Block> blocks_;
  std::vector<PackedLinear> conv1_, conv2_;  // one per 3×3 tap, [D, Cin] each, no bias

  // Runs fn(b, thread) for every candidate of a chunk, split between the threads.
  template <class Fn>
  void for_candidates(int bc, Fn&& fn);

  std::vector<GemmScratch> scratch_;  // per thread, for the packed layers
  std::vector<GemmScratch> small_;    // per thread, for the per-candidate products
  bool observed_ = false;
  // observed frames: X [T][M, D] and an Entry per (frame j, position τ <= j)
  AlignedFloats obs_x_, obs_, obs_last_;  // obs_last_: the newest observed state [M, Ds]
  // predicted frames of the current chunk: X ring [T][bc·M, D], one Entry per window position
  AlignedFloats pred_x_, pred_;
  AlignedFloats state_, final_;          // newest state [bc·M, Ds]; final states [B, M, Ds]
  AlignedFloats rows_a_, rows_b_, rows_c_, rows_d_, rows_h_;  // [bc·M, *] work rows
  AlignedFloats tok_, tok_n_, tok_qkv_, tok_att_, tok_h_, tok_y_, tok_yk_, tok_yv_;  // [bc·K, *]
  AlignedFloats z_, enc_, act_h_, film_out_, cat_;
  AlignedFloats at_, kv_k_, kv_v_, scores_;  // per thread
  AlignedFloats grid_, shifted_;
};

}  // namespace relnwm::engine
