// Single-precision matrix products on Eigen's packed kernels (AVX-512, AVX2/FMA or NEON, whatever
// the build targets) with caller-owned packing buffers, so that a forward pass allocates nothing.
// All matrices are row-major with explicit leading dimensions (elements between rows).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>
#include <utility>
#include <vector>

namespace relnwm::engine {

/// The arithmetic of the matrix products: fp32, or bfloat16 inputs and weights with fp32
/// accumulation (PackedLinear's bf16 kernel; AVX512-BF16 only). Everything else stays fp32.
enum class Precision { fp32, bf16 };
constexpr std::array<std::pair<Precision, std::string_view>, 2> enum_table(Precision) {
  return {{{Precision::fp32, "fp32"}, {Precision::bf16, "bf16"}}};
}

/// Float storage aligned for the widest SIMD loads of the build. Activations live in these so that
/// Eigen's vectorised reductions (LayerNorm means, softmax sums) take the same path, and give the
/// same bits, whatever address malloc returned.
using AlignedFloats = std::vector<float, Eigen::aligned_allocator<float>>;

/// Packing buffers for one thread. Grown by gemm_reserve(), never inside a product.
class GemmScratch {
 public:
  /// Makes the buffers large enough for products of up to m x n x k (call for every shape a
  /// workspace will see).
  void reserve(int m, int n, int k);
  std::size_t bytes() const { return (block_a_.size() + block_b_.size()) * sizeof(float); }

 private:
  friend struct GemmAccess;
  friend class PackedLinear;
  // Eigen's packing routines use aligned stores.
  AlignedFloats block_a_, block_b_;
};

/// C[m,n] = beta·C + A[m,k] · B[n,k]ᵀ  (B holds rows of length k: a Linear weight [out, in]).
/// beta is 0 or 1.
void gemm_nt(int m, int n, int k, const float* a, int lda, const float* b, int ldb, float* c, int ldc,
             GemmScratch& scratch, float alpha = 1.0f, float beta = 0.0f);

/// C[m,n] = beta·C + alpha · A[m,k] · B[k,n].
void gemm_nn(int m, int n, int k, const float* a, int lda, const float* b, int ldb, float* c, int ldc,
             GemmScratch& scratch, float alpha = 1.0f, float beta = 0.0f);

/// A Linear layer whose weight [n, k] is packed once, at load, into the panels the micro-kernel
/// streams (AVX-512: 32 features x k, AVX2: 16 x k; other ISAs keep the row-major weight and use
/// gemm_nt). Immutable; forward() allocates nothing once `scratch` was reserved.
class PackedLinear {
 public:
  PackedLinear() = default;
  /// `bias` is empty or has n values. With `bf16` the products round the weights and the inputs to
  /// bfloat16 and accumulate in fp32 (AVX512-BF16 dot products: twice the FMA rate; relative error
  /// ~3e-3 per product instead of ~1e-7); throws relnwm::Error where the build has no such kernel.
  PackedLinear(std::span<const float> weight, std::span<const float> bias, int n, int k, bool bf16 = false);
  /// Whether this build has the bf16 kernel (a native build on an AVX512-BF16 CPU).
  static bool bf16_supported();
  /// The fp32 micro-kernel this build runs: "avx512", "avx2", "neon", or "eigen" (no micro-kernel:
  /// the weight stays row-major and products go through gemm_nt).
  static const char* kernel();
  bool bf16() const { return bf16_; }

  int n() const { return n_; }
  int k() const { return k_; }
  /// The weight back in row-major [n, k] (for saving and tests).
  std::vector<float> unpack() const;

  /// Makes `scratch` (one per thread) large enough for forward() with up to m rows.
  static void reserve(int m, int n, int k, std::span<GemmScratch> scratch);
  /// Y[m, n] = X[m, k] · Wᵀ + bias, or with `accumulate` Y += X · Wᵀ + bias (a residual added in the
  /// epilogue); output features are split between scratch.size() threads.
  void forward(int m, const float* x, int ldx, float* y, int ldy, std::span<GemmScratch> scratch,
               bool accumulate = false) const;

 private:
  void run_bf16_block(int m, int m0, int mc, int k0, int kc, const float* x, int ldx, float* y, int ldy, int p0, int p1,
                      bool accumulate, float* scratch) const;
  int n_ = 0, k_ = 0;
  bool bf16_ = false;
  std::vector<std::uint16_t, Eigen::aligned_allocator<std::uint16_t>> wb_;  // bf16 panels
  AlignedFloats w_;  // packed panels, or row-major [n, k] without a micro-kernel
  std::vector<float> bias_;
  std::vector<float> bias_panels_;  // the bias padded with zeros to whole panels (micro-kernel)
};

/// Reserves `scratch` (one per thread) for linear(m, n, k, ..., scratch).
void linear_reserve(int m, int n, int k, std::span<GemmScratch> scratch);

/// A Linear layer over `threads = scratch.size()` threads: Y[m,n] = X[m,k] · W[n,k]ᵀ + bias[n]
/// (bias may be null). The output features are split between threads.
void linear(int m, int n, int k, const float* x, int ldx, const float* w, const float* bias, float* y, int ldy,
            std::span<GemmScratch> scratch);

}  // namespace relnwm::engine
