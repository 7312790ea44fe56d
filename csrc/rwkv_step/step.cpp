// The fused recurrent step of a Decision-RWKV policy: one op per action for the whole model.
//
// At batch 1 an action is three tokens (a_{t-1}, R_t, s_t) through a few 128-wide layers: a few MFLOP,
// tens of microseconds of arithmetic. Run as ~30 PyTorch ops per layer it costs a millisecond, nearly all
// of it per-op dispatch. Here the embedding, every block's token shift, time mix (WKV4; WKV5/6 with
// GroupNorm and gate; v7's x070 mix with its low-rank maps, value residual and WKV7), channel mix, and the
// action head run in one C++ call on raw pointers, with the recurrent state updated in place.
//
// Weights are packed once (rwkv_pack) into one buffer: every matrix as (in, out), split into column blocks
// of 8 SIMD vectors stored one after another, so the matmul kernel streams each block row by row while the
// outputs of up to 3 token rows x 8 vectors stay in registers. The buffer's header records each parameter's
// version counter and storage pointer at packing; every step compares them and re-packs in place when the
// model was changed (an optimiser step, load_state_dict, an in-place edit).
//
// Every output element is computed by the same instructions in the same order whatever the number of
// threads (threads only split the work into whole tiles or whole (batch, head) pairs), so results do not
// depend on the thread count.
//
// This file holds the step itself (rwkv_step); the packed layout is in layout.h, packing in pack.cpp, the
// matmul in gemm.h.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

#include "common/aligned_buffer.h"
#include "common/simd.h"
#include "rwkv_step/gemm.h"
#include "rwkv_step/layout.h"
#include "rwkv_step/pack.h"
#include "rwkv_step/rwkv_step.h"
#include "wkv4/wkv4.h"
#include "wkv6/kernel.h"
#include "wkv7/kernel.h"

namespace drwkv {
namespace fused_step {
namespace {

// ----------------------------------------------------------------------------------------------------
// Row-wise pieces
// ----------------------------------------------------------------------------------------------------
template <typename T>
using ArrayMap = Eigen::Map<Eigen::Array<T, Eigen::Dynamic, 1>>;

template <typename T>
void sigmoid_in_place(T* p, int64_t n) {
  ArrayMap<T> a(p, n);
  a = T(1) / (T(1) + (-a).exp());
}

// x070's decay w = -softplus(-x) - 0.5 (softplus as torch's: the identity above 20), in place; scratch
// holds n values. log1p(exp(.)) runs as one vectorised pass first (Eigen's select is not vectorised).
template <typename T>
void soft_clamp_decay(T* p, T* scratch, int64_t n) {
  ArrayMap<T>(scratch, n) = (-ArrayMap<T>(p, n)).exp().log1p();
  for (int64_t i = 0; i < n; ++i) {
    const T z = -p[i];
    p[i] = -(z > T(20) ? z : scratch[i]) - T(0.5);
  }
}

template <typename T>
void tanh_in_place(T* p, int64_t n) {
  ArrayMap<T> a(p, n);
  a = a.tanh();
}

// Normalises n values of x into y: (x - mean) / sqrt(var + eps) * w + b (the biased variance, as
// LayerNorm and GroupNorm use).
template <typename T>
inline void normalise(const T* x, int64_t n, const T* w, const T* b, T eps, T* y) {
  T mean = 0;
  for (int64_t i = 0; i < n; ++i) mean += x[i];
  mean /= T(n);
  T var = 0;
  for (int64_t i = 0; i < n; ++i) var += (x[i] - mean) * (x[i] - mean);
  var /= T(n);
  const T rstd = T(1) / std::sqrt(var + eps);
  for (int64_t i = 0; i < n; ++i) y[i] = (x[i] - mean) * rstd * w[i] + b[i];
}

// The token before each row: row m = (b, j) of a batch of B rows of Tn tokens each follows row m - 1, or
// for j = 0 the token carried in the state (prev, row stride ld).
template <typename T>
inline const T* before(const T* rows, int64_t m, int64_t Tn, int64_t C, const T* prev, int64_t ld) {
  return m % Tn == 0 ? prev + (m / Tn) * ld : rows + (m - 1) * C;
}

// out[i] = s + (x - s) * mix[i] for n mixes over C channels of one row.
template <typename T>
inline void lerp(const T* x, const T* s, const T* mix, T* out, int64_t C) {
  for (int64_t c = 0; c < C; ++c) out[c] = s[c] + (x[c] - s[c]) * mix[c];
}

// ----------------------------------------------------------------------------------------------------
// Scratch: one aligned buffer per thread, grown on demand and reused across calls
// ----------------------------------------------------------------------------------------------------
template <typename T>
class Scratch {
 public:
  T* reserve(int64_t n) {
    if (n > capacity_) {
      buffer_ = std::make_unique<AlignedBuffer<T>>(n);
      capacity_ = n;
    }
    used_ = 0;
    return buffer_->data();
  }
  T* carve(int64_t n) {
    T* p = buffer_->data() + used_;
    used_ += AlignedBuffer<T>::round_up(n);
    TORCH_INTERNAL_ASSERT(used_ <= capacity_);
    return p;
  }

