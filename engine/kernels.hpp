// The per-token kernels of a ViT block: LayerNorm, exact-erf GELU, softmax and axial RoPE.
// Row-major, fp32, no allocation; callers split rows between threads.
#pragma once

#include <span>
#include <vector>

#include "engine/gemm.hpp"

namespace relnwm::engine {

/// y = (x - mean) / sqrt(var + eps) * w + b over each row of `dim` values (biased variance);
/// w and b both null: no affine (it was folded into the next layer).
void layer_norm(int rows, int dim, const float* x, int ldx, const float* w, const float* b, float eps, float* y,
                int ldy);

/// x = 0.5·x·(1 + erf(x/√2)) in place (the exact GELU of nn.GELU()).
void gelu_erf(float* x, int n);

/// Each row x = softmax(x) in place (max-subtracted, fp32).
void softmax_rows(int rows, int cols, float* x, int ldx);

/// RoPE periods (head_dim / 4 values): base^(2k / (head_dim/2)), optionally rounded to bfloat16.
std::vector<float> rope_periods(int head_dim, float base, bool bf16);

/// sin/cos tables [grid_h·grid_w, head_dim] for patch p = i·grid_w + j at (cy_i, cx_j),
/// cy_i = 2(i + 0.5)/grid_h - 1: angles 2π·cy/periods for dims [0, hd/4), 2π·cx/periods for
/// [hd/4, hd/2), repeated for [hd/2, hd).
void rope_tables(int grid_h, int grid_w, std::span<const float> periods, int head_dim, float* sin, float* cos);

/// In place on `rows` head vectors v (stride ld): v' = v·cos + rotate_half(v)·sin, with the
/// table row r used for vector r.
void rope_apply(int rows, int head_dim, float* v, int ld, const float* sin, const float* cos);

/// One head of softmax attention of nq queries on nk keys: out[nq, hd] = softmax(q·kᵀ·scale)·v,
/// rows of q, k, v with strides ldq, ldk, ldv. `scores` holds nq·nk floats.
void attention(int nq, int nk, int hd, const float* q, int ldq, const float* k, int ldk, const float* v, int ldv,
               float scale, float* out, int ldo, float* scores, GemmScratch& scratch);

/// Floats of scratch attention_fused() needs for nq queries on nk keys of hd values.
std::size_t attention_fused_scratch(int nq, int nk, int hd);

/// The same as attention() for the small heads of the world model (hd of a few SIMD vectors, tens
/// to hundreds of keys): scores, softmax and the weighted sum in one pass over register tiles,
/// without GEMM calls whose setup would cost more than the arithmetic. `scratch` holds
/// attention_fused_scratch(nq, nk, hd) floats.
void attention_fused(int nq, int nk, int hd, const float* q, int ldq, const float* k, int ldk, const float* v,
                     int ldv, float scale, float* out, int ldo, float* scratch);

/// One head of self-attention: out[n, hd] = softmax(q·kᵀ·scale)·v, where q, k and v are n rows of
/// hd values with stride ld. `scores` holds n·n floats.
void attention_head(int n, int hd, const float* q, const float* k, const float* v, int ld, float scale, float* out,
                    int ldo, float* scores, GemmScratch& scratch);

}  // namespace relnwm::engine
