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

/// The arithmetic of PackedLinear's products; everything else stays fp32.
///  - fp32;
///  - bf16: bfloat16 inputs and weights, products exact and accumulated in fp32 (AVX512-BF16's
///    vdpbf16ps: x86 native builds on CPUs that have it);
///  - fp16: IEEE half inputs and weights, FMLA in half precision over blocks of 32 k, each block's
///    sums flushed into fp32 (Armv8.2-A FP16 arithmetic: aarch64 CPUs that have it, as the Jetson
///    Orin's Cortex-A78AE; chosen at run time). Inputs beyond ±65504 overflow: opt-in only.
enum class Precision { fp32, bf16, fp16 };
constexpr std::array<std::pair<Precision, std::string_view>, 3> enum_table(Precision) {
  return {{{Precision::fp32, "fp32"}, {Precision::bf16, "bf16"}, {Precision::fp16, "fp16"}}};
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
  /// `bias` is empty or has n values. `precision` (see Precision) other than fp32 rounds the
  /// weights and the inputs (bf16: relative error ~3e-3 per product, twice the FMA rate; fp16:
  /// ~1e-3, twice the lanes); throws relnwm::Error where this build or CPU has no such kernel.
  PackedLinear(std::span<const float> weight, std::span<const float> bias, int n, int k,
               Precision precision = Precision::fp32);
  /// Whether this build, on this CPU, has the kernel of `precision` (fp32: always).
  static bool supported(Precision precision);
  /// Why supported(precision) is false, for an error message ("" when it is true).
  static const char* unsupported_reason(Precision precision);
  /// The fp32 micro-kernel this build runs: "avx512", "avx2", "neon", or "eigen" (no micro-kernel:
  /// the weight stays row-major and products go through gemm_nt).
  static const char* kernel();
  Precision precision() const { return precision_; }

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
  void forward_fp16(int m, const float* x, int ldx, float* y, int ldy, std::span<GemmScratch> scratch,
                    bool accumulate) const;
  int n_ = 0, k_ = 0;
  Precision precision_ = Precision::fp32;
  std::vector<std::uint16_t, Eigen::aligned_allocator<std::uint16_t>> wb_;  // bf16 or fp16 panels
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