 private:
  std::unique_ptr<AlignedBuffer<T>> buffer_;
  int64_t capacity_ = 0, used_ = 0;
};

template <typename T>
int64_t padded(int64_t n) {
  return AlignedBuffer<T>::round_up(n);
}

// ----------------------------------------------------------------------------------------------------
// The step
// ----------------------------------------------------------------------------------------------------
template <typename T>
struct LayerState {
  T* att;  // (B, C), row stride att_ld: the time mix's last input
  int64_t att_ld;
  T* wkv;  // v4 (B, 3, C); v5/v6/v7 (B, H, N, N)
  T* ffn;  // (B, C), row stride ffn_ld: the channel mix's last input
  int64_t ffn_ld;
};

template <typename T>
struct StepInputs {
  int64_t B, Tn;
  const T* rtg;      // (B)
  const T* obs;      // (B, S)
  const int64_t* t;  // (B)
  const T* act;      // (B, A) or null
  const int64_t* act_t;
};

template <typename T>
class Step {
 public:
  Step(const Dims& d, const Layout& l, const T* P) : d_(d), l_(l), P_(P) {}

  void run(const StepInputs<T>& in, std::vector<LayerState<T>>& state, T* out) {
    const int64_t B = in.B, Tn = in.Tn, M = B * Tn, C = d_.C;
    thread_local Scratch<T> scratch;
    const int64_t wide = std::max<int64_t>({d_.F, 5 * d_.R, d_.D, d_.iclr_rank, d_.gate_rank, d_.value_rank, C});
    const int64_t pair = std::max(2 * padded<T>(d_.N), wkv7::forward_scratch(d_.N));
    scratch.reserve(15 * padded<T>(M * C) + 2 * padded<T>(M * wide) + padded<T>(pair));
    x_ = scratch.carve(M * C);
    xa_ = scratch.carve(M * C);
    for (auto& p : mixed_) p = scratch.carve(M * C);
    for (auto& p : proj_) p = scratch.carve(M * C);
    y_ = scratch.carve(M * C);
    tmp_ = scratch.carve(M * C);
    v_first_ = scratch.carve(M * C);
    wide_ = scratch.carve(M * wide);
    wide2_ = scratch.carve(M * wide);
    pair_ = scratch.carve(pair);
    ew_ = pair_;
    decay_ = pair_ + padded<T>(d_.N);
    B_ = B;
    Tn_ = Tn;
    embed(in);
    for (int64_t i = 0; i < d_.L; ++i) {
      const LayerLayout& y = l_.layers[i];
      const T* eps = P_ + l_.scalars + 3 + 3 * i;
      for (int64_t m = 0; m < M; ++m) normalise(x_ + m * C, C, P_ + y.ln1_w, P_ + y.ln1_b, eps[0], xa_ + m * C);
      if (d_.version == 4)
        time_mix4(y, state[i]);
      else if (d_.version == 7)
        time_mix7(y, state[i], eps[2], i == 0);
      else
        time_mix56(y, state[i], eps[2]);
      channel_mix(y, state[i], eps[1], i == d_.L - 1);
    }
    head(out);
  }

 private:
  const T* row_time(int64_t t) const { return P_ + l_.time + std::min(t, d_.E - 1) * d_.C; }

