// One optimizer step of the trainer (engine/train/trainer.cpp), on its own so that tests can drive
// it with a batch of their own: one with a non-finite value, say, which no optimizer step may see.
//
// Include only from train code and tests: this header pulls in libtorch.
#pragma once

#include "engine/train/trainer.hpp"
#include "engine/train/world_model_torch.hpp"

namespace relnwm::train {

/// The N-step rollout of `history` [B, T, M, Ds] under `actions` [B, N, 3], the loss
/// (1/N)Σ_k (L_cos + λ L_mse) against `future` [B, N, M, Ds], backward, clipping (cfg.clip) and one
/// step of `opt`; returns the loss. A non-finite loss throws relnwm::Error naming `step` (the
/// 1-based global step) before backward: the weights, their gradients and `opt`'s state are then
/// as before the call.
double train_step(WorldModelTorch& model, torch::optim::AdamW& opt, const torch::Tensor& history,
                  const torch::Tensor& actions, const torch::Tensor& future, const TrainConfig& cfg, int step);

}  // namespace relnwm::train
