#include "engine/world_model_rollout.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>

#include "engine/kernels.hpp"

namespace relnwm::engine {

namespace {

using Idx = std::ptrdiff_t;

PackedLinear pack(const WorldModelWeights::Linear& l, int out, int in, bool with_bias, Precision pr) {
  return PackedLinear(l.weight, with_bias ? std::span<const float>(l.bias) : std::span<const float>(), out, in, pr);
}

// The [out, in] matrix of one tap (dy, dx) of a PyTorch conv weight [out, in, 3, 3].
PackedLinear conv_tap(const WorldModelWeights::Linear& l, int out, int in, int dy, int dx, Precision pr) {
  std::vector<float> w(static_cast<std::size_t>(out) * in);
  for (int o = 0; o < out; ++o)
    for (int c = 0; c < in; ++c) w[static_cast<std::size_t>(o) * in + c] = l.weight[((static_cast<std::size_t>(o) * in + c) * 3 + dy) * 3 + dx];
  return PackedLinear(w, {}, out, in, pr);
}

void silu_inplace(float* x, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) x[i] = x[i] / (1.0f + std::exp(-x[i]));
}
void sigmoid_inplace(float* x, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) x[i] = 1.0f / (1.0f + std::exp(-x[i]));
}
void add_inplace(float* y, const float* x, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) y[i] += x[i];
}
void norm_rows(int rows, int dim, const float* x, const WorldModelWeights::Norm& n, float eps, float* y) {
  layer_norm(rows, dim, x, dim, n.weight.data(), n.bias.data(), eps, y, dim);
}

}  // namespace

struct WorldModelRollout::Workspace {
  std::vector<GemmScratch> gemm{1};  // the packed layers, single-threaded inside a chunk
  GemmScratch small;                 // per-candidate products
  AlignedFloats frames;   // the ring of predicted frames: T slots of Frame rows for chunk·M rows
  AlignedFloats entries;  // the predicted frames' Entry rows at each window position τ
  AlignedFloats state;    // newest state [chunk·M, Ds]
  AlignedFloats h_sum;    // Σ_k h_k [chunk·M, D]: the states' increments before the output head
  AlignedFloats rows_a, rows_b, rows_c, rows_d, rows_h;  // [chunk·M, *] work rows
  AlignedFloats tok, tok_n, tok_qkv, tok_att, tok_h, tok_y, tok_yk, tok_yv;  // [chunk·K, *]
  AlignedFloats z, enc, act_h, film_out, cat;
  AlignedFloats at, kv_k, kv_v, attn;  // one candidate's TokenLearner weights, keys, values
  AlignedFloats grid, shifted;         // the CNN history block
};

namespace {

// Floats of one Frame and one Entry for `rows` rows.
std::size_t frame_floats(const WorldModelConfig& c, int u_cols, std::size_t rows) {
  return rows * (static_cast<std::size_t>(c.dim) + u_cols);
}
std::size_t entry_floats(const WorldModelConfig& c, std::size_t rows) {
  return rows * (static_cast<std::size_t>(c.dim) + 1 + 2 * static_cast<std::size_t>(c.tokens));
}

template <class Layout>
Layout carve_frame(float* base, std::size_t rows, int d) {
  return {base, base + rows * d};
}
template <class Layout>
Layout carve_entry(float* base, std::size_t rows, int d, int k) {
  return {base, base + rows * d, base + rows * (d + 1), base + rows * (d + 1 + k)};
}

// Vectorised; float sums of a few hundred O(1) terms are good to ~1e-6 relative, far below the
// energy differences the planner ranks.
float dot(const float* a, const float* b, int n) {
  return Eigen::Map<const Eigen::VectorXf>(a, n).dot(Eigen::Map<const Eigen::VectorXf>(b, n));
}

}  // namespace

WorldModelRollout::~WorldModelRollout() = default;