  void embed(const StepInputs<T>& in) {
    const int64_t C = d_.C, Tn = Tn_;
    const T *ret_w = P_ + l_.ret_w, *ret_b = P_ + l_.ret_b, *state_b = P_ + l_.state_b, *act_b = P_ + l_.act_b;
    // s_t = state_proj(s) + time, written straight into the last row of each batch element.
    matmul(in.obs, d_.S, B_, l_.state_in, P_, x_ + (Tn - 1) * C, Tn * C);
    if (in.act != nullptr) matmul(in.act, d_.A, B_, l_.act_in, P_, x_, Tn * C);
    for (int64_t b = 0; b < B_; ++b) {
      const T* time = row_time(in.t[b]);
      T* xr = x_ + (b * Tn + Tn - 2) * C;
      T* xs = xr + C;
      for (int64_t c = 0; c < C; ++c) {
        xr[c] = in.rtg[b] * ret_w[c] + ret_b[c] + time[c];
        xs[c] = xs[c] + state_b[c] + time[c];
      }
      if (in.act != nullptr) {
        const T* time_a = row_time(in.act_t[b]);
        T* xa = x_ + b * Tn * C;
        for (int64_t c = 0; c < C; ++c) xa[c] = xa[c] + act_b[c] + time_a[c];
      }
    }
    const T eps = P_[l_.scalars + 1];
    for (int64_t m = 0; m < B_ * Tn; ++m) normalise(x_ + m * C, C, P_ + l_.emb_w, P_ + l_.emb_b, eps, x_ + m * C);
  }

  // The mixed inputs of the n projections, (M, C) each, from xa and the carried previous token.
  void mix_inputs(const T* mix, int n, const LayerState<T>& s, T* const* dst) {
    const int64_t C = d_.C;
    for (int64_t m = 0; m < B_ * Tn_; ++m) {
      const T* prev = before(xa_, m, Tn_, C, s.att, s.att_ld);
      for (int i = 0; i < n; ++i) lerp(xa_ + m * C, prev, mix + i * C, dst[i] + m * C, C);
    }
  }

  void keep_last(const T* rows, T* dst, int64_t ld) {
    for (int64_t b = 0; b < B_; ++b) std::copy(rows + (b * Tn_ + Tn_ - 1) * d_.C, rows + (b * Tn_ + Tn_) * d_.C, dst + b * ld);
  }

  void add_output(const LayerLayout& y, const T* gated) {
    const int64_t M = B_ * Tn_, C = d_.C;
    matmul(gated, C, M, y.out, P_, tmp_, C);
    for (int64_t i = 0; i < M * C; ++i) x_[i] += tmp_[i];
  }

  void time_mix4(const LayerLayout& y, LayerState<T>& s) {
    const int64_t M = B_ * Tn_, C = d_.C;
    mix_inputs(P_ + y.mix, 3, s, mixed_);
    keep_last(xa_, s.att, s.att_ld);
    for (int j = 0; j < 3; ++j) matmul(mixed_[j], C, M, y.proj[j], P_, proj_[j], C);  // k, v, r
    at::parallel_for(0, B_, B_ * Tn_ * C >= (1 << 14) ? 1 : B_, [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        wkv4_scan_in_place(proj_[0] + b * Tn_ * C, proj_[1] + b * Tn_ * C, P_ + y.decay, P_ + y.first, Tn_, C,
                           s.wkv + b * 3 * C, y_ + b * Tn_ * C);
      }
    });
    sigmoid_in_place(proj_[2], M * C);
    for (int64_t i = 0; i < M * C; ++i) y_[i] *= proj_[2][i];
    add_output(y, y_);
  }

  // GroupNorm over each head of each token of y_, in place.
  void group_norm_heads(const LayerLayout& y, T eps) {
    const int64_t C = d_.C, H = d_.H, N = d_.N;
    for (int64_t m = 0; m < B_ * Tn_; ++m)
      for (int64_t h = 0; h < H; ++h) {
        const int64_t o = m * C + h * N;
        normalise(y_ + o, N, P_ + y.lnx_w + h * N, P_ + y.lnx_b + h * N, eps, y_ + o);
      }
  }

