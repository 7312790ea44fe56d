// The WKV5/WKV6 recurrences for one (batch, head) pair: forward scan, and the backward's forward
// (recompute) and reverse scans. WKV5 is WKV6 with one decay vector per head for every step, so both are
// one template (PER_TOKEN_DECAY). The N x N state S of a pair (key index i first, value index j second)
// stays in L1 for the whole sequence; the inner loops run over contiguous rows so that they vectorise
// (compile-time N lets the compiler unroll a row into a few SIMD registers).
//
//   y_t[j] = sum_i r_t[i] (u[i] k_t[i] v_t[j] + S[i,j]),   S[i,j] <- d_t[i] S[i,j] + k_t[i] v_t[j],
//   d_t = exp(-exp(w_t)).
#pragma once

#include <Eigen/Core>

#include <cmath>
#include <cstdint>

namespace drwkv {
namespace wkv56 {

// Pointers into contiguous tensors of one call. r, k, v, w (v6), y and the per-token gradients are
// (B,T,H,N); u and w (v5) are (H,N); states are (B,H,N,N).
template <typename scalar_t>
struct Inputs {
  int64_t B, T, H, N;
  const scalar_t* r;
  const scalar_t* k;
  const scalar_t* v;
  const scalar_t* w;
  const scalar_t* u;
  const scalar_t* state;
};

template <typename scalar_t>
using ArrayMap = Eigen::Map<Eigen::Array<scalar_t, Eigen::Dynamic, 1>>;
template <typename scalar_t>
using ConstArrayMap = Eigen::Map<const Eigen::Array<scalar_t, Eigen::Dynamic, 1>>;

// ew = exp(w) and d = exp(-exp(w)) for one step's N decays (Eigen's vectorised exp). A NaN in w gives a
// NaN decay: Eigen's exp clamps its argument, which could turn NaN into a number, so NaN is restored.
template <typename scalar_t>
inline void decay_factors(const scalar_t* w, scalar_t* ew, scalar_t* d, int64_t n) {
  ConstArrayMap<scalar_t> wm(w, n);
  ArrayMap<scalar_t> ewm(ew, n), dm(d, n);
  ewm = wm.exp();
  dm = (-ewm).exp();
  dm = wm.isNaN().select(wm, dm);
}

// Offset of token (b, t, head h, index 0) in a (B,T,H,N) tensor.
inline int64_t token_offset(int64_t b, int64_t t, int64_t h, int64_t T, int64_t H, int64_t N) {
  return ((b * T + t) * H + h) * N;
}

// Forward scan of pair (b, h). S holds the initial state on entry and the final state on exit.
// Scratch: ew, d of N each.
template <typename scalar_t, int NC, bool PER_TOKEN_DECAY>
void forward_pair(const Inputs<scalar_t>& in, int64_t b, int64_t h, scalar_t* __restrict y,
                  scalar_t* __restrict S, scalar_t* __restrict ew, scalar_t* __restrict d) {
  const int64_t N = NC > 0 ? NC : in.N;
  const int64_t T = in.T, H = in.H;
  const scalar_t* __restrict u = in.u + h * N;
  if (!PER_TOKEN_DECAY) decay_factors(in.w + h * N, ew, d, N);
  for (int64_t t = 0; t < T; ++t) {
    const int64_t off = token_offset(b, t, h, T, H, N);
    const scalar_t* __restrict r = in.r + off;
    const scalar_t* __restrict k = in.k + off;
    const scalar_t* __restrict v = in.v + off;
    scalar_t* __restrict yt = y + off;
    if (PER_TOKEN_DECAY) decay_factors(in.w + off, ew, d, N);
    // The bonus term sum_i r[i] u[i] k[i] v[j] is one scalar times v.
    scalar_t ruk = 0;
    for (int64_t i = 0; i < N; ++i) ruk += r[i] * u[i] * k[i];
    for (int64_t j = 0; j < N; ++j) yt[j] = ruk * v[j];
    // One pass over S: read the old row into y, write the decayed and updated row.
    for (int64_t i = 0; i < N; ++i) {
      const scalar_t ri = r[i], ki = k[i], di = d[i];
      scalar_t* __restrict row = S + i * N;
#pragma omp simd
      for (int64_t j = 0; j < N; ++j) {
        const scalar_t s = row[j];
        yt[j] += ri * s;
        row[j] = di * s + ki * v[j];
      }
    }
  }
}

// Gradient outputs of one pair's backward. dr, dk, dv are (B,T,H,N); dw is (B,T,H,N) for v6 and, for v5,
// the pair's partial sum over t (N values); du_part is the pair's partial sum (N); D holds grad_state on
// entry and the initial state's gradient on exit.
template <typename scalar_t>
struct Grads {
  scalar_t* dr;
  scalar_t* dk;
  scalar_t* dv;
  scalar_t* dw;
  scalar_t* du_part;
  scalar_t* D;
};

// Per-thread scratch: ST (N*N, the recomputed state, transposed), dq (T*N), and 4 vectors of N.
template <typename scalar_t>
struct Scratch {
  scalar_t* ST;
  scalar_t* dq;
  scalar_t* ew;
  scalar_t* d;
  scalar_t* acc;
  scalar_t* dwsum;
};

// Backward of pair (b, h), with g = dL/dy and, on entry, D = dL/dS_final.
//  1. Forward scan recomputing S_{t-1}: dq_t = S_{t-1} g_t, dr_t = u k_t (v_t.g_t) + dq_t, du += r k (v.g).
//     S is kept transposed (value index first) so that dq accumulates along contiguous rows, without a
//     horizontal reduction per row.
//  2. Reverse scan with D = dL/dS_t: dk_t = u r_t (v_t.g_t) + D v_t, dv_t = (sum u r k) g_t + D^T k_t,
//     D <- diag(d_t) D + r_t g_t^T. The decay gradient dlog_t = dL/d(log d_t) = sum_j D_t (S_t - k_t v_t^T)
//     follows the recursion dlog_t = dlog_{t+1} + r_{t+1} dq_{t+1} - k_t (D_t v_t), started from
//     sum_j gS[i,j] S_final[i,j]: exact for any initial state and any final-state gradient.
template <typename scalar_t, int NC, bool PER_TOKEN_DECAY>
void backward_pair(const Inputs<scalar_t>& in, const scalar_t* __restrict gy, int64_t b, int64_t h,
                   const Grads<scalar_t>& out, const Scratch<scalar_t>& sc) {
  const int64_t N = NC > 0 ? NC : in.N;
  const int64_t T = in.T, H = in.H;
  const scalar_t* __restrict u = in.u + h * N;
  const scalar_t* __restrict S0 = in.state + (b * H + h) * N * N;
  scalar_t* __restrict ST = sc.ST;
  scalar_t* __restrict dq = sc.dq;
  scalar_t* __restrict ew = sc.ew;
  scalar_t* __restrict d = sc.d;
  scalar_t* __restrict acc = sc.acc;
  scalar_t* __restrict du = out.du_part;
  scalar_t* __restrict D = out.D;

  // ---- 1. forward scan --------------------------------------------------------------------------
  for (int64_t i = 0; i < N; ++i)
    for (int64_t j = 0; j < N; ++j) ST[j * N + i] = S0[i * N + j];
  for (int64_t i = 0; i < N; ++i) du[i] = 0;
  if (!PER_TOKEN_DECAY) decay_factors(in.w + h * N, ew, d, N);
  for (int64_t t = 0; t < T; ++t) {
    const int64_t off = token_offset(b, t, h, T, H, N);
    const scalar_t* __restrict r = in.r + off;
    const scalar_t* __restrict k = in.k + off;
    const scalar_t* __restrict v = in.v + off;
    const scalar_t* __restrict g = gy + off;
    scalar_t* __restrict q = dq + t * N;
    if (PER_TOKEN_DECAY) decay_factors(in.w + off, ew, d, N);
    scalar_t vg = 0;
    for (int64_t j = 0; j < N; ++j) vg += v[j] * g[j];
    for (int64_t i = 0; i < N; ++i) q[i] = 0;
    for (int64_t j = 0; j < N; ++j) {
      const scalar_t gj = g[j], vj = v[j];
      scalar_t* __restrict col = ST + j * N;  // S[:, j]
#pragma omp simd
      for (int64_t i = 0; i < N; ++i) {
        const scalar_t s = col[i];
        q[i] += gj * s;
        col[i] = d[i] * s + vj * k[i];
      }
    }
    scalar_t* __restrict dr = out.dr + off;
    for (int64_t i = 0; i < N; ++i) {
      dr[i] = u[i] * k[i] * vg + q[i];
      du[i] += r[i] * k[i] * vg;
    }
  }

  // ---- 2. reverse scan --------------------------------------------------------------------------
  // acc[i] starts as sum_j gS[i,j] S_final[i,j]; ST now holds S_final transposed.
  for (int64_t i = 0; i < N; ++i) {
    scalar_t s = 0;
    for (int64_t j = 0; j < N; ++j) s += D[i * N + j] * ST[j * N + i];
    acc[i] = s;
  }
  scalar_t* __restrict dwsum = sc.dwsum;
  for (int64_t i = 0; i < N; ++i) dwsum[i] = 0;
  for (int64_t t = T - 1; t >= 0; --t) {
    const int64_t off = token_offset(b, t, h, T, H, N);
    const scalar_t* __restrict r = in.r + off;
    const scalar_t* __restrict k = in.k + off;
    const scalar_t* __restrict v = in.v + off;
    const scalar_t* __restrict g = gy + off;
    const scalar_t* __restrict q = dq + t * N;
    if (PER_TOKEN_DECAY) decay_factors(in.w + off, ew, d, N);
    scalar_t vg = 0, ruk = 0;
    for (int64_t j = 0; j < N; ++j) vg += v[j] * g[j];
    for (int64_t i = 0; i < N; ++i) ruk += u[i] * r[i] * k[i];
    scalar_t* __restrict dv = out.dv + off;
    scalar_t* __restrict dk = out.dk + off;
    for (int64_t j = 0; j < N; ++j) dv[j] = ruk * g[j];
    for (int64_t i = 0; i < N; ++i) {
      const scalar_t ri = r[i], ki = k[i], di = d[i];
      scalar_t* __restrict row = D + i * N;
      scalar_t dkv = 0;  // (D_t v_t)[i]
#pragma omp simd reduction(+ : dkv)
      for (int64_t j = 0; j < N; ++j) {
        const scalar_t x = row[j];
        dkv += x * v[j];
        dv[j] += ki * x;
        row[j] = di * x + ri * g[j];
      }
      dk[i] = u[i] * ri * vg + dkv;
      const scalar_t dlog = acc[i] - ki * dkv;
      acc[i] = dlog + ri * q[i];
      if (PER_TOKEN_DECAY)
        out.dw[off + i] = -ew[i] * dlog;
      else
        dwsum[i] += dlog;
    }
  }
  if (!PER_TOKEN_DECAY)
    for (int64_t i = 0; i < N; ++i) out.dw[i] = -ew[i] * dwsum[i];
}

}  // namespace wkv56
}  // namespace drwkv