WorldModelRollout::WorldModelRollout(const WorldModel& model, const RolloutOptions& options)
    : model_(model), opt_(options) {
  const WorldModelConfig& c = model.config();
  const WorldModelWeights& w = model.weights();
  if (opt_.max_candidates < 1 || opt_.horizon < 1 || opt_.chunk < 1 || opt_.threads < 1)
    throw Error("WorldModelRollout: max_candidates, horizon, chunk and threads must be >= 1");
  opt_.chunk = std::min(opt_.chunk, opt_.max_candidates);
  opt_.threads = std::min(opt_.threads, opt_.max_candidates);
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, k = c.tokens, l = c.sequence();
  const int hh = c.tl_hidden, r = c.hidden(), dz = c.action_dim, p = c.action_part(), f2 = 2 * c.frequencies;
  const int bc = opt_.chunk, hd = c.head_dim();
  const bool cross = c.history_block == HistoryBlock::cross_attention;
  const Precision pr = opt_.precision;

  // pack every Linear layer once
  in_proj_ = pack(w.input_proj, d, ds, true, pr);
  for (int i = 0; i < 3; ++i) act_[i] = {pack(w.action[i].fc0, p, f2, true, pr), pack(w.action[i].fc2, p, p, true, pr)};
  tl_fc2_ = pack(w.tl_mlp.fc2, k, hh, true, pr);
  tf_fc2_ = pack(w.tf_mlp.fc2, k, hh, true, pr);
  if (c.action_fusion == ActionFusion::film)
    film_ = pack(w.film, 2 * d, dz, true, pr);
  else
    concat_ = pack(w.concat, d, d + dz, true, pr);
  for (const auto& b : w.blocks)
    blocks_.push_back({pack(b.qkv, 3 * d, d, true, pr), pack(b.proj, d, d, true, pr),
                       {pack(b.mlp.fc0, r, d, true, pr), pack(b.mlp.fc2, d, r, true, pr)}});
  if (cross) {
    q_proj_ = pack(w.q_proj, d, d, true, pr);
    k_nobias_ = pack(w.k_proj, d, d, false, pr);
    v_nobias_ = pack(w.v_proj, d, d, false, pr);
    o_proj_ = pack(w.o_proj, d, d, true, pr);
  } else {
    for (int dy = 0; dy < 3; ++dy)
      for (int dx = 0; dx < 3; ++dx) {
        conv1_.push_back(conv_tap(w.conv1, d, t * d, dy, dx, pr));
        conv2_.push_back(conv_tap(w.conv2, d, d, dy, dx, pr));
      }
  }
  head_ = {pack(w.head_mlp.fc0, r, d, true, pr), pack(w.head_mlp.fc2, d, r, true, pr)};
  head_out_ = pack(w.head_out, ds, d, false, pr);
  {  // X_{k+1} − X̄ = (X_k − X̄_k) + h·Wᵀ + c with W = C·W_in·W_out, c = C·W_in·b_out, C the centring
    std::vector<double> wd(static_cast<std::size_t>(d) * d, 0.0), cd(d, 0.0);
    for (int o = 0; o < d; ++o) {
      const float* wi = w.input_proj.weight.data() + static_cast<std::size_t>(o) * ds;
      for (int q = 0; q < ds; ++q) {
        const double a = wi[q];
        const float* wo = w.head_out.weight.data() + static_cast<std::size_t>(q) * d;
        for (int i = 0; i < d; ++i) wd[static_cast<std::size_t>(o) * d + i] += a * wo[i];
        cd[o] += a * w.head_out.bias[q];
      }
    }
    std::vector<float> wc(wd.size()), cc(d);
    for (int i = 0; i < d; ++i) {  // centre every column of W and c over the output features o
      double mean = 0;
      for (int o = 0; o < d; ++o) mean += wd[static_cast<std::size_t>(o) * d + i];
      mean /= d;
      for (int o = 0; o < d; ++o) wc[static_cast<std::size_t>(o) * d + i] = static_cast<float>(wd[static_cast<std::size_t>(o) * d + i] - mean);
    }
    double mean = 0;
    for (double v : cd) mean += v;
    mean /= d;
    for (int o = 0; o < d; ++o) cc[o] = static_cast<float>(cd[o] - mean);
    x_next_ = PackedLinear(wc, cc, d, d, pr);
  }

  // The LN_pos factorisation (header comment): W·diag(g_pos) for K and V, W·diag(g_pos ⊙ g_ln)
  // for the MLPs behind a second LayerNorm, and their constant terms, accumulated in double.
  u_cols_ = 2 * hh + (cross ? 2 * d : 0);
  std::vector<float> fold(static_cast<std::size_t>(u_cols_) * d);
  const auto& g = w.ln_pos.weight;
  const auto& bp = w.ln_pos.bias;
  auto fold_mlp = [&](const WorldModelWeights::Linear& fc, const WorldModelWeights::Norm& ln, int row0,
                      std::vector<float>& bv, std::vector<float>& gv, std::vector<float>& cv) {
    bv.assign(hh, 0.0f), gv.assign(hh, 0.0f), cv.assign(hh, 0.0f);
    for (int o = 0; o < hh; ++o) {
      double sb = 0, sg = 0, sc = fc.bias[o];
      for (int i = 0; i < d; ++i) {
        const double wi = fc.weight[static_cast<std::size_t>(o) * d + i];
        fold[static_cast<std::size_t>(row0 + o) * d + i] = static_cast<float>(wi * g[i] * ln.weight[i]);
        sb += wi * bp[i] * ln.weight[i];
        sg += wi * ln.weight[i];
        sc += wi * ln.bias[i];
      }
      bv[o] = static_cast<float>(sb), gv[o] = static_cast<float>(sg), cv[o] = static_cast<float>(sc);
    }
  };
  fold_mlp(w.tl_mlp.fc0, w.tl_ln, 0, tl_b_, tl_g_, tl_c_);
  fold_mlp(w.tf_mlp.fc0, w.tf_ln, hh, tf_b_, tf_g_, tf_c_);
  auto fold_linear = [&](const WorldModelWeights::Linear& fc, int row0, std::vector<float>& cv) {
    cv.assign(d, 0.0f);
    for (int o = 0; o < d; ++o) {
      double sc = fc.bias[o];
      for (int i = 0; i < d; ++i) {
        const double wi = fc.weight[static_cast<std::size_t>(o) * d + i];
        fold[static_cast<std::size_t>(row0 + o) * d + i] = static_cast<float>(wi * g[i]);
        sc += wi * bp[i];
      }
      cv[o] = static_cast<float>(sc);
    }
  };
  if (cross) {
    fold_linear(w.k_proj, 2 * hh, k_c_);
    fold_linear(w.v_proj, 2 * hh + d, v_c_);
  }
  u_proj_ = PackedLinear(fold, {}, u_cols_, d, pr);
  pos_c_.assign(static_cast<std::size_t>(t) * m * d, 0.0f);
  for (int tau = 0; tau < t; ++tau)
    for (int i = 0; i < m; ++i) {
      float* row = pos_c_.data() + (static_cast<std::size_t>(tau) * m + i) * d;
      double mean = 0;
      for (int j = 0; j < d; ++j) {
        row[j] = w.pos_time[static_cast<std::size_t>(tau) * d + j] + w.pos_space[static_cast<std::size_t>(i) * d + j];
        mean += row[j];
      }
      mean /= d;
      for (int j = 0; j < d; ++j) row[j] = static_cast<float>(row[j] - mean);
    }
  pos_u_.assign(static_cast<std::size_t>(t) * m * u_cols_, 0.0f);
  {
    std::vector<GemmScratch> once(1);
    PackedLinear::reserve(t * m, u_cols_, d, once);
    u_proj_.forward(t * m, pos_c_.data(), d, pos_u_.data(), u_cols_, once);
  }

  // per-plan caches of the observed frames, and one workspace per thread, sized once
  obs_.assign(t * frame_floats(c, u_cols_, m) + static_cast<std::size_t>(t) * t * entry_floats(c, m), 0.0f);
  obs_last_.assign(static_cast<std::size_t>(m) * ds, 0.0f);
  goal_norm_.assign(m, 0.0);
  final_.assign(static_cast<std::size_t>(opt_.max_candidates) * m * ds, 0.0f);
  const std::size_t rows = static_cast<std::size_t>(bc) * m, wide = std::max(d, ds), toks = static_cast<std::size_t>(bc) * k;
  for (int th = 0; th < opt_.threads; ++th) {
    auto ws = std::make_unique<Workspace>();
    ws->frames.assign(t * frame_floats(c, u_cols_, rows), 0.0f);
    ws->entries.assign(t * entry_floats(c, rows), 0.0f);
    ws->state.assign(rows * ds, 0.0f);
    ws->h_sum.assign(rows * d, 0.0f);
    for (auto* b : {&ws->rows_a, &ws->rows_b, &ws->rows_c, &ws->rows_d}) b->assign(rows * wide, 0.0f);
    ws->rows_h.assign(rows * std::max(r, 2 * hh), 0.0f);
    for (auto* b : {&ws->tok, &ws->tok_n, &ws->tok_att, &ws->tok_y, &ws->tok_yk, &ws->tok_yv}) b->assign(toks * d, 0.0f);
    ws->tok_qkv.assign(toks * 3 * d, 0.0f);
    ws->tok_h.assign(toks * r, 0.0f);
    ws->z.assign(static_cast<std::size_t>(bc) * dz, 0.0f);
    ws->enc.assign(static_cast<std::size_t>(bc) * f2, 0.0f);
    ws->act_h.assign(static_cast<std::size_t>(bc) * p, 0.0f);
    ws->film_out.assign(static_cast<std::size_t>(bc) * 2 * d, 0.0f);
    ws->cat.assign(toks * (d + dz), 0.0f);
    ws->at.assign(static_cast<std::size_t>(k) * l, 0.0f);
    ws->kv_k.assign(static_cast<std::size_t>(l) * d, 0.0f);
    ws->kv_v.assign(static_cast<std::size_t>(l) * d, 0.0f);
    ws->attn.assign(std::max(attention_fused_scratch(k, k, hd), attention_fused_scratch(m, l, hd)), 0.0f);
    if (!cross) {
      ws->grid.assign(rows * t * d, 0.0f);
      ws->shifted.assign(rows * t * d, 0.0f);
    }
    // scratch for every product shape
    auto res = [&](int rows_, const PackedLinear& pl) {
      if (pl.n() > 0) PackedLinear::reserve(rows_, pl.n(), pl.k(), ws->gemm);
    };
    for (int n_rows : {m, bc * m}) res(n_rows, in_proj_), res(n_rows, u_proj_), res(n_rows, tl_fc2_), res(n_rows, tf_fc2_);
    for (const auto& a : act_) res(bc, a.fc0), res(bc, a.fc2);
    res(bc, film_), res(bc * k, concat_);
    for (const auto& b : blocks_) res(bc * k, b.qkv), res(bc * k, b.proj), res(bc * k, b.mlp.fc0), res(bc * k, b.mlp.fc2);
    res(bc * k, k_nobias_), res(bc * k, v_nobias_), res(bc * m, q_proj_), res(bc * m, o_proj_);
    for (const auto& cv : conv1_) res(bc * m, cv);
    for (const auto& cv : conv2_) res(bc * m, cv);
    res(bc * m, head_.fc0), res(bc * m, head_.fc2), res(bc * m, head_out_), res(bc * m, x_next_);
    ws->small.reserve(k, d, m);
    ws->small.reserve(k, d, k);
    ws->small.reserve(m, d, k);
    ws_.push_back(std::move(ws));
  }
}