  void time_mix56(const LayerLayout& y, LayerState<T>& s, T gn_eps) {
    const int64_t M = B_ * Tn_, C = d_.C;
    const T* w = P_ + y.decay;  // v5: (H, N) for every token; v6: per token, computed below
    if (d_.version == 5) {
      mix_inputs(P_ + y.mix, 4, s, mixed_);
    } else {
      // Data-dependent mixes: mix_i - tanh(lerp(prev, x, mix_x) W1)_i W2_i, one rank-R branch each.
      const int64_t R = d_.R;
      T* shifted[1] = {tmp_};
      mix_inputs(P_ + y.mix_x, 1, s, shifted);
      matmul(tmp_, C, M, y.lora_a, P_, wide_, 5 * R);
      tanh_in_place(wide_, M * 5 * R);
      const T* mix = P_ + y.mix;
      for (int i = 0; i < 5; ++i) {
        matmul(wide_ + i * R, 5 * R, M, y.lora_b[i], P_, tmp_, C);
        for (int64_t m = 0; m < M; ++m) {
          const T* xm = xa_ + m * C;
          const T* prev = before(xa_, m, Tn_, C, s.att, s.att_ld);
          const T* lora = tmp_ + m * C;
          T* out = mixed_[i] + m * C;
          for (int64_t c = 0; c < C; ++c) out[c] = prev[c] + (xm[c] - prev[c]) * (mix[i * C + c] - lora[c]);
        }
      }
      // Decay: time_decay + tanh(xw D1) D2 (mixed_[0] is xw; r, k, v, g are mixed_[1..4]).
      matmul(mixed_[0], C, M, y.decay_a, P_, wide2_, d_.D);
      tanh_in_place(wide2_, M * d_.D);
      matmul(wide2_, d_.D, M, y.decay_b, P_, tmp_, C);
      for (int64_t m = 0; m < M; ++m)
        for (int64_t c = 0; c < C; ++c) tmp_[m * C + c] += w[c];
      w = tmp_;
    }
    T* const* rkvg = d_.version == 5 ? mixed_ : mixed_ + 1;
    keep_last(xa_, s.att, s.att_ld);
    for (int j = 0; j < 4; ++j) matmul(rkvg[j], C, M, y.proj[j], P_, proj_[j], C);
    wkv(s, w, P_ + y.first);
    group_norm_heads(y, gn_eps);
    // The SiLU gate.
    T* g = proj_[3];
    std::copy(g, g + M * C, wide2_);
    sigmoid_in_place(wide2_, M * C);
    for (int64_t i = 0; i < M * C; ++i) y_[i] *= g[i] * wide2_[i];
    add_output(y, y_);
  }

  // WKV5/WKV6 over every (batch, head) pair, the state updated in place.
  void wkv(LayerState<T>& s, const T* w, const T* u) {
    const int64_t C = d_.C, H = d_.H, N = d_.N, Tn = Tn_;
    const bool per_token = d_.version == 6;
    wkv56::dispatch_head_size(N, [&](auto nc) {
      constexpr int NC = decltype(nc)::value;
      auto pair = [&](int64_t p, T* ew, T* decay) {
        const int64_t b = p / H, h = p % H, o = b * Tn * C;
        const wkv56::Inputs<T> in{1, Tn, H, N, proj_[0] + o, proj_[1] + o, proj_[2] + o,
                                  per_token ? w + o : w, u, nullptr};
        T* S = s.wkv + p * N * N;
        if (per_token)
          wkv56::forward_pair<T, NC, true>(in, 0, h, y_ + o, S, ew, decay);
        else
          wkv56::forward_pair<T, NC, false>(in, 0, h, y_ + o, S, ew, decay);
      };
      const int64_t pairs = B_ * H;
      if (pairs == 1 || pairs * Tn * N * N < (int64_t(1) << 16) || at::get_num_threads() == 1) {
        for (int64_t p = 0; p < pairs; ++p) pair(p, ew_, decay_);
      } else {
        at::parallel_for(0, pairs, 1, [&](int64_t p0, int64_t p1) {
          AlignedBuffer<T> buf(2 * padded<T>(N));
          for (int64_t p = p0; p < p1; ++p) pair(p, buf.data(), buf.data() + padded<T>(N));
        });
      }
    });
  }

