#include "engine/world_model_rollout.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>

#include "engine/kernels.hpp"

namespace relnwm::engine {

namespace {

using Idx = std::ptrdiff_t;

PackedLinear pack(const WorldModelWeights::Linear& l, int out, int in, bool with_bias = true) {
  return PackedLinear(l.weight, with_bias ? std::span<const float>(l.bias) : std::span<const float>(), out, in);
}

// The [out, in] matrix of one tap (dy, dx) of a PyTorch conv weight [out, in, 3, 3].
PackedLinear conv_tap(const WorldModelWeights::Linear& l, int out, int in, int dy, int dx) {
  std::vector<float> w(static_cast<std::size_t>(out) * in);
  for (int o = 0; o < out; ++o)
    for (int c = 0; c < in; ++c) w[static_cast<std::size_t>(o) * in + c] = l.weight[((static_cast<std::size_t>(o) * in + c) * 3 + dy) * 3 + dx];
  return PackedLinear(w, {}, out, in);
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

WorldModelRollout::WorldModelRollout(const WorldModel& model, const RolloutOptions& options)
    : model_(model), opt_(options) {
  const WorldModelConfig& c = model.config();
  const WorldModelWeights& w = model.weights();
  if (opt_.max_candidates < 1 || opt_.horizon < 1 || opt_.chunk < 1 || opt_.threads < 1)
    throw Error("WorldModelRollout: max_candidates, horizon, chunk and threads must be >= 1");
  opt_.chunk = std::min(opt_.chunk, opt_.max_candidates);
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, k = c.tokens, l = c.sequence();
  const int hh = c.tl_hidden, r = c.hidden(), dz = c.action_dim, p = c.action_part(), f2 = 2 * c.frequencies;
  const int bc = opt_.chunk;
  const bool cross = c.history_block == HistoryBlock::cross_attention;

  // pack every Linear layer once
  in_proj_ = pack(w.input_proj, d, ds);
  for (int i = 0; i < 3; ++i) act_[i] = {pack(w.action[i].fc0, p, f2), pack(w.action[i].fc2, p, p)};
  tl_ = {pack(w.tl_mlp.fc0, hh, d), pack(w.tl_mlp.fc2, k, hh)};
  tf_ = {pack(w.tf_mlp.fc0, hh, d), pack(w.tf_mlp.fc2, k, hh)};
  if (c.action_fusion == ActionFusion::film)
    film_ = pack(w.film, 2 * d, dz);
  else
    concat_ = pack(w.concat, d, d + dz);
  for (const auto& b : w.blocks)
    blocks_.push_back({pack(b.qkv, 3 * d, d), pack(b.proj, d, d), {pack(b.mlp.fc0, r, d), pack(b.mlp.fc2, d, r)}});
  if (cross) {
    q_proj_ = pack(w.q_proj, d, d);
    k_proj_ = pack(w.k_proj, d, d);
    v_proj_ = pack(w.v_proj, d, d);
    k_nobias_ = pack(w.k_proj, d, d, false);
    v_nobias_ = pack(w.v_proj, d, d, false);
    o_proj_ = pack(w.o_proj, d, d);
  } else {
    for (int dy = 0; dy < 3; ++dy)
      for (int dx = 0; dx < 3; ++dx) {
        conv1_.push_back(conv_tap(w.conv1, d, t * d, dy, dx));
        conv2_.push_back(conv_tap(w.conv2, d, d, dy, dx));
      }
  }
  head_ = {pack(w.head_mlp.fc0, r, d), pack(w.head_mlp.fc2, d, r)};
  head_out_ = pack(w.head_out, ds, d);

  // buffers, sized once
  const std::size_t e1 = static_cast<std::size_t>(m) * (3 * d + 2 * k);  // one frame's Entry
  obs_x_.assign(static_cast<std::size_t>(t) * m * d, 0.0f);
  obs_.assign(static_cast<std::size_t>(t) * t * e1, 0.0f);
  obs_last_.assign(static_cast<std::size_t>(m) * ds, 0.0f);
  pred_x_.assign(static_cast<std::size_t>(t) * bc * m * d, 0.0f);
  pred_.assign(static_cast<std::size_t>(t) * bc * e1, 0.0f);
  state_.assign(static_cast<std::size_t>(bc) * m * ds, 0.0f);
  final_.assign(static_cast<std::size_t>(opt_.max_candidates) * m * ds, 0.0f);
  const std::size_t rows = static_cast<std::size_t>(bc) * m, wide = std::max(d, ds);
  for (auto* b : {&rows_a_, &rows_b_, &rows_c_, &rows_d_}) b->assign(rows * wide, 0.0f);
  rows_h_.assign(rows * std::max(r, hh), 0.0f);
  const std::size_t toks = static_cast<std::size_t>(bc) * k;
  for (auto* b : {&tok_, &tok_n_, &tok_att_, &tok_y_, &tok_yk_, &tok_yv_}) b->assign(toks * d, 0.0f);
  tok_qkv_.assign(toks * 3 * d, 0.0f);
  tok_h_.assign(toks * r, 0.0f);
  z_.assign(static_cast<std::size_t>(bc) * dz, 0.0f);
  enc_.assign(static_cast<std::size_t>(bc) * f2, 0.0f);
  act_h_.assign(static_cast<std::size_t>(bc) * p, 0.0f);
  film_out_.assign(static_cast<std::size_t>(bc) * 2 * d, 0.0f);
  cat_.assign(toks * (d + dz), 0.0f);
  const std::size_t nt = static_cast<std::size_t>(opt_.threads);
  at_.assign(nt * k * l, 0.0f);
  kv_k_.assign(nt * l * d, 0.0f);
  kv_v_.assign(nt * l * d, 0.0f);
  scores_.assign(nt * std::max(m * l, k * k), 0.0f);
  if (!cross) {
    grid_.assign(rows * t * d, 0.0f);
    shifted_.assign(rows * t * d, 0.0f);
  }

  // scratch for every product shape
  scratch_.resize(opt_.threads);
  auto res = [&](int rows_, const PackedLinear& pl) {
    if (pl.n() > 0) PackedLinear::reserve(rows_, pl.n(), pl.k(), scratch_);
  };
  for (int n_rows : {m, bc * m}) {
    res(n_rows, in_proj_);
    res(n_rows, tl_.fc0), res(n_rows, tl_.fc2), res(n_rows, tf_.fc0), res(n_rows, tf_.fc2);
    res(n_rows, k_proj_), res(n_rows, v_proj_);
  }
  for (const auto& a : act_) res(bc, a.fc0), res(bc, a.fc2);
  res(bc, film_), res(bc * k, concat_);
  for (const auto& b : blocks_) res(bc * k, b.qkv), res(bc * k, b.proj), res(bc * k, b.mlp.fc0), res(bc * k, b.mlp.fc2);
  res(bc * k, k_nobias_), res(bc * k, v_nobias_), res(bc * m, q_proj_), res(bc * m, o_proj_);
  for (const auto& cv : conv1_) res(bc * m, cv);
  for (const auto& cv : conv2_) res(bc * m, cv);
  res(bc * m, head_.fc0), res(bc * m, head_.fc2), res(bc * m, head_out_);
  const int hd = c.head_dim();
  small_.resize(opt_.threads);
  for (auto& s : small_) {
    s.reserve(k, d, m);
    s.reserve(k, d, k);
    s.reserve(m, d, k);
    s.reserve(k, k, hd);
    s.reserve(k, hd, k);
    s.reserve(m, l, hd);
    s.reserve(m, hd, l);
  }
}

template <class Fn>
void WorldModelRollout::for_candidates(int bc, Fn&& fn) {
  const int threads = std::min(opt_.threads, bc);
  if (threads <= 1) {
    for (int b = 0; b < bc; ++b) fn(b, 0);
    return;
  }
#pragma omp parallel for num_threads(threads) schedule(static)
  for (int b = 0; b < bc; ++b) fn(b, omp_get_thread_num());
}

WorldModelRollout::Entry WorldModelRollout::obs_entry(int j, int tau) const {
  const WorldModelConfig& c = model_.config();
  const std::size_t m = c.state_tokens(), d = c.dim, k = c.tokens, e1 = m * (3 * d + 2 * k);
  float* base = const_cast<float*>(obs_.data()) + (static_cast<std::size_t>(j) * c.history + tau) * e1;
  return {base, base + m * d, base + m * d + m * k, base + m * d + 2 * m * k, base + 2 * m * d + 2 * m * k};
}

WorldModelRollout::Entry WorldModelRollout::pred_entry(int tau) const {
  const WorldModelConfig& c = model_.config();
  const std::size_t n = static_cast<std::size_t>(opt_.chunk) * c.state_tokens(), d = c.dim, k = c.tokens;
  float* base = const_cast<float*>(pred_.data()) + static_cast<std::size_t>(tau) * n * (3 * d + 2 * k);
  return {base, base + n * d, base + n * d + n * k, base + n * d + 2 * n * k, base + 2 * n * d + 2 * n * k};
}

void WorldModelRollout::make_entries(const float* x, int n, int tau, const Entry& e) {
  const WorldModelConfig& c = model_.config();
  const WorldModelWeights& w = model_.weights();
  const int m = c.state_tokens(), d = c.dim, k = c.tokens, hh = c.tl_hidden, rows = n * m;
  const float eps = c.layer_norm_eps;
  float* xin = rows_a_.data();
  for (int r = 0; r < rows; ++r)
    for (int j = 0; j < d; ++j)
      xin[static_cast<Idx>(r) * d + j] = x[static_cast<Idx>(r) * d + j] + w.pos_time[static_cast<std::size_t>(tau) * d + j] +
                                         w.pos_space[static_cast<std::size_t>(r % m) * d + j];
  norm_rows(rows, d, xin, w.ln_pos, eps, e.spos);
  norm_rows(rows, d, e.spos, w.tl_ln, eps, rows_b_.data());
  tl_.fc0.forward(rows, rows_b_.data(), d, rows_h_.data(), hh, scratch_);
  gelu_erf(rows_h_.data(), rows * hh);
  tl_.fc2.forward(rows, rows_h_.data(), hh, e.tl, k, scratch_);
  norm_rows(rows, d, e.spos, w.tf_ln, eps, rows_b_.data());
  tf_.fc0.forward(rows, rows_b_.data(), d, rows_h_.data(), hh, scratch_);
  gelu_erf(rows_h_.data(), rows * hh);
  tf_.fc2.forward(rows, rows_h_.data(), hh, e.bm, k, scratch_);
  sigmoid_inplace(e.bm, static_cast<std::size_t>(rows) * k);
  if (c.history_block == HistoryBlock::cross_attention) {
    k_proj_.forward(rows, e.spos, d, e.sk, d, scratch_);
    v_proj_.forward(rows, e.spos, d, e.sv, d, scratch_);
  }
}

void WorldModelRollout::observe(std::span<const float> history) {
  const WorldModelConfig& c = model_.config();
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim;
  if (history.size() != static_cast<std::size_t>(t) * m * ds)
    throw Error("WorldModelRollout::observe: history holds " + std::to_string(history.size()) +
                " values, expected [T=" + std::to_string(t) + ", M=" + std::to_string(m) + ", Ds=" + std::to_string(ds) + "]");
  for (int j = 0; j < t; ++j) {
    float* xj = obs_x_.data() + static_cast<Idx>(j) * m * d;
    in_proj_.forward(m, history.data() + static_cast<Idx>(j) * m * ds, ds, xj, d, scratch_);
    for (int tau = 0; tau <= j; ++tau) make_entries(xj, 1, tau, obs_entry(j, tau));
  }
  std::copy(history.end() - static_cast<Idx>(m) * ds, history.end(), obs_last_.begin());
  observed_ = true;
}

void WorldModelRollout::rollout(std::span<const float> actions, int candidates, int horizon,
                                std::span<const float> goal, std::span<float> energies) {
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

  for (int b0 = 0; b0 < candidates; b0 += opt_.chunk) {
    const int bc = std::min(opt_.chunk, candidates - b0);
    for (int b = 0; b < bc; ++b) std::copy(obs_last_.begin(), obs_last_.end(), state_.begin() + static_cast<Idx>(b) * m * ds);
    for (int k = 0; k < horizon; ++k) {
      step(k, bc, actions, horizon, b0);
      if (!score) continue;
      // energy of this step: 1 − mean over tokens of cos(ŝ, g)
      for (int b = 0; b < bc; ++b) {
        double sum = 0;
        for (int i = 0; i < m; ++i) {
          const float* s = state_.data() + (static_cast<Idx>(b) * m + i) * ds;
          const float* g = goal.data() + static_cast<Idx>(i) * ds;
          double dot = 0, ns = 0, ng = 0;
          for (int j = 0; j < ds; ++j) {
            dot += static_cast<double>(s[j]) * g[j];
            ns += static_cast<double>(s[j]) * s[j];
            ng += static_cast<double>(g[j]) * g[j];
          }
          sum += dot / std::max(std::sqrt(ns * ng), 1e-8);
        }
        energies[static_cast<std::size_t>(b0 + b) * horizon + k] = static_cast<float>(1.0 - sum / m);
      }
    }
    std::copy_n(state_.begin(), static_cast<Idx>(bc) * m * ds, final_.begin() + static_cast<Idx>(b0) * m * ds);
  }
}

std::span<const float> WorldModelRollout::final_state(int b) const {
  const std::size_t n = static_cast<std::size_t>(model_.config().state_tokens()) * model_.config().state_dim;
  RELNWM_DEMAND(b >= 0 && b < opt_.max_candidates);
  return {final_.data() + b * n, n};
}

void WorldModelRollout::step(int k, int bc, std::span<const float> actions, int horizon, int b0) {
  const WorldModelConfig& c = model_.config();
  const WorldModelWeights& w = model_.weights();
  const int t = c.history, m = c.state_tokens(), ds = c.state_dim, d = c.dim, nk = c.tokens, l = c.sequence();
  const int r = c.hidden(), dz = c.action_dim, p = c.action_part(), nf = c.frequencies, hd = c.head_dim();
  const float eps = c.layer_norm_eps, scale = 1.0f / std::sqrt(static_cast<float>(hd));
  const std::size_t bm_rows = static_cast<std::size_t>(bc) * m, bk_rows = static_cast<std::size_t>(bc) * nk;

  // the window: position τ holds frame k + τ of (observed 0..T-1, predicted 1..H); predicted frames
  // derive their τ-dependent rows now, from their cached projections
  for (int tau = 0; tau < t; ++tau)
    if (k + tau >= t) {
      const int pf = k + tau - t + 1;
      make_entries(pred_x_.data() + static_cast<Idx>(pf % t) * bm_rows * d, bc, tau, pred_entry(tau));
    }
  // Entry rows of candidate b at position τ
  auto slot = [&](int tau, int b) {
    if (k + tau < t) return obs_entry(k + tau, tau);
    Entry e = pred_entry(tau);
    const Idx o = static_cast<Idx>(b) * m;
    return Entry{e.spos + o * d, e.tl + o * nk, e.bm + o * nk, e.sk + o * d, e.sv + o * d};
  };

  // 3. action embedding z [bc, Dz]
  const auto& omegas = model_.omegas();
  for (int i = 0; i < 3; ++i) {
    for (int b = 0; b < bc; ++b) {
      const float v = actions[(static_cast<std::size_t>(b0 + b) * horizon + k) * 3 + i];
      for (int q = 0; q < nf; ++q) {
        enc_[static_cast<std::size_t>(b) * 2 * nf + q] = std::sin(omegas[q] * v);
        enc_[static_cast<std::size_t>(b) * 2 * nf + nf + q] = std::cos(omegas[q] * v);
      }
    }
    act_[i].fc0.forward(bc, enc_.data(), 2 * nf, act_h_.data(), p, scratch_);
    silu_inplace(act_h_.data(), static_cast<std::size_t>(bc) * p);
    act_[i].fc2.forward(bc, act_h_.data(), p, z_.data() + i * p, dz, scratch_);
  }

  // 4. TokenLearner: softmax over all L positions per token; S_tl = Aᵀ·S_pos
  for_candidates(bc, [&](int b, int th) {
    float* at = at_.data() + static_cast<Idx>(th) * nk * l;
    for (int tau = 0; tau < t; ++tau) {
      const Entry e = slot(tau, b);
      for (int i = 0; i < m; ++i)
        for (int q = 0; q < nk; ++q) at[static_cast<std::size_t>(q) * l + tau * m + i] = e.tl[static_cast<Idx>(i) * nk + q];
    }
    softmax_rows(nk, l, at, l);
    for (int tau = 0; tau < t; ++tau)
      gemm_nn(nk, d, m, at + tau * m, l, slot(tau, b).spos, d, tok_.data() + static_cast<Idx>(b) * nk * d, d, small_[th],
              1.0f, tau > 0 ? 1.0f : 0.0f);
  });

  // 5. action fusion
  if (c.action_fusion == ActionFusion::film) {
    film_.forward(bc, z_.data(), dz, film_out_.data(), 2 * d, scratch_);
    for (int b = 0; b < bc; ++b) {
      const float* gb = film_out_.data() + static_cast<Idx>(b) * 2 * d;
      for (int q = 0; q < nk; ++q) {
        float* row = tok_.data() + (static_cast<Idx>(b) * nk + q) * d;
        for (int j = 0; j < d; ++j) row[j] = (1.0f + gb[j]) * row[j] + gb[d + j];
      }
    }
  } else {
    for (int b = 0; b < bc; ++b)
      for (int q = 0; q < nk; ++q) {
        float* row = cat_.data() + (static_cast<Idx>(b) * nk + q) * (d + dz);
        std::copy_n(tok_.data() + (static_cast<Idx>(b) * nk + q) * d, d, row);
        std::copy_n(z_.data() + static_cast<Idx>(b) * dz, dz, row + d);
      }
    concat_.forward(static_cast<int>(bk_rows), cat_.data(), d + dz, tok_.data(), d, scratch_);
  }

  // 6. pre-LN transformer on the K tokens of every candidate
  const int kr = static_cast<int>(bk_rows);
  for (std::size_t bi = 0; bi < blocks_.size(); ++bi) {
    const Block& blk = blocks_[bi];
    const auto& wb = w.blocks[bi];
    norm_rows(kr, d, tok_.data(), wb.ln1, eps, tok_n_.data());
    blk.qkv.forward(kr, tok_n_.data(), d, tok_qkv_.data(), 3 * d, scratch_);
    for_candidates(bc, [&](int b, int th) {
      for (int h = 0; h < c.heads; ++h) {
        const float* q = tok_qkv_.data() + static_cast<Idx>(b) * nk * 3 * d + h * hd;
        attention_head(nk, hd, q, q + d, q + 2 * d, 3 * d, scale, tok_att_.data() + static_cast<Idx>(b) * nk * d + h * hd, d,
                       scores_.data() + static_cast<Idx>(th) * (scores_.size() / opt_.threads), small_[th]);
      }
    });
    blk.proj.forward(kr, tok_att_.data(), d, tok_n_.data(), d, scratch_);
    add_inplace(tok_.data(), tok_n_.data(), bk_rows * d);
    norm_rows(kr, d, tok_.data(), wb.ln2, eps, tok_n_.data());
    blk.mlp.fc0.forward(kr, tok_n_.data(), d, tok_h_.data(), r, scratch_);
    gelu_erf(tok_h_.data(), kr * r);
    blk.mlp.fc2.forward(kr, tok_h_.data(), r, tok_n_.data(), d, scratch_);
    add_inplace(tok_.data(), tok_n_.data(), bk_rows * d);
  }

  // 7. TokenFuser: Y = LN_mix2(Mix(LN_mix1(S_at))) per candidate, Mix over the token axis
  norm_rows(kr, d, tok_.data(), w.mix_ln1, eps, tok_n_.data());
  for_candidates(bc, [&](int b, int th) {
    float* y = tok_y_.data() + static_cast<Idx>(b) * nk * d;
    gemm_nn(nk, d, nk, w.mix.weight.data(), nk, tok_n_.data() + static_cast<Idx>(b) * nk * d, d, y, d, small_[th]);
    for (int q = 0; q < nk; ++q)
      for (int j = 0; j < d; ++j) y[static_cast<Idx>(q) * d + j] += w.mix.bias[q];
  });
  norm_rows(kr, d, tok_y_.data(), w.mix_ln2, eps, tok_y_.data());

  // 8. the newest frame reads the history: S_tf = S_pos + B·Y, row by row of the window
  float* u = rows_a_.data();
  if (c.history_block == HistoryBlock::cross_attention) {
    for_candidates(bc, [&](int b, int th) {
      const Entry e = slot(t - 1, b);
      float* q = u + static_cast<Idx>(b) * m * d;
      std::copy_n(e.spos, static_cast<Idx>(m) * d, q);
      gemm_nn(m, d, nk, e.bm, nk, tok_y_.data() + static_cast<Idx>(b) * nk * d, d, q, d, small_[th], 1.0f, 1.0f);
    });
    norm_rows(static_cast<int>(bm_rows), d, u, w.ln_q, eps, rows_b_.data());
    q_proj_.forward(static_cast<int>(bm_rows), rows_b_.data(), d, rows_c_.data(), d, scratch_);
    k_nobias_.forward(kr, tok_y_.data(), d, tok_yk_.data(), d, scratch_);
    v_nobias_.forward(kr, tok_y_.data(), d, tok_yv_.data(), d, scratch_);
    for_candidates(bc, [&](int b, int th) {
      // keys and values of S_tf: S_pos·W (+ bias), cached, plus B·(Y·W) of this candidate
      float* kv_k = kv_k_.data() + static_cast<Idx>(th) * l * d;
      float* kv_v = kv_v_.data() + static_cast<Idx>(th) * l * d;
      GemmScratch& g = small_[th];
      for (int tau = 0; tau < t; ++tau) {
        const Entry e = slot(tau, b);
        float* kk = kv_k + static_cast<Idx>(tau) * m * d;
        float* vv = kv_v + static_cast<Idx>(tau) * m * d;
        std::copy_n(e.sk, static_cast<Idx>(m) * d, kk);
        std::copy_n(e.sv, static_cast<Idx>(m) * d, vv);
        gemm_nn(m, d, nk, e.bm, nk, tok_yk_.data() + static_cast<Idx>(b) * nk * d, d, kk, d, g, 1.0f, 1.0f);
        gemm_nn(m, d, nk, e.bm, nk, tok_yv_.data() + static_cast<Idx>(b) * nk * d, d, vv, d, g, 1.0f, 1.0f);
      }
      for (int h = 0; h < c.heads; ++h)
        attention(m, l, hd, rows_c_.data() + static_cast<Idx>(b) * m * d + h * hd, d, kv_k + h * hd, d, kv_v + h * hd, d,
                  scale, rows_d_.data() + static_cast<Idx>(b) * m * d + h * hd, d,
                  scores_.data() + static_cast<Idx>(th) * (scores_.size() / opt_.threads), g);
    });
    o_proj_.forward(static_cast<int>(bm_rows), rows_d_.data(), d, rows_b_.data(), d, scratch_);
    add_inplace(u, rows_b_.data(), bm_rows * d);
  } else {
    const int td = t * d, side = c.state_side();
    for_candidates(bc, [&](int b, int th) {
      for (int tau = 0; tau < t; ++tau) {
        const Entry e = slot(tau, b);
        float* g = grid_.data() + static_cast<Idx>(b) * m * td + tau * d;
        for (int i = 0; i < m; ++i) std::copy_n(e.spos + static_cast<Idx>(i) * d, d, g + static_cast<Idx>(i) * td);
        gemm_nn(m, d, nk, e.bm, nk, tok_y_.data() + static_cast<Idx>(b) * nk * d, d, g, td, small_[th], 1.0f, 1.0f);
      }
    });
    // 3×3 convolutions, zero padding 1, as nine shifted products per layer
    auto conv = [&](const float* in, int cin, const std::vector<PackedLinear>& taps, const std::vector<float>& bias,
                    float* out) {
      for (std::size_t row = 0; row < bm_rows; ++row) std::copy(bias.begin(), bias.end(), out + row * d);
      for (int dy = 0; dy < 3; ++dy)
        for (int dx = 0; dx < 3; ++dx) {
          for (int b = 0; b < bc; ++b)
            for (int i = 0; i < side; ++i)
              for (int j = 0; j < side; ++j) {
                float* dst = shifted_.data() + (static_cast<Idx>(b) * m + i * side + j) * cin;
                const int si = i + dy - 1, sj = j + dx - 1;
                if (si < 0 || si >= side || sj < 0 || sj >= side)
                  std::fill_n(dst, cin, 0.0f);
                else
                  std::copy_n(in + (static_cast<Idx>(b) * m + si * side + sj) * cin, cin, dst);
              }
          taps[static_cast<std::size_t>(dy * 3 + dx)].forward(static_cast<int>(bm_rows), shifted_.data(), cin, out, d,
                                                              scratch_, true);
        }
    };
    conv(grid_.data(), td, conv1_, w.conv1.bias, rows_c_.data());
    gelu_erf(rows_c_.data(), static_cast<int>(bm_rows) * d);
    conv(rows_c_.data(), d, conv2_, w.conv2.bias, rows_d_.data());
    for (std::size_t row = 0; row < bm_rows; ++row)
      for (int j = 0; j < d; ++j)
        u[row * d + j] = grid_[row * td + (t - 1) * d + j] + rows_d_[row * d + j];
  }

  // 9. head, residual to the newest state; the prediction becomes the newest state
  norm_rows(static_cast<int>(bm_rows), d, u, w.head_ln, eps, rows_b_.data());
  head_.fc0.forward(static_cast<int>(bm_rows), rows_b_.data(), d, rows_h_.data(), r, scratch_);
  gelu_erf(rows_h_.data(), static_cast<int>(bm_rows) * r);
  head_.fc2.forward(static_cast<int>(bm_rows), rows_h_.data(), r, rows_c_.data(), d, scratch_);
  add_inplace(rows_c_.data(), u, bm_rows * d);
  head_out_.forward(static_cast<int>(bm_rows), rows_c_.data(), d, rows_d_.data(), ds, scratch_);
  add_inplace(state_.data(), rows_d_.data(), bm_rows * ds);
  // the new frame's projection, once, for the windows that follow
  if (k + 1 < horizon)
    in_proj_.forward(static_cast<int>(bm_rows), state_.data(), ds, pred_x_.data() + static_cast<Idx>((k + 1) % t) * bm_rows * d,
                     d, scratch_);
}

}  // namespace relnwm::engine
