#include "engine/gemm.hpp"

#include <omp.h>

#include <algorithm>

#include "engine/core/error.hpp"

// Eigen's blocked GEMM (Goto's algorithm with the packed kernels of the target ISA), driven
// directly so that we own the packing buffers: Eigen's product expressions allocate them per call.
namespace relnwm::engine {

namespace ei = Eigen::internal;
using Index = Eigen::Index;

struct GemmAccess {
  // level3_blocking whose buffers and block sizes we set.
  class Blocking : public ei::level3_blocking<float, float> {
   public:
    Blocking(float* a, float* b, Index mc, Index nc, Index kc) {
      m_blockA = a;
      m_blockB = b;
      m_mc = mc;
      m_nc = nc;
      m_kc = kc;
    }
  };

  // Block sizes for a column-major product rows x cols x depth, clamped to the buffers.
  static Blocking blocking(GemmScratch& s, Index rows, Index cols, Index depth) {
    Index kc = depth, mc = rows, nc = cols;
    ei::computeProductBlockingSizes<float, float, 1, Index>(kc, mc, nc, 1);
    const Index cap_a = static_cast<Index>(s.block_a_.size());
    const Index cap_b = static_cast<Index>(s.block_b_.size());
    RELNWM_DEMAND(cap_a > 0 && cap_b > 0);  // reserve() was never called
    // a shape larger than reserved runs with smaller blocks: slower, never out of bounds
    kc = std::min({kc, cap_a, cap_b});
    mc = std::min(mc, cap_a / kc);
    nc = std::min(nc, cap_b / kc);
    return Blocking(s.block_a_.data(), s.block_b_.data(), mc, nc, kc);
  }
};

void GemmScratch::reserve(int m, int n, int k) {
  // Products are computed as column-major Cᵀ[n,m] = B'[n,k] · Aᵀ[k,m].
  Index kc = k, mc = n, nc = m;
  ei::computeProductBlockingSizes<float, float, 1, Index>(kc, mc, nc, 1);
  const auto a = static_cast<std::size_t>(kc * mc), b = static_cast<std::size_t>(kc * nc);
  if (block_a_.size() < a) block_a_.resize(a);
  if (block_b_.size() < b) block_b_.resize(b);
}

namespace {

void scale_or_clear(int m, int n, float* c, int ldc, float beta) {
  if (beta == 1.0f) return;
  RELNWM_DEMAND(beta == 0.0f);
  for (int i = 0; i < m; ++i) std::fill_n(c + static_cast<std::ptrdiff_t>(i) * ldc, n, 0.0f);
}

}  // namespace

void gemm_nt(int m, int n, int k, const float* a, int lda, const float* b, int ldb, float* c, int ldc,
             GemmScratch& scratch, float alpha, float beta) {
  scale_or_clear(m, n, c, ldc, beta);
  if (m == 0 || n == 0 || k == 0) return;
  auto blk = GemmAccess::blocking(scratch, n, m, k);
  // Cᵀ (col-major n x m) = B (row-major n x k) · Aᵀ (col-major k x m)
  ei::general_matrix_matrix_product<Index, float, Eigen::RowMajor, false, float, Eigen::ColMajor, false,
                                    Eigen::ColMajor, 1>::run(n, m, k, b, ldb, a, lda, c, 1, ldc, alpha, blk);
}

void gemm_nn(int m, int n, int k, const float* a, int lda, const float* b, int ldb, float* c, int ldc,
             GemmScratch& scratch, float alpha, float beta) {
  scale_or_clear(m, n, c, ldc, beta);
  if (m == 0 || n == 0 || k == 0) return;
  auto blk = GemmAccess::blocking(scratch, n, m, k);
  // Cᵀ (col-major n x m) = Bᵀ (col-major n x k) · Aᵀ (col-major k x m)
  ei::general_matrix_matrix_product<Index, float, Eigen::ColMajor, false, float, Eigen::ColMajor, false,
                                    Eigen::ColMajor, 1>::run(n, m, k, b, ldb, a, lda, c, 1, ldc, alpha, blk);
}

namespace {

// Output features per thread, a multiple of the kernel's row block so no thread gets a ragged edge.
int chunk_of(int n, int threads) {
  constexpr int kAlign = 48;
  const int per = (n + threads - 1) / threads;
  return std::min(n, (per + kAlign - 1) / kAlign * kAlign);
}

}  // namespace

void linear_reserve(int m, int n, int k, std::span<GemmScratch> scratch) {
  const int chunk = chunk_of(n, static_cast<int>(scratch.size()));
  const int last = n - (n - 1) / chunk * chunk;
  for (auto& s : scratch) {
    s.reserve(m, chunk, k);
    s.reserve(m, last, k);
  }
}

void linear(int m, int n, int k, const float* x, int ldx, const float* w, const float* bias, float* y, int ldy,
            std::span<GemmScratch> scratch) {
  const int threads = static_cast<int>(scratch.size());
  RELNWM_DEMAND(threads >= 1);
  const int chunk = chunk_of(n, threads);
  const int n_chunks = (n + chunk - 1) / chunk;
  auto run = [&](int t) {
    const int n0 = t * chunk, nn = std::min(n, n0 + chunk) - n0;
    if (nn <= 0) return;
    for (int i = 0; i < m; ++i) {
      float* row = y + static_cast<std::ptrdiff_t>(i) * ldy + n0;
      if (bias)
        std::copy_n(bias + n0, nn, row);
      else
        std::fill_n(row, nn, 0.0f);
    }
    gemm_nt(m, nn, k, x, ldx, w + static_cast<std::ptrdiff_t>(n0) * k, k, y + n0, ldy, scratch[t], 1.0f, 1.0f);
  };
  if (n_chunks == 1) {
    run(0);
    return;
  }
#pragma omp parallel for num_threads(std::min(threads, n_chunks)) schedule(static, 1)
  for (int t = 0; t < n_chunks; ++t) run(t);
}

}  // namespace relnwm::engine