  // x070's time mix (drwkv/models/rwkv7.py: TimeMix7). Each mixed input's buffer is reused once it has
  // been read: xw's takes w, xv's the value-residual gate, xa's a, xg's g, and xr's and xk's the WKV7
  // vectors -kk and kk * a.
  void time_mix7(const LayerLayout& y, LayerState<T>& s, T gn_eps, bool first_layer) {
    const int64_t M = B_ * Tn_, C = d_.C;
    mix_inputs(P_ + y.mix, 6, s, mixed_);  // r, w, k, v, a, g
    keep_last(xa_, s.att, s.att_ld);
    T *xr = mixed_[0], *xw = mixed_[1], *xk = mixed_[2], *xv = mixed_[3], *xa = mixed_[4], *xg = mixed_[5];
    T *r = proj_[0], *k = proj_[1], *v = proj_[2];
    const T* inputs[3] = {xr, xk, xv};
    for (int j = 0; j < 3; ++j) matmul(inputs[j], C, M, y.proj[j], P_, proj_[j], C);
    // w = -softplus(-(w0 + tanh(xw W1) W2)) - 0.5 (softplus with torch's threshold of 20).
    low_rank(xw, y.decay_a, y.decay_b, tanh_in_place<T>, xw);
    add_rows(xw, P_ + y.decay);
    soft_clamp_decay(xw, wide2_, M * C);
    if (first_layer) {
      std::copy(v, v + M * C, v_first_);
    } else {  // v += (v_first - v) * sigmoid(v0 + xv V1 V2)
      low_rank(xv, y.value_a, y.value_b, no_activation, xv);
      add_rows(xv, P_ + y.value0);
      sigmoid_in_place(xv, M * C);
      for (int64_t i = 0; i < M * C; ++i) v[i] = v[i] + (v_first_[i] - v[i]) * xv[i];
    }
    low_rank(xa, y.iclr_a, y.iclr_b, no_activation, xa);  // a = sigmoid(a0 + xa A1 A2)
    add_rows(xa, P_ + y.iclr0);
    sigmoid_in_place(xa, M * C);
    low_rank(xg, y.gate_a, y.gate_b, sigmoid_in_place<T>, xg);  // g = sigmoid(xg G1) G2
    keys7(y, xa, xr, xk);
    wkv7_scan(s, xw, xr, xk);
    group_norm_heads(y, gn_eps);
    // ((y + (r . k . r_k) v) * g) per head, then the output projection.
    const int64_t H = d_.H, N = d_.N;
    const T* r_k = P_ + y.r_k;
    for (int64_t m = 0; m < M; ++m)
      for (int64_t h = 0; h < H; ++h) {
        const int64_t o = m * C + h * N;
        T bonus = 0;
        for (int64_t i = 0; i < N; ++i) bonus += r[o + i] * k[o + i] * r_k[h * N + i];
        for (int64_t j = 0; j < N; ++j) y_[o + j] = (y_[o + j] + bonus * v[o + j]) * xg[o + j];
      }
    add_output(y, y_);
  }

  static void no_activation(T*, int64_t) {}

  // out = act(x first) second for M rows: x (M, C), first (C, rank), second (rank, C); out may be x.
  template <typename Act>
  void low_rank(const T* x, const Mat& first, const Mat& second, Act act, T* out) {
    const int64_t M = B_ * Tn_;
    matmul(x, d_.C, M, first, P_, wide_, first.N);
    act(wide_, M * first.N);
    matmul(wide_, first.N, M, second, P_, out, d_.C);
  }

  // rows (M, C) += bias (C) on every row.
  void add_rows(T* rows, const T* bias) {
    const int64_t C = d_.C;
    for (int64_t m = 0; m < B_ * Tn_; ++m)
      for (int64_t c = 0; c < C; ++c) rows[m * C + c] += bias[c];
  }

  // The removal key kk = normalise_per_head(k * k_k) (F.normalize: divided by max(norm, 1e-12)), written as
  // the WKV7 vectors remove = -kk and write = kk * a; then k <- k * (1 + (a - 1) * k_a).
  void keys7(const LayerLayout& y, const T* a, T* remove, T* write) {
    const int64_t C = d_.C, H = d_.H, N = d_.N;
    T* k = proj_[1];
    const T *k_k = P_ + y.k_k, *k_a = P_ + y.k_a;
    for (int64_t m = 0; m < B_ * Tn_; ++m)
      for (int64_t h = 0; h < H; ++h) {
        const int64_t o = m * C + h * N;
        T sq = 0;
        for (int64_t i = 0; i < N; ++i) {
          const T kk = k[o + i] * k_k[h * N + i];
          sq += kk * kk;
        }
        const T norm = std::max(std::sqrt(sq), T(1e-12));
        for (int64_t i = 0; i < N; ++i) {
          const int64_t c = o + i;
          const T kk = k[c] * k_k[h * N + i] / norm;
          remove[c] = -kk;
          write[c] = kk * a[c];
          k[c] = k[c] * (T(1) + (a[c] - T(1)) * k_a[h * N + i]);
        }
      }
  }