WorldModelRollout::Frame WorldModelRollout::obs_frame(int j) const {
  const WorldModelConfig& c = model_.config();
  const std::size_t m = c.state_tokens();
  float* base = const_cast<float*>(obs_.data()) + j * frame_floats(c, u_cols_, m);
  return carve_frame<Frame>(base, m, c.dim);
}

WorldModelRollout::Entry WorldModelRollout::obs_entry(int j, int tau) const {
  const WorldModelConfig& c = model_.config();
  const std::size_t m = c.state_tokens();
  float* base = const_cast<float*>(obs_.data()) + c.history * frame_floats(c, u_cols_, m) +
                (static_cast<std::size_t>(j) * c.history + tau) * entry_floats(c, m);
  return carve_entry<Entry>(base, m, c.dim, c.tokens);
}

void WorldModelRollout::project(Workspace& ws, const float* state, int rows, const Frame& f) const {
  const WorldModelConfig& c = model_.config();
  const int d = c.dim;
  in_proj_.forward(rows, state, c.state_dim, f.xc, d, ws.gemm);
  for (int r = 0; r < rows; ++r) {
    Eigen::Map<Eigen::ArrayXf> x(f.xc + static_cast<Idx>(r) * d, d);
    x -= x.mean();
  }
  u_proj_.forward(rows, f.xc, d, f.u, u_cols_, ws.gemm);
}

