#include "engine/vit_encoder.hpp"

#include <omp.h>

#include <Eigen/Core>
#include <algorithm>
#include <cmath>

#include "engine/kernels.hpp"
#include "engine/safetensors.hpp"

namespace relnwm::engine {

namespace {

using Idx = std::ptrdiff_t;

void check_size(const std::vector<float>& v, std::size_t expected, const char* what) {
  if (v.size() != expected)
    throw Error(std::string("VitEncoder: ") + what + " has " + std::to_string(v.size()) + " values, expected " +
                std::to_string(expected));
}

// Runs body(begin, end, thread) over [0, n) split evenly between `threads` threads.
template <class F>
void parallel_rows(int n, int threads, F&& body) {
  if (threads <= 1 || n < threads) {
    body(0, n, 0);
    return;
  }
#pragma omp parallel num_threads(threads)
  {
    const int t = omp_get_thread_num(), nt = omp_get_num_threads();
    const int begin = static_cast<int>(static_cast<long>(n) * t / nt);
    const int end = static_cast<int>(static_cast<long>(n) * (t + 1) / nt);
    body(begin, end, t);
  }
}

}  // namespace

// ---- config -----------------------------------------------------------------------------------

void VitConfig::validate() const {
  auto positive = [](int v, const char* name) {
    if (v < 1) throw Error(std::string(name) + ": must be >= 1, got " + std::to_string(v));
  };
  positive(patch_size, "patch_size");
  positive(embed_dim, "embed_dim");
  positive(depth, "depth");
  positive(num_heads, "num_heads");
  positive(ffn_dim, "ffn_dim");
  if (num_registers < 0) throw Error("num_registers: must be >= 0");
  if (embed_dim % num_heads != 0)
    throw Error("embed_dim: " + std::to_string(embed_dim) + " is not a multiple of num_heads " +
                std::to_string(num_heads));
  if (head_dim() % 4 != 0) throw Error("embed_dim / num_heads: the head width must be a multiple of 4 (axial RoPE)");
  if (!(layer_norm_eps > 0)) throw Error("layer_norm_eps: must be > 0");
  if (!(rope_base > 1)) throw Error("rope_base: must be > 1");
}

bool VitConfig::same_architecture(const VitConfig& o) const {
  return patch_size == o.patch_size && embed_dim == o.embed_dim && depth == o.depth && num_heads == o.num_heads &&
         ffn_dim == o.ffn_dim && num_registers == o.num_registers;
}

// ---- workspace --------------------------------------------------------------------------------

VitWorkspace::VitWorkspace(const VitEncoder& encoder, const VitWorkspaceOptions& options) : options_(options) {
  const VitConfig& c = encoder.config();
  const int p = c.patch_size;
  if (options.max_batch < 1) throw Error("VitWorkspace: max_batch must be >= 1");
  if (options.threads < 1) throw Error("VitWorkspace: threads must be >= 1");
  if (options.max_height < p || options.max_width < p || options.max_height % p || options.max_width % p)
    throw Error("VitWorkspace: max image size " + std::to_string(options.max_height) + "x" +
                std::to_string(options.max_width) + " is not a positive multiple of the patch size " +
                std::to_string(p));
  dim_ = c.embed_dim;
  n_prefix_ = c.num_prefix();
  const int max_patches = (options.max_height / p) * (options.max_width / p);
  const int max_tok = n_prefix_ + max_patches;
  const Idx rows = static_cast<Idx>(options.max_batch) * max_tok;
  const int hd = c.head_dim();
  x_.assign(rows * dim_, 0.0f);
  xn_.assign(rows * dim_, 0.0f);
  qkv_.assign(rows * 3 * dim_, 0.0f);
  attn_.assign(rows * dim_, 0.0f);
  mlp_.assign(rows * c.ffn_dim, 0.0f);
  cols_.assign(static_cast<Idx>(max_patches) * 3 * p * p, 0.0f);
  scores_.assign(static_cast<Idx>(options.threads) * max_tok * max_tok, 0.0f);
  rope_sin_.assign(static_cast<Idx>(max_patches) * hd, 0.0f);
  rope_cos_.assign(static_cast<Idx>(max_patches) * hd, 0.0f);
  gemm_.resize(options.threads);
  // every product shape forward() can run, at every batch size up to the maximum
  for (int b = 1; b <= options.max_batch; ++b) {
    const int m = b * max_tok;
    PackedLinear::reserve(m, 3 * dim_, dim_, gemm_);
    PackedLinear::reserve(m, dim_, dim_, gemm_);
    PackedLinear::reserve(m, c.ffn_dim, dim_, gemm_);
    PackedLinear::reserve(m, dim_, c.ffn_dim, gemm_);
  }
  PackedLinear::reserve(max_patches, dim_, 3 * p * p, gemm_);
  for (auto& g : gemm_) {
    g.reserve(max_tok, max_tok, hd);
    g.reserve(max_tok, hd, max_tok);
  }
}

std::span<const float> VitWorkspace::tokens(int b) const {
  RELNWM_DEMAND(b >= 0 && b < batch_);
  return {xn_.data() + static_cast<Idx>(b) * n_tok_ * dim_, static_cast<std::size_t>(n_tok_) * dim_};
}
std::span<const float> VitWorkspace::cls(int b) const { return tokens(b).subspan(0, dim_); }
std::span<const float> VitWorkspace::registers(int b) const {
  return tokens(b).subspan(dim_, static_cast<std::size_t>(n_prefix_ - 1) * dim_);
}
std::span<const float> VitWorkspace::patches(int b) const {
  return tokens(b).subspan(static_cast<std::size_t>(n_prefix_) * dim_);
}

// ---- encoder ----------------------------------------------------------------------------------

void check_vit_weights(const VitConfig& config, const VitWeights& weights) {
  config.validate();
  const std::size_t d = config.embed_dim, f = config.ffn_dim, p = config.patch_size;
  check_size(weights.patch_w, d * 3 * p * p, "patch_w");
  check_size(weights.patch_b, d, "patch_b");
  check_size(weights.cls, d, "cls");
  check_size(weights.registers, d * config.num_registers, "registers");
  check_size(weights.norm_w, d, "norm_w");
  check_size(weights.norm_b, d, "norm_b");
  if (weights.blocks.size() != static_cast<std::size_t>(config.depth))
    throw Error("VitEncoder: " + std::to_string(weights.blocks.size()) + " blocks, expected " +
                std::to_string(config.depth));
  for (const auto& b : weights.blocks) {
    for (const auto* v : {&b.norm1_w, &b.norm1_b, &b.proj_b, &b.ls1, &b.norm2_w, &b.norm2_b, &b.fc2_b, &b.ls2})
      check_size(*v, d, "block vector");
    check_size(b.qkv_w, 3 * d * d, "qkv_w");
    check_size(b.qkv_b, 3 * d, "qkv_b");
    check_size(b.proj_w, d * d, "proj_w");
    check_size(b.fc1_w, f * d, "fc1_w");
    check_size(b.fc1_b, f, "fc1_b");
    check_size(b.fc2_w, d * f, "fc2_w");
  }
}

VitEncoder::VitEncoder(VitConfig config, VitWeights weights, Precision precision)
    : config_(config), weights_(std::move(weights)), precision_(precision) {
  if (!PackedLinear::supported(precision)) throw Error(std::string("encoder: ") + PackedLinear::unsupported_reason(precision));
  check_vit_weights(config_, weights_);
  const int d = config_.embed_dim, f = config_.ffn_dim, p = config_.patch_size;
  // pack each Linear weight and free the row-major copy at once, so load never holds two
  auto pack = [](std::vector<float>& w, const std::vector<float>& b, int n, int k, Precision pr = Precision::fp32) {
    PackedLinear l(w, b, n, k, pr);
    std::vector<float>().swap(w);
    return l;
  };
  // A LayerNorm's affine folded into the Linear after it: W·(g ⊙ x̂ + β) + b = (W·diag g)·x̂ + (b + W·β).
  auto fold_norm = [](std::vector<float>& w, std::vector<float>& b, const std::vector<float>& g,
                      const std::vector<float>& beta, int n, int k) {
    for (int o = 0; o < n; ++o) {
      float* row = w.data() + static_cast<std::size_t>(o) * k;
      double s = b[o];
      for (int i = 0; i < k; ++i) {
        s += static_cast<double>(row[i]) * beta[i];
        row[i] *= g[i];
      }
      b[o] = static_cast<float>(s);
    }
  };
  // A LayerScale folded into the Linear before it: γ ⊙ (W·x + b) = (diag γ·W)·x + γ ⊙ b.
  auto fold_scale = [](std::vector<float>& w, std::vector<float>& b, const std::vector<float>& gamma, int n, int k) {
    for (int o = 0; o < n; ++o) {
      for (int i = 0; i < k; ++i) w[static_cast<std::size_t>(o) * k + i] *= gamma[o];
      b[o] *= gamma[o];
    }
  };
  patch_ = pack(weights_.patch_w, weights_.patch_b, d, 3 * p * p);
  for (auto& b : weights_.blocks) {
    fold_norm(b.qkv_w, b.qkv_b, b.norm1_w, b.norm1_b, 3 * d, d);
    fold_scale(b.proj_w, b.proj_b, b.ls1, d, d);
    fold_norm(b.fc1_w, b.fc1_b, b.norm2_w, b.norm2_b, f, d);
    fold_scale(b.fc2_w, b.fc2_b, b.ls2, d, f);
    linears_.push_back({pack(b.qkv_w, b.qkv_b, 3 * d, d, precision), pack(b.proj_w, b.proj_b, d, d, precision),
                        pack(b.fc1_w, b.fc1_b, f, d, precision), pack(b.fc2_w, b.fc2_b, d, f, precision)});
  }
  periods_ = rope_periods(config_.head_dim(), config_.rope_base, config_.rope_periods == RopePeriods::bf16);
}

VitEncoder VitEncoder::load(const std::string& path, std::optional<RopePeriods> rope_periods, Precision precision) {
  try {
    const auto file = SafetensorsFile::open(path);
    auto [config, weights] = read_vit_weights(file);
    if (rope_periods) config.rope_periods = *rope_periods;
    return VitEncoder(config, std::move(weights), precision);
  } catch (const Error& e) {
    // reader errors already name the file
    if (std::string_view(e.what()).find(path) != std::string_view::npos) throw;
    throw e.with_context(path);
  }
}

double VitEncoder::flops(int height, int width) const {
  const double p = config_.patch_size, d = config_.embed_dim, f = config_.ffn_dim;
  const double n_patch = std::floor(height / p) * std::floor(width / p);
  const double n = n_patch + config_.num_prefix();
  const double per_block = 2 * n * (3 * d * d + d * d + 2 * d * f) + 4 * n * n * d;
  return 2 * n_patch * 3 * p * p * d + config_.depth * per_block;
}

void VitEncoder::forward(std::span<const float> pixels, int batch, int height, int width, VitWorkspace& ws) const {
  const VitConfig& c = config_;
  const int p = c.patch_size, d = c.embed_dim, hd = c.head_dim();
  const auto& o = ws.options_;
  if (ws.dim_ != d || ws.n_prefix_ != c.num_prefix()) throw Error("VitEncoder::forward: workspace built for another encoder");
  if (batch < 1 || batch > o.max_batch)
    throw Error("VitEncoder::forward: batch " + std::to_string(batch) + " outside [1, " + std::to_string(o.max_batch) + "]");
  if (height < p || width < p || height % p || width % p)
    throw Error("VitEncoder::forward: image " + std::to_string(height) + "x" + std::to_string(width) +
                " is not a positive multiple of the patch size " + std::to_string(p));
  const int gh = height / p, gw = width / p, n_patch = gh * gw;
  if (n_patch > (o.max_height / p) * (o.max_width / p))
    throw Error("VitEncoder::forward: image " + std::to_string(height) + "x" + std::to_string(width) +
                " is larger than the workspace's " + std::to_string(o.max_height) + "x" + std::to_string(o.max_width));
  const std::size_t want = static_cast<std::size_t>(batch) * 3 * height * width;
  if (pixels.size() != want)
    throw Error("VitEncoder::forward: " + std::to_string(pixels.size()) + " pixel values, expected " +
                std::to_string(want) + " ([B,3,H,W])");

  const int n = c.num_prefix() + n_patch;
  ws.batch_ = batch;
  ws.grid_h_ = gh;
  ws.grid_w_ = gw;
  ws.n_tok_ = n;
  if (ws.rope_h_ != gh || ws.rope_w_ != gw) {
    rope_tables(gh, gw, periods_, hd, ws.rope_sin_.data(), ws.rope_cos_.data());
    ws.rope_h_ = gh;
    ws.rope_w_ = gw;
  }

  // patch embedding: im2col (inner index c·p² + ky·p + kx) then one GEMM per image
  const int kdim = 3 * p * p;
  for (int b = 0; b < batch; ++b) {
    const float* img = pixels.data() + static_cast<Idx>(b) * 3 * height * width;
    parallel_rows(n_patch, o.threads, [&](int begin, int end, int) {
      for (int q = begin; q < end; ++q) {
        const int i = q / gw, j = q % gw;
        float* col = ws.cols_.data() + static_cast<Idx>(q) * kdim;
        for (int ch = 0; ch < 3; ++ch)
          for (int ky = 0; ky < p; ++ky)
            std::copy_n(img + (static_cast<Idx>(ch) * height + i * p + ky) * width + j * p, p,
                        col + (ch * p + ky) * p);
      }
    });
    float* xb = ws.x_.data() + static_cast<Idx>(b) * n * d;
    patch_.forward(n_patch, ws.cols_.data(), kdim, xb + static_cast<Idx>(c.num_prefix()) * d, d, ws.gemm_);
    std::copy(weights_.cls.begin(), weights_.cls.end(), xb);
    std::copy(weights_.registers.begin(), weights_.registers.end(), xb + d);
  }

  const int rows = batch * n;
  for (int i = 0; i < c.depth; ++i) block(i, ws, rows);

  parallel_rows(rows, o.threads, [&](int begin, int end, int) {
    layer_norm(end - begin, d, ws.x_.data() + static_cast<Idx>(begin) * d, d, weights_.norm_w.data(),
               weights_.norm_b.data(), c.layer_norm_eps, ws.xn_.data() + static_cast<Idx>(begin) * d, d);
  });
}

void VitEncoder::block(int i, VitWorkspace& ws, int rows) const {
  const VitConfig& c = config_;
  const int d = c.embed_dim, f = c.ffn_dim, hd = c.head_dim(), heads = c.num_heads;
  const int n = ws.n_tok_, batch = ws.batch_, prefix = c.num_prefix(), n_patch = n - prefix;
  const int threads = ws.options_.threads;
  float* x = ws.x_.data();
  float* xn = ws.xn_.data();
  float* qkv = ws.qkv_.data();
  float* attn = ws.attn_.data();
  float* mlp = ws.mlp_.data();

  // the norms' affines are folded into qkv and fc1, the LayerScales into proj and fc2, whose
  // epilogues add the residual (constructor)
  auto norm = [&] {
    parallel_rows(rows, threads, [&](int begin, int end, int) {
      layer_norm(end - begin, d, x + static_cast<Idx>(begin) * d, d, nullptr, nullptr, c.layer_norm_eps,
                 xn + static_cast<Idx>(begin) * d, d);
    });
  };

  // attention
  norm();
  const Linears& lin = linears_[i];
  lin.qkv.forward(rows, xn, d, qkv, 3 * d, ws.gemm_);
  // RoPE on the q and k of patch tokens only: jobs are (image, q|k, head)
  parallel_rows(batch * 2 * heads, threads, [&](int begin, int end, int) {
    for (int job = begin; job < end; ++job) {
      const int b = job / (2 * heads), s = (job / heads) % 2, h = job % heads;
      float* v = qkv + (static_cast<Idx>(b) * n + prefix) * 3 * d + s * d + h * hd;
      rope_apply(n_patch, hd, v, 3 * d, ws.rope_sin_.data(), ws.rope_cos_.data());
    }
  });
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  parallel_rows(batch * heads, threads, [&](int begin, int end, int t) {
    float* scores = ws.scores_.data() + static_cast<Idx>(t) * n * n;
    GemmScratch& g = ws.gemm_[t];
    for (int job = begin; job < end; ++job) {
      const int b = job / heads, h = job % heads;
      const float* q = qkv + static_cast<Idx>(b) * n * 3 * d + h * hd;
      attention_head(n, hd, q, q + d, q + 2 * d, 3 * d, scale, attn + static_cast<Idx>(b) * n * d + h * hd, d, scores,
                     g);
    }
  });
  lin.proj.forward(rows, attn, d, x, d, ws.gemm_, /*accumulate=*/true);  // x += γ1 ⊙ proj(attn)

  // MLP
  norm();
  lin.fc1.forward(rows, xn, d, mlp, f, ws.gemm_);
  parallel_rows(rows, threads, [&](int begin, int end, int) {
    gelu_erf(mlp + static_cast<Idx>(begin) * f, (end - begin) * f);
  });
  lin.fc2.forward(rows, mlp, f, x, d, ws.gemm_, /*accumulate=*/true);  // x += γ2 ⊙ fc2(mlp)
}

void pool_patch_grid(std::span<const float> patches, int grid_h, int grid_w, int dim, int pool, std::span<float> out) {
  if (pool < 1 || grid_h % pool || grid_w % pool)
    throw Error("pool_patch_grid: a " + std::to_string(grid_h) + "x" + std::to_string(grid_w) +
                " patch grid does not divide by pool " + std::to_string(pool));
  const int oh = grid_h / pool, ow = grid_w / pool;
  if (patches.size() != static_cast<std::size_t>(grid_h) * grid_w * dim ||
      out.size() != static_cast<std::size_t>(oh) * ow * dim)
    throw Error("pool_patch_grid: buffer sizes do not match the grid");
  std::fill(out.begin(), out.end(), 0.0f);
  const float inv = 1.0f / static_cast<float>(pool * pool);
  for (int i = 0; i < grid_h; ++i)
    for (int j = 0; j < grid_w; ++j) {
      Eigen::Map<Eigen::ArrayXf> dst(out.data() + static_cast<Idx>((i / pool) * ow + j / pool) * dim, dim);
      dst += Eigen::Map<const Eigen::ArrayXf>(patches.data() + static_cast<Idx>(i * grid_w + j) * dim, dim) * inv;
    }
}

}  // namespace relnwm::engine