  // WKV7 over every (batch, head) pair of r, k, v (proj_[0..2]) into y_, the state updated in place.
  void wkv7_scan(LayerState<T>& s, const T* w, const T* remove, const T* write) {
    const int64_t H = d_.H, N = d_.N;
    const wkv7::Inputs<T> in{B_, Tn_, H, N, proj_[0], w, proj_[1], proj_[2], remove, write, nullptr};
    wkv7::dispatch_head_size<T>(N, [&](auto lanes, auto nv) {
      using V = decltype(lanes);
      constexpr int NV = decltype(nv)::value;
      auto pair = [&](int64_t p, T* scratch) {
        wkv7::forward_pair<T, V, NV>(in, p / H, p % H, y_, s.wkv + p * N * N, scratch);
      };
      const int64_t pairs = B_ * H;
      if (pairs == 1 || pairs * Tn_ * N * N < (int64_t(1) << 16) || at::get_num_threads() == 1) {
        for (int64_t p = 0; p < pairs; ++p) pair(p, pair_);
      } else {
        at::parallel_for(0, pairs, 1, [&](int64_t p0, int64_t p1) {
          AlignedBuffer<T> buf(wkv7::forward_scratch(N));
          for (int64_t p = p0; p < p1; ++p) pair(p, buf.data());
        });
      }
    });
  }

  // sigmoid(r(xr)) * value(relu(key(xk))^2) (v7: value(relu(key(xk))^2), no receptance), added to x; in
  // the last layer only at each batch element's last token (the state token whose action is read; the
  // channel mix is token-local).
  void channel_mix(const LayerLayout& y, LayerState<T>& s, T eps, bool last_layer) {
    const int64_t M = B_ * Tn_, C = d_.C, F = d_.F;
    const bool gated = d_.version != 7;
    for (int64_t m = 0; m < M; ++m) normalise(x_ + m * C, C, P_ + y.ln2_w, P_ + y.ln2_b, eps, xa_ + m * C);
    const int64_t Q = last_layer ? B_ : M;
    auto row = [&](int64_t q) { return last_layer ? q * Tn_ + Tn_ - 1 : q; };
    const T* mix = P_ + y.ffn_mix;
    for (int64_t q = 0; q < Q; ++q) {
      const int64_t m = row(q);
      const T* prev = before(xa_, m, Tn_, C, s.ffn, s.ffn_ld);
      lerp(xa_ + m * C, prev, mix, mixed_[0] + q * C, C);
      if (gated) lerp(xa_ + m * C, prev, mix + C, mixed_[1] + q * C, C);
    }
    keep_last(xa_, s.ffn, s.ffn_ld);
    matmul(mixed_[0], C, Q, y.ffn_key, P_, wide_, F);
    for (int64_t i = 0; i < Q * F; ++i) {
      const T r = wide_[i] > T(0) ? wide_[i] : T(0);
      wide_[i] = r * r;
    }
    matmul(wide_, F, Q, y.ffn_value, P_, proj_[0], C);
    if (gated) {
      matmul(mixed_[1], C, Q, y.ffn_rec, P_, proj_[1], C);
      sigmoid_in_place(proj_[1], Q * C);
    }
    for (int64_t q = 0; q < Q; ++q) {
      T* xm = x_ + row(q) * C;
      if (gated) {
        for (int64_t c = 0; c < C; ++c) xm[c] += proj_[1][q * C + c] * proj_[0][q * C + c];
      } else {
        for (int64_t c = 0; c < C; ++c) xm[c] += proj_[0][q * C + c];
      }
    }
  }

  void head(T* out) {
    const int64_t C = d_.C, A = d_.A;
    const T eps = P_[l_.scalars + 2], max_action = P_[l_.scalars];
    for (int64_t b = 0; b < B_; ++b)
      normalise(x_ + (b * Tn_ + Tn_ - 1) * C, C, P_ + l_.head_w, P_ + l_.head_b, eps, tmp_ + b * C);
    matmul(tmp_, C, B_, l_.head, P_, out, A);
    const T* bias = P_ + l_.out_b;
    for (int64_t b = 0; b < B_; ++b)
      for (int64_t a = 0; a < A; ++a) out[b * A + a] = std::tanh(out[b * A + a] + bias[a]) * max_action;
  }