void WorldModelRollout::make_entries(Workspace& ws, const Frame& f, int rows, int tau, const Entry& e) const {
  const WorldModelConfig& c = model_.config();
  const WorldModelWeights& w = model_.weights();
  const int m = c.state_tokens(), d = c.dim, k = c.tokens, hh = c.tl_hidden;
  const float eps = c.layer_norm_eps;
  const Eigen::Map<const Eigen::ArrayXf> g(w.ln_pos.weight.data(), d), bp(w.ln_pos.bias.data(), d);
  float* hid = ws.rows_h.data();  // [rows, 2·hh]: TokenLearner | TokenFuser hidden layers
  for (int r = 0; r < rows; ++r) {
    const Idx pr = static_cast<Idx>(tau) * m + r % m;  // position row (τ, token)
    Eigen::Map<Eigen::ArrayXf> sp(e.spos + static_cast<Idx>(r) * d, d);
    sp = Eigen::Map<const Eigen::ArrayXf>(f.xc + static_cast<Idx>(r) * d, d) +
         Eigen::Map<const Eigen::ArrayXf>(pos_c_.data() + pr * d, d);  // X + P − mean
    const float inv_sigma = 1.0f / std::sqrt(sp.square().mean() + eps);
    sp = sp * inv_sigma * g + bp;
    const float mean_y = sp.mean();
    const float inv_y = 1.0f / std::sqrt((sp - mean_y).square().mean() + eps);
    e.inv_sigma[r] = inv_sigma;
    const float* __restrict u = f.u + static_cast<Idx>(r) * u_cols_;
    const float* __restrict up = pos_u_.data() + pr * u_cols_;
    float* __restrict h = hid + static_cast<Idx>(r) * 2 * hh;
    const float *__restrict bl = tl_b_.data(), *__restrict gl = tl_g_.data(), *__restrict cl = tl_c_.data();
    const float *__restrict bf = tf_b_.data(), *__restrict gf = tf_g_.data(), *__restrict cf = tf_c_.data();
    for (int o = 0; o < hh; ++o) h[o] = inv_y * (inv_sigma * (u[o] + up[o]) + bl[o] - mean_y * gl[o]) + cl[o];
    for (int o = 0; o < hh; ++o)
      h[hh + o] = inv_y * (inv_sigma * (u[hh + o] + up[hh + o]) + bf[o] - mean_y * gf[o]) + cf[o];
  }
  gelu_erf(hid, rows * 2 * hh);
  tl_fc2_.forward(rows, hid, 2 * hh, e.tl, k, ws.gemm);
  tf_fc2_.forward(rows, hid + hh, 2 * hh, e.bm, k, ws.gemm);
  sigmoid_inplace(e.bm, static_cast<std::size_t>(rows) * k);
}

void WorldModelRollout::observe(std::span<const float> history) {
  const WorldModelConfig& c = model_.config();
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim;
  if (history.size() != static_cast<std::size_t>(t) * m * ds)
    throw Error("WorldModelRollout::observe: history holds " + std::to_string(history.size()) +
                " values, expected [T=" + std::to_string(t) + ", M=" + std::to_string(m) + ", Ds=" + std::to_string(ds) + "]");
  for (int j = 0; j < t; ++j) {
    project(*ws_[0], history.data() + static_cast<Idx>(j) * m * ds, m, obs_frame(j));
    for (int tau = 0; tau <= j; ++tau) make_entries(*ws_[0], obs_frame(j), m, tau, obs_entry(j, tau));
  }
  std::copy(history.end() - static_cast<Idx>(m) * ds, history.end(), obs_last_.begin());
  observed_ = true;
}

void WorldModelRollout::rollout(std::span<const float> actions, int candidates, int horizon,
                                std::span<const float> goal, std::span<float> energies, bool every_step) {
  const WorldModelConfig& c = model_.config();
  const int m = c.state_tokens(), ds = c.state_dim;
  if (!observed_) throw Error("WorldModelRollout::rollout: observe() the history first");
  if (candidates < 1 || candidates > opt_.max_candidates || horizon < 1 || horizon > opt_.horizon)
    throw Error("WorldModelRollout::rollout: " + std::to_string(candidates) + " candidates x " + std::to_string(horizon) +
                " steps exceed the workspace's " + std::to_string(opt_.max_candidates) + " x " + std::to_string(opt_.horizon));
  if (actions.size() != static_cast<std::size_t>(candidates) * horizon * 3)
    throw Error("WorldModelRollout::rollout: actions must be [B, H, 3]");
  if (!goal.empty() && goal.size() != static_cast<std::size_t>(m) * ds)
    throw Error("WorldModelRollout::rollout: the goal must be [M, Ds]");
  if (!energies.empty() && energies.size() != static_cast<std::size_t>(candidates) * horizon)
    throw Error("WorldModelRollout::rollout: energies must hold B x H values");
  const bool score = !goal.empty() && !energies.empty();
  if (score)
    for (int i = 0; i < m; ++i) {
      const float* gi = goal.data() + static_cast<Idx>(i) * ds;
      goal_norm_[i] = std::sqrt(dot(gi, gi, ds));
    }

  // equal chunks, as many per thread
  const int threads = std::min(opt_.threads, candidates);
  int chunks = (candidates + opt_.chunk - 1) / opt_.chunk;
  chunks = std::min(candidates, (chunks + threads - 1) / threads * threads);
  const int size = (candidates + chunks - 1) / chunks;
  chunks = (candidates + size - 1) / size;

  auto run_chunk = [&](int ci, Workspace& ws) {
    const int b0 = ci * size, bc = std::min(size, candidates - b0);
    for (int b = 0; b < bc; ++b) std::copy(obs_last_.begin(), obs_last_.end(), ws.state.begin() + static_cast<Idx>(b) * m * ds);
    for (int k = 0; k < horizon; ++k) {
      step(ws, k, bc, actions, horizon, b0, every_step);
      if (!score || (!every_step && k + 1 < horizon)) continue;
      // energy of this step: 1 − mean over tokens of cos(ŝ, g)
      for (int b = 0; b < bc; ++b) {
        double sum = 0;
        for (int i = 0; i < m; ++i) {
          const float* s = ws.state.data() + (static_cast<Idx>(b) * m + i) * ds;
          const double ns = std::sqrt(dot(s, s, ds));
          sum += dot(s, goal.data() + static_cast<Idx>(i) * ds, ds) / std::max(ns * goal_norm_[i], 1e-8);
        }
        energies[static_cast<std::size_t>(b0 + b) * horizon + k] = static_cast<float>(1.0 - sum / m);
      }
    }
    std::copy_n(ws.state.begin(), static_cast<Idx>(bc) * m * ds, final_.begin() + static_cast<Idx>(b0) * m * ds);
  };
  if (threads <= 1) {
    for (int ci = 0; ci < chunks; ++ci) run_chunk(ci, *ws_[0]);
  } else {
#pragma omp parallel for num_threads(threads) schedule(static)
    for (int ci = 0; ci < chunks; ++ci) run_chunk(ci, *ws_[omp_get_thread_num()]);
  }
}

std::span<const float> WorldModelRollout::final_state(int b) const {
  const std::size_t n = static_cast<std::size_t>(model_.config().state_tokens()) * model_.config().state_dim;
  RELNWM_DEMAND(b >= 0 && b < opt_.max_candidates);
  return {final_.data() + b * n, n};
}