  const Dims& d_;
  const Layout& l_;
  const T* P_;
  int64_t B_ = 0, Tn_ = 0;
  T *x_, *xa_, *y_, *tmp_, *v_first_, *wide_, *wide2_, *pair_, *ew_, *decay_;
  T* mixed_[6];
  T* proj_[4];
};

// ----------------------------------------------------------------------------------------------------
// Argument checks
// ----------------------------------------------------------------------------------------------------
struct Header {
  at::ScalarType dtype;
  Dims dims;
  int64_t n_params;
};

Header read_header(const at::Tensor& packed) {
  TORCH_CHECK_VALUE(packed.defined() && packed.device().is_cpu() && packed.scalar_type() == at::kByte &&
                        packed.dim() == 1 && packed.is_contiguous() && packed.numel() >= kFixedWords * 8,
                    "rwkv_step: packed must be the 1-D uint8 buffer rwkv_pack returns");
  const int64_t* h = reinterpret_cast<const int64_t*>(packed.data_ptr());
  TORCH_CHECK_VALUE(h[0] == kMagic, "rwkv_step: packed is not a buffer from rwkv_pack");
  std::vector<int64_t> dims(h + 2, h + 2 + kNumDims);
  return {h[1] == 0 ? at::kFloat : at::kDouble, dims_from(dims), h[2 + kNumDims]};
}

at::Tensor as_int64(const char* name, const at::Tensor& t, int64_t B) {
  TORCH_CHECK_TYPE(t.scalar_type() == at::kLong || t.scalar_type() == at::kInt,
                   "step: ", name, " must be an integer tensor (int64), got ", t.scalar_type());
  TORCH_CHECK_VALUE(t.dim() == 1 && t.size(0) == B, "step: ", name, " must be (B,) with B=", B, ", got ", t.sizes());
  at::Tensor out = t.to(at::kLong).contiguous();
  const int64_t* p = out.data_ptr<int64_t>();
  for (int64_t b = 0; b < B; ++b) TORCH_CHECK_VALUE(p[b] >= 0, "step: ", name, " must be >= 0, got minimum ", *std::min_element(p, p + B));
  return out;
}

template <typename T>
bool finite(const T* p, int64_t n) {
  for (int64_t i = 0; i < n; ++i)
    if (!std::isfinite(p[i])) return false;
  return true;
}

// Re-packs if any parameter changed since packing (its version counter moves on every in-place update;
// its storage pointer changes when its data is replaced).
void repack_if_changed(at::TensorList params, const Header& h, uint8_t* base) {
  const int64_t* signature = reinterpret_cast<const int64_t*>(base) + kFixedWords;
  for (size_t i = 0; i < params.size(); ++i) {
    if (signature[2 * i] != version_of(params[i]) || signature[2 * i + 1] != pointer_of(params[i])) {
      AT_DISPATCH_FLOATING_TYPES(h.dtype, "rwkv_pack", [&] { pack_into<scalar_t>(params, h.dims, base); });
      break;
    }
  }
}

// The step's inputs after their checks: contiguous, timesteps as int64; act and act_t undefined when no
// action is pending.
struct CheckedInputs {
  int64_t B;
  at::Tensor obs, rtg, t, act, act_t;
};

CheckedInputs check_inputs(const Header& h, const at::Tensor& returns_to_go, const at::Tensor& obs,
                           const at::Tensor& timesteps, const std::optional<at::Tensor>& actions,
                           const std::optional<at::Tensor>& action_timesteps) {
  const Dims& d = h.dims;
  TORCH_CHECK_VALUE(obs.dim() == 2 && obs.size(1) == d.S, "step: states must be (B, ", d.S, "), got ", obs.sizes());
  const int64_t B = obs.size(0);
  TORCH_CHECK_VALUE(returns_to_go.sizes() == c10::IntArrayRef({B}) || returns_to_go.sizes() == c10::IntArrayRef({B, 1}),
                    "step: returns_to_go must be (B,) with B=", B, ", got ", returns_to_go.sizes());
  TORCH_CHECK_VALUE(actions.has_value() == action_timesteps.has_value(),
                    "rwkv_step: actions and action_timesteps go together");
  for (const at::Tensor* t : {&obs, &returns_to_go}) {
    TORCH_CHECK_TYPE(t->scalar_type() == h.dtype && t->device().is_cpu(), "step: inputs must be CPU ", h.dtype,
                     " tensors like the model, got ", t->scalar_type(), " on ", t->device());
  }
  CheckedInputs in{B, at::Tensor(), at::Tensor(), as_int64("timesteps", timesteps, B), at::Tensor(), at::Tensor()};
  if (actions.has_value()) {
    in.act = actions->contiguous();
    TORCH_CHECK_VALUE(in.act.sizes() == c10::IntArrayRef({B, d.A}), "push_action: actions must be (B, ", d.A,
                      ") with B=", B, ", got ", in.act.sizes());
    TORCH_CHECK_TYPE(in.act.scalar_type() == h.dtype, "push_action: actions must be ", h.dtype, ", got ",
                     in.act.scalar_type());
    in.act_t = as_int64("action timesteps", *action_timesteps, B);
  }
  in.obs = obs.contiguous();
  in.rtg = returns_to_go.contiguous();
  return in;
}

// The state: (att_prev (B,C), wkv, ffn_prev (B,C)) per layer.
void check_state(at::TensorList state, const Header& h, int64_t B) {
  const Dims& d = h.dims;
  TORCH_CHECK_VALUE(static_cast<int64_t>(state.size()) == 3 * d.L, "rwkv_step: the state must hold 3 tensors per layer (",
                    3 * d.L, "), got ", state.size());
  const std::vector<int64_t> wkv_shape =
      d.version == 4 ? std::vector<int64_t>{B, 3, d.C} : std::vector<int64_t>{B, d.H, d.N, d.N};
  for (int64_t i = 0; i < d.L; ++i) {
    for (int j = 0; j < 3; ++j) {
      const at::Tensor& s = state[3 * i + j];
      TORCH_CHECK_TYPE(s.scalar_type() == h.dtype && s.device().is_cpu(), "step: state tensors must be CPU ", h.dtype,
                       ", got ", s.scalar_type());
      if (j == 1) {
        TORCH_CHECK_VALUE(s.sizes() == c10::IntArrayRef(wkv_shape) && s.is_contiguous(), "step: layer ", i,
                          "'s WKV state must be a contiguous ", c10::IntArrayRef(wkv_shape), ", got ", s.sizes(),
                          " (a state from another model or batch size?)");
      } else {
        TORCH_CHECK_VALUE(s.dim() == 2 && s.size(0) == B && s.size(1) == d.C && s.stride(1) == 1, "step: layer ", i,
                          "'s token-shift state must be (", B, ", ", d.C, "), got ", s.sizes(),
                          " (a state from another model or batch size?)");
      }
    }
  }
}

// Runs the step in dtype T on checked inputs.
template <typename T>
void run_step(const Header& h, const uint8_t* base, at::TensorList state, const CheckedInputs& c, T* out) {
  const Dims& d = h.dims;
  TORCH_CHECK_VALUE(finite(c.obs.data_ptr<T>(), c.obs.numel()), "step: states contain NaN or inf");
  TORCH_CHECK_VALUE(finite(c.rtg.data_ptr<T>(), c.rtg.numel()), "step: returns_to_go contain NaN or inf");
  if (c.act.defined()) TORCH_CHECK_VALUE(finite(c.act.data_ptr<T>(), c.act.numel()), "push_action: actions contain NaN or inf");
  const Layout l = make_layout(d, lanes_of<T>());
  const T* P = reinterpret_cast<const T*>(base + data_offset_bytes(h.n_params));
  std::vector<LayerState<T>> layers;
  for (int64_t i = 0; i < d.L; ++i) {
    const at::Tensor &a = state[3 * i], &w = state[3 * i + 1], &f = state[3 * i + 2];
    layers.push_back({a.data_ptr<T>(), a.stride(0), w.data_ptr<T>(), f.data_ptr<T>(), f.stride(0)});
  }
  const StepInputs<T> in{c.B, c.act.defined() ? 3 : 2, c.rtg.data_ptr<T>(), c.obs.data_ptr<T>(),
                         c.t.data_ptr<int64_t>(), c.act.defined() ? c.act.data_ptr<T>() : nullptr,
                         c.act.defined() ? c.act_t.data_ptr<int64_t>() : nullptr};
  Step<T>(d, l, P).run(in, layers, out);
}

}  // namespace
}  // namespace fused_step

using namespace fused_step;

at::Tensor rwkv_step(at::TensorList params, const at::Tensor& packed, at::TensorList state,
                     const at::Tensor& returns_to_go, const at::Tensor& observations, const at::Tensor& timesteps,
                     const std::optional<at::Tensor>& actions, const std::optional<at::Tensor>& action_timesteps) {
  const Header h = read_header(packed);
  TORCH_CHECK_VALUE(static_cast<int64_t>(params.size()) == h.n_params, "rwkv_step: got ", params.size(),
                    " parameters, the buffer was packed from ", h.n_params);
  check_params("rwkv_step", params, h.dtype);
  uint8_t* base = packed.data_ptr<uint8_t>();
  repack_if_changed(params, h, base);
  const CheckedInputs in = check_inputs(h, returns_to_go, observations, timesteps, actions, action_timesteps);
  check_state(state, h, in.B);
  at::Tensor out = at::empty({in.B, h.dims.A}, observations.options());
  if (in.B == 0) return out;
  AT_DISPATCH_FLOATING_TYPES(h.dtype, "rwkv_step", [&] { run_step<scalar_t>(h, base, state, in, out.data_ptr<scalar_t>()); });
  return out;
}

}  // namespace drwkv