void WorldModelRollout::step(Workspace& ws, int k, int bc, std::span<const float> actions, int horizon, int b0,
                             bool every_step) const {
  const WorldModelConfig& c = model_.config();
  const WorldModelWeights& w = model_.weights();
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, nk = c.tokens, l = c.sequence();
  const int r = c.hidden(), dz = c.action_dim, p = c.action_part(), nf = c.frequencies, hd = c.head_dim();
  const int hh = c.tl_hidden;
  const float eps = c.layer_norm_eps, scale = 1.0f / std::sqrt(static_cast<float>(hd));
  const std::size_t max_rows = static_cast<std::size_t>(opt_.chunk) * m;
  const std::size_t bm_rows = static_cast<std::size_t>(bc) * m, bk_rows = static_cast<std::size_t>(bc) * nk;
  const int rows = static_cast<int>(bm_rows), kr = static_cast<int>(bk_rows);
  auto pred_frame = [&](int pf) {
    return carve_frame<Frame>(ws.frames.data() + (pf % t) * frame_floats(c, u_cols_, max_rows), max_rows, d);
  };
  auto pred_entry = [&](int tau) {
    return carve_entry<Entry>(ws.entries.data() + tau * entry_floats(c, max_rows), max_rows, d, nk);
  };

  // the window: position τ holds frame k + τ of (observed 0..T-1, predicted 1..H); predicted frames
  // derive their rows at τ now, from their cached products
  for (int tau = 0; tau < t; ++tau)
    if (k + tau >= t) make_entries(ws, pred_frame(k + tau - t + 1), rows, tau, pred_entry(tau));
  // Frame and Entry rows of candidate b at position τ
  auto frame_at = [&](int tau, int b) {
    if (k + tau < t) return obs_frame(k + tau);
    const Frame f = pred_frame(k + tau - t + 1);
    const Idx o = static_cast<Idx>(b) * m;
    return Frame{f.xc + o * d, f.u + o * u_cols_};
  };
  auto slot = [&](int tau, int b) {
    if (k + tau < t) return obs_entry(k + tau, tau);
    const Entry e = pred_entry(tau);
    const Idx o = static_cast<Idx>(b) * m;
    return Entry{e.spos + o * d, e.inv_sigma + o, e.tl + o * nk, e.bm + o * nk};
  };

  // 3. action embedding z [bc, Dz]
  const auto& omegas = model_.omegas();
  for (int i = 0; i < 3; ++i) {
    for (int b = 0; b < bc; ++b) {
      const float v = actions[(static_cast<std::size_t>(b0 + b) * horizon + k) * 3 + i];
      for (int q = 0; q < nf; ++q) {
        ws.enc[static_cast<std::size_t>(b) * 2 * nf + q] = std::sin(omegas[q] * v);
        ws.enc[static_cast<std::size_t>(b) * 2 * nf + nf + q] = std::cos(omegas[q] * v);
      }
    }
    act_[i].fc0.forward(bc, ws.enc.data(), 2 * nf, ws.act_h.data(), p, ws.gemm);
    silu_inplace(ws.act_h.data(), static_cast<std::size_t>(bc) * p);
    act_[i].fc2.forward(bc, ws.act_h.data(), p, ws.z.data() + i * p, dz, ws.gemm);
  }

  // 4. TokenLearner: softmax over all L positions per token; S_tl = Aᵀ·S_pos
  for (int b = 0; b < bc; ++b) {
    float* at = ws.at.data();
    for (int tau = 0; tau < t; ++tau) {
      const Entry e = slot(tau, b);
      for (int i = 0; i < m; ++i)
        for (int q = 0; q < nk; ++q) at[static_cast<std::size_t>(q) * l + tau * m + i] = e.tl[static_cast<Idx>(i) * nk + q];
    }
    softmax_rows(nk, l, at, l);
    for (int tau = 0; tau < t; ++tau)
      gemm_nn(nk, d, m, at + tau * m, l, slot(tau, b).spos, d, ws.tok.data() + static_cast<Idx>(b) * nk * d, d, ws.small,
              1.0f, tau > 0 ? 1.0f : 0.0f);
  }

  // 5. action fusion
  if (c.action_fusion == ActionFusion::film) {
    film_.forward(bc, ws.z.data(), dz, ws.film_out.data(), 2 * d, ws.gemm);
    for (int b = 0; b < bc; ++b) {
      const float* gb = ws.film_out.data() + static_cast<Idx>(b) * 2 * d;
      for (int q = 0; q < nk; ++q) {
        float* row = ws.tok.data() + (static_cast<Idx>(b) * nk + q) * d;
        for (int j = 0; j < d; ++j) row[j] = (1.0f + gb[j]) * row[j] + gb[d + j];
      }
    }
  } else {
    for (int b = 0; b < bc; ++b)
      for (int q = 0; q < nk; ++q) {
        float* row = ws.cat.data() + (static_cast<Idx>(b) * nk + q) * (d + dz);
        std::copy_n(ws.tok.data() + (static_cast<Idx>(b) * nk + q) * d, d, row);
        std::copy_n(ws.z.data() + static_cast<Idx>(b) * dz, dz, row + d);
      }
    concat_.forward(kr, ws.cat.data(), d + dz, ws.tok.data(), d, ws.gemm);
  }

  // 6. pre-LN transformer on the K tokens of every candidate
  for (std::size_t bi = 0; bi < blocks_.size(); ++bi) {
    const Block& blk = blocks_[bi];
    const auto& wb = w.blocks[bi];
    norm_rows(kr, d, ws.tok.data(), wb.ln1, eps, ws.tok_n.data());
    blk.qkv.forward(kr, ws.tok_n.data(), d, ws.tok_qkv.data(), 3 * d, ws.gemm);
    for (int b = 0; b < bc; ++b)
      for (int h = 0; h < c.heads; ++h) {
        const float* q = ws.tok_qkv.data() + static_cast<Idx>(b) * nk * 3 * d + h * hd;
        attention_fused(nk, nk, hd, q, 3 * d, q + d, 3 * d, q + 2 * d, 3 * d, scale,
                        ws.tok_att.data() + static_cast<Idx>(b) * nk * d + h * hd, d, ws.attn.data());
      }
    blk.proj.forward(kr, ws.tok_att.data(), d, ws.tok_n.data(), d, ws.gemm);
    add_inplace(ws.tok.data(), ws.tok_n.data(), bk_rows * d);
    norm_rows(kr, d, ws.tok.data(), wb.ln2, eps, ws.tok_n.data());
    blk.mlp.fc0.forward(kr, ws.tok_n.data(), d, ws.tok_h.data(), r, ws.gemm);
    gelu_erf(ws.tok_h.data(), kr * r);
    blk.mlp.fc2.forward(kr, ws.tok_h.data(), r, ws.tok_n.data(), d, ws.gemm);
    add_inplace(ws.tok.data(), ws.tok_n.data(), bk_rows * d);
  }

  // 7. TokenFuser: Y = LN_mix2(Mix(LN_mix1(S_at))) per candidate, Mix over the token axis
  norm_rows(kr, d, ws.tok.data(), w.mix_ln1, eps, ws.tok_n.data());
  for (int b = 0; b < bc; ++b) {
    float* y = ws.tok_y.data() + static_cast<Idx>(b) * nk * d;
    gemm_nn(nk, d, nk, w.mix.weight.data(), nk, ws.tok_n.data() + static_cast<Idx>(b) * nk * d, d, y, d, ws.small);
    for (int q = 0; q < nk; ++q)
      for (int j = 0; j < d; ++j) y[static_cast<Idx>(q) * d + j] += w.mix.bias[q];
  }
  norm_rows(kr, d, ws.tok_y.data(), w.mix_ln2, eps, ws.tok_y.data());

  // 8. the newest frame reads the history: S_tf = S_pos + B·Y, row by row of the window
  float* u = ws.rows_a.data();
  if (c.history_block == HistoryBlock::cross_attention) {
    for (int b = 0; b < bc; ++b) {
      const Entry e = slot(t - 1, b);
      float* q = u + static_cast<Idx>(b) * m * d;
      std::copy_n(e.spos, static_cast<Idx>(m) * d, q);
      gemm_nn(m, d, nk, e.bm, nk, ws.tok_y.data() + static_cast<Idx>(b) * nk * d, d, q, d, ws.small, 1.0f, 1.0f);
    }
    norm_rows(rows, d, u, w.ln_q, eps, ws.rows_b.data());
    q_proj_.forward(rows, ws.rows_b.data(), d, ws.rows_c.data(), d, ws.gemm);
    k_nobias_.forward(kr, ws.tok_y.data(), d, ws.tok_yk.data(), d, ws.gemm);
    v_nobias_.forward(kr, ws.tok_y.data(), d, ws.tok_yv.data(), d, ws.gemm);
    const int k_off = 2 * hh, v_off = 2 * hh + d;
    for (int b = 0; b < bc; ++b) {
      // keys and values of S_tf: σ⁻¹·(frame product + position product) + constant, plus B·(Y·W)
      const float* yk = ws.tok_yk.data() + static_cast<Idx>(b) * nk * d;
      const float* yv = ws.tok_yv.data() + static_cast<Idx>(b) * nk * d;
      for (int tau = 0; tau < t; ++tau) {
        const Frame f = frame_at(tau, b);
        const Entry e = slot(tau, b);
        for (int i = 0; i < m; ++i) {
          const Idx row = static_cast<Idx>(tau) * m + i;
          float* __restrict kk = ws.kv_k.data() + row * d;
          float* __restrict vv = ws.kv_v.data() + row * d;
          const float* __restrict uk = f.u + static_cast<Idx>(i) * u_cols_ + k_off;
          const float* __restrict uv = f.u + static_cast<Idx>(i) * u_cols_ + v_off;
          const float* __restrict pk = pos_u_.data() + row * u_cols_ + k_off;
          const float* __restrict pv = pos_u_.data() + row * u_cols_ + v_off;
          const float *__restrict ck = k_c_.data(), *__restrict cv = v_c_.data();
          const float is = e.inv_sigma[i];
          const float* __restrict bi = e.bm + static_cast<Idx>(i) * nk;
          // in blocks of columns held in registers across the K token terms (one store per value):
          // 64 keys and 64 values in 8 AVX-512 registers (16 AVX2 ones: measured no slower than 32),
          // 32 + 32 in 16 of NEON's 32
#if defined(__AVX__)
          constexpr int kBlock = 64;
#else
          constexpr int kBlock = 32;
#endif
          int j0 = 0;
          for (; j0 + kBlock <= d; j0 += kBlock) {
            float ak[kBlock], av[kBlock];
            for (int j = 0; j < kBlock; ++j) ak[j] = is * (uk[j0 + j] + pk[j0 + j]) + ck[j0 + j];
            for (int j = 0; j < kBlock; ++j) av[j] = is * (uv[j0 + j] + pv[j0 + j]) + cv[j0 + j];
            for (int q = 0; q < nk; ++q) {
              const float bq = bi[q];
              const float* __restrict ykq = yk + static_cast<Idx>(q) * d + j0;
              const float* __restrict yvq = yv + static_cast<Idx>(q) * d + j0;
              for (int j = 0; j < kBlock; ++j) ak[j] += bq * ykq[j];
              for (int j = 0; j < kBlock; ++j) av[j] += bq * yvq[j];
            }
            std::copy_n(ak, kBlock, kk + j0);
            std::copy_n(av, kBlock, vv + j0);
          }
          for (int j = j0; j < d; ++j) {
            float ak = is * (uk[j] + pk[j]) + ck[j], av = is * (uv[j] + pv[j]) + cv[j];
            for (int q = 0; q < nk; ++q) {
              ak += bi[q] * yk[static_cast<Idx>(q) * d + j];
              av += bi[q] * yv[static_cast<Idx>(q) * d + j];
            }
            kk[j] = ak, vv[j] = av;
          }
        }
      }
      for (int h = 0; h < c.heads; ++h)
        attention_fused(m, l, hd, ws.rows_c.data() + static_cast<Idx>(b) * m * d + h * hd, d, ws.kv_k.data() + h * hd, d,
                        ws.kv_v.data() + h * hd, d, scale, ws.rows_d.data() + static_cast<Idx>(b) * m * d + h * hd, d,
                        ws.attn.data());
    }
    o_proj_.forward(rows, ws.rows_d.data(), d, ws.rows_b.data(), d, ws.gemm);
    add_inplace(u, ws.rows_b.data(), bm_rows * d);
  } else {
    const int td = t * d, side = c.state_side();
    for (int b = 0; b < bc; ++b)
      for (int tau = 0; tau < t; ++tau) {
        const Entry e = slot(tau, b);
        float* g = ws.grid.data() + static_cast<Idx>(b) * m * td + tau * d;
        for (int i = 0; i < m; ++i) std::copy_n(e.spos + static_cast<Idx>(i) * d, d, g + static_cast<Idx>(i) * td);
        gemm_nn(m, d, nk, e.bm, nk, ws.tok_y.data() + static_cast<Idx>(b) * nk * d, d, g, td, ws.small, 1.0f, 1.0f);
      }
    // 3×3 convolutions, zero padding 1, as nine shifted products per layer
    auto conv = [&](const float* in, int cin, const std::vector<PackedLinear>& taps, const std::vector<float>& bias,
                    float* out) {
      for (std::size_t row = 0; row < bm_rows; ++row) std::copy(bias.begin(), bias.end(), out + row * d);
      for (int dy = 0; dy < 3; ++dy)
        for (int dx = 0; dx < 3; ++dx) {
          for (int b = 0; b < bc; ++b)
            for (int i = 0; i < side; ++i)
              for (int j = 0; j < side; ++j) {
                float* dst = ws.shifted.data() + (static_cast<Idx>(b) * m + i * side + j) * cin;
                const int si = i + dy - 1, sj = j + dx - 1;
                if (si < 0 || si >= side || sj < 0 || sj >= side)
                  std::fill_n(dst, cin, 0.0f);
                else
                  std::copy_n(in + (static_cast<Idx>(b) * m + si * side + sj) * cin, cin, dst);
              }
          taps[static_cast<std::size_t>(dy * 3 + dx)].forward(rows, ws.shifted.data(), cin, out, d, ws.gemm, true);
        }
    };
    conv(ws.grid.data(), td, conv1_, w.conv1.bias, ws.rows_c.data());
    gelu_erf(ws.rows_c.data(), rows * d);
    conv(ws.rows_c.data(), d, conv2_, w.conv2.bias, ws.rows_d.data());
    for (std::size_t row = 0; row < bm_rows; ++row)
      for (int j = 0; j < d; ++j) u[row * d + j] = ws.grid[row * td + (t - 1) * d + j] + ws.rows_d[row * d + j];
  }

  // 9. head, residual to the newest state; the prediction becomes the newest state
  norm_rows(rows, d, u, w.head_ln, eps, ws.rows_b.data());
  head_.fc0.forward(rows, ws.rows_b.data(), d, ws.rows_h.data(), r, ws.gemm);
  gelu_erf(ws.rows_h.data(), rows * r);
  head_.fc2.forward(rows, ws.rows_h.data(), r, ws.rows_c.data(), d, ws.gemm);
  float* h = ws.rows_c.data();
  add_inplace(h, u, bm_rows * d);
  // the state: ŝ_{k+1} = ŝ_k + h·W_outᵀ + b_out now, or once at the end from Σ h
  const float* b_out = w.head_out.bias.data();
  if (every_step || k + 1 == horizon) {
    // h_sum holds steps 0..k-1 of this rollout only from k = 1 on; at k = 0 (horizon 1) it still
    // holds an earlier rollout's sum
    if (!every_step && k > 0) add_inplace(h, ws.h_sum.data(), bm_rows * d);
    head_out_.forward(rows, h, d, ws.state.data(), ds, ws.gemm, /*accumulate=*/true);
    const float steps = every_step ? 1.0f : static_cast<float>(horizon);
    for (std::size_t row = 0; row < bm_rows; ++row)
      for (int j = 0; j < ds; ++j) ws.state[row * ds + j] += steps * b_out[j];
  } else if (k == 0) {
    std::copy_n(h, bm_rows * d, ws.h_sum.begin());
  } else {
    add_inplace(ws.h_sum.data(), h, bm_rows * d);
  }
  // the new frame's projection from the newest one's, then its products, for the windows that follow
  if (k + 1 < horizon) {
    const Frame next = pred_frame(k + 1);
    for (int b = 0; b < bc; ++b) std::copy_n(frame_at(t - 1, b).xc, static_cast<Idx>(m) * d, next.xc + static_cast<Idx>(b) * m * d);
    x_next_.forward(rows, h, d, next.xc, d, ws.gemm, /*accumulate=*/true);  // += h·Wᵀ + c
    u_proj_.forward(rows, next.xc, d, next.u, u_cols_, ws.gemm);
  }
}

}  // namespace relnwm::engine
