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

#include "common/aligned_buffer.h"
#include "common/simd.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <type_traits>
#include <utility>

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

// sum_i a[i] b[i] and sum_i a[i] b[i] c[i], vectorised (a serial chain of N dependent adds would
// cost more latency than a whole row pass).
template <typename scalar_t>
inline scalar_t dot(const scalar_t* __restrict a, const scalar_t* __restrict b, int64_t n) {
  scalar_t s = 0;
#pragma omp simd reduction(+ : s)
  for (int64_t i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}
template <typename scalar_t>
inline scalar_t dot3(const scalar_t* __restrict a, const scalar_t* __restrict b, const scalar_t* __restrict c,
                     int64_t n) {
  scalar_t s = 0;
#pragma omp simd reduction(+ : s)
  for (int64_t i = 0; i < n; ++i) s += a[i] * b[i] * c[i];
  return s;
}

// Head sizes that get the register-blocked loops: NC a multiple of the vector width with at most 8
// vectors per row (more would spill registers).
template <typename scalar_t, int NC>
constexpr bool kRegisterRows = NC > 0 && NC % Simd<scalar_t>::lanes == 0 && NC / Simd<scalar_t>::lanes <= 8;

// Calls f(std::integral_constant<int, NC>) with NC = N if N is one of the head sizes compiled as a
// constant (the row loops then unroll into registers), else NC = 0 (head size known at run time).
template <typename F>
void dispatch_head_size(int64_t N, F&& f) {
  switch (N) {
    case 64: f(std::integral_constant<int, 64>{}); break;
    case 32: f(std::integral_constant<int, 32>{}); break;
    case 128: f(std::integral_constant<int, 128>{}); break;
    default: f(std::integral_constant<int, 0>{}); break;
  }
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
    const scalar_t ruk = dot3(r, u, k, N);
    if constexpr (kRegisterRows<scalar_t, NC>) {
      // y and v stay in registers for the whole pass over S.
      using V = Simd<scalar_t>;
      constexpr int NV = NC / V::lanes;
      typename V::vec vv[NV], yv[NV];
      for (int c = 0; c < NV; ++c) {
        vv[c] = V::load(v + c * V::lanes);
        yv[c] = vv[c] * ruk;
      }
      for (int64_t i = 0; i < N; ++i) {
        const typename V::vec ri = V::splat(r[i]), ki = V::splat(k[i]), di = V::splat(d[i]);
        scalar_t* row = S + i * N;
#pragma GCC unroll 8
        for (int c = 0; c < NV; ++c) {
          const typename V::vec x = V::load(row + c * V::lanes);
          yv[c] += ri * x;
          V::store(row + c * V::lanes, di * x + ki * vv[c]);
        }
      }
      for (int c = 0; c < NV; ++c) V::store(yt + c * V::lanes, yv[c]);
      continue;
    }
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

// Runs row_update(i) for rows i0 .. i0+R-1 (each returns a vector of partial sums of one row) and merges
// the results pairwise into a vector holding R rows' partials, lanes / R per row.
template <typename V, int R, typename RowUpdate>
inline typename V::vec reduce_rows(RowUpdate& row_update, int64_t i0) {
  if constexpr (R == 1) {
    return row_update(i0);
  } else {
    const typename V::vec a = reduce_rows<V, R / 2>(row_update, i0);
    const typename V::vec b = reduce_rows<V, R / 2>(row_update, i0 + R / 2);
    return V::template merge<R / 2>(a, b);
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

// Per-thread scratch of the backward: ST (N*N, the recomputed state, transposed), dq (T*N), the decays
// d and exp(w) (T*N each: one row per step for v6, only the first row used for v5), and two vectors
// of N, carved out of one aligned buffer.
template <typename scalar_t>
struct Scratch {
  scalar_t* ST;
  scalar_t* dq;
  scalar_t* ew;
  scalar_t* d;
  scalar_t* acc;
  scalar_t* dwsum;

  static int64_t size(int64_t T, int64_t N) {
    using A = AlignedBuffer<scalar_t>;
    return A::round_up(N * N) + 3 * A::round_up(std::max<int64_t>(T, 1) * N) + 2 * A::round_up(N);
  }
  static Scratch carve(scalar_t* base, int64_t T, int64_t N) {
    using A = AlignedBuffer<scalar_t>;
    const int64_t nn = A::round_up(N * N), tn = A::round_up(std::max<int64_t>(T, 1) * N), n = A::round_up(N);
    return {base, base + nn, base + nn + tn, base + nn + 2 * tn, base + nn + 3 * tn, base + nn + 3 * tn + n};
  }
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
  scalar_t* __restrict acc = sc.acc;
  scalar_t* __restrict du = out.du_part;
  scalar_t* __restrict D = out.D;

  // ---- 1. forward scan --------------------------------------------------------------------------
  for (int64_t i = 0; i < N; ++i)
    for (int64_t j = 0; j < N; ++j) ST[j * N + i] = S0[i * N + j];
  for (int64_t i = 0; i < N; ++i) du[i] = 0;
  // The decays are computed once here and kept for the reverse scan (v6: one row per step).
  if (!PER_TOKEN_DECAY) decay_factors(in.w + h * N, sc.ew, sc.d, N);
  for (int64_t t = 0; t < T; ++t) {
    const int64_t off = token_offset(b, t, h, T, H, N);
    const scalar_t* __restrict r = in.r + off;
    const scalar_t* __restrict k = in.k + off;
    const scalar_t* __restrict v = in.v + off;
    const scalar_t* __restrict g = gy + off;
    scalar_t* __restrict q = dq + t * N;
    if (PER_TOKEN_DECAY) decay_factors(in.w + off, sc.ew + t * N, sc.d + t * N, N);
    const scalar_t* __restrict d = PER_TOKEN_DECAY ? sc.d + t * N : sc.d;
    const scalar_t vg = dot(v, g, N);
    if constexpr (kRegisterRows<scalar_t, NC>) {
      // dq, d and k stay in registers for the whole pass over S^T.
      using V = Simd<scalar_t>;
      constexpr int NV = NC / V::lanes;
      typename V::vec qv[NV], dv[NV], kv[NV];
      for (int c = 0; c < NV; ++c) {
        qv[c] = typename V::vec{};
        dv[c] = V::load(d + c * V::lanes);
        kv[c] = V::load(k + c * V::lanes);
      }
      for (int64_t j = 0; j < N; ++j) {
        const typename V::vec gj = V::splat(g[j]), vj = V::splat(v[j]);
        scalar_t* col = ST + j * N;
#pragma GCC unroll 8
        for (int c = 0; c < NV; ++c) {
          const typename V::vec x = V::load(col + c * V::lanes);
          qv[c] += gj * x;
          V::store(col + c * V::lanes, dv[c] * x + vj * kv[c]);
        }
      }
      for (int c = 0; c < NV; ++c) V::store(q + c * V::lanes, qv[c]);
    } else {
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
    }
    scalar_t* __restrict dr = out.dr + off;
    for (int64_t i = 0; i < N; ++i) {
      dr[i] = u[i] * k[i] * vg + q[i];
      du[i] += r[i] * k[i] * vg;
    }
  }

  // ---- 2. reverse scan --------------------------------------------------------------------------
  // acc[i] starts as sum_j gS[i,j] S_final[i,j]; ST now holds S_final transposed. The final state's
  // gradient is often exactly zero (the state is not used), which makes this O(N^2) pass unnecessary.
  for (int64_t i = 0; i < N; ++i) acc[i] = 0;
  if (std::any_of(D, D + N * N, [](scalar_t x) { return x != scalar_t(0); })) {
    for (int64_t j = 0; j < N; ++j) {
      const scalar_t* __restrict col = ST + j * N;  // S_final[:, j]
      for (int64_t i = 0; i < N; ++i) acc[i] += D[i * N + j] * col[i];
    }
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
    const scalar_t* __restrict d = PER_TOKEN_DECAY ? sc.d + t * N : sc.d;
    const scalar_t* __restrict ew = PER_TOKEN_DECAY ? sc.ew + t * N : sc.ew;
    const scalar_t vg = dot(v, g, N), ruk = dot3(u, r, k, N);
    scalar_t* __restrict dv = out.dv + off;
    scalar_t* __restrict dk = out.dk + off;
    using V = Simd<scalar_t>;
    constexpr int NV = kRegisterRows<scalar_t, NC> ? NC / V::lanes : 1;
    typename V::vec vv[NV], gv[NV], dvv[NV];  // used by the register-blocked path only
    if constexpr (kRegisterRows<scalar_t, NC>) {
      for (int c = 0; c < NV; ++c) {
        vv[c] = V::load(v + c * V::lanes);
        gv[c] = V::load(g + c * V::lanes);
        dvv[c] = gv[c] * ruk;
      }
    } else {
      for (int64_t j = 0; j < N; ++j) dv[j] = ruk * g[j];
    }
    if constexpr (kRegisterRows<scalar_t, NC>) {
      // Rows in groups of V::lanes: each row's dot product D[i,:].v is left as a vector of partial sums
      // and the group's partials are merged into one vector of V::lanes row sums (Simd::merge); the
      // per-row scalar work (dk, dlog, dw) then runs vectorised over the group.
      constexpr int G = V::lanes;
      for (int64_t i0 = 0; i0 < N; i0 += G) {
        auto row_update = [&](int64_t i) {
          const typename V::vec rs = V::splat(r[i]), ks = V::splat(k[i]), ds = V::splat(d[i]);
          scalar_t* row = D + i * N;
          typename V::vec a = typename V::vec{};
#pragma GCC unroll 8
          for (int c = 0; c < NV; ++c) {
            const typename V::vec x = V::load(row + c * V::lanes);
            a += x * vv[c];
            dvv[c] += ks * x;
            V::store(row + c * V::lanes, ds * x + rs * gv[c]);
          }
          return a;
        };
        const typename V::vec dkv = reduce_rows<V, G>(row_update, i0);
        const typename V::vec rr = V::load(r + i0), kk = V::load(k + i0), uu = V::load(u + i0);
        V::store(dk + i0, uu * rr * vg + dkv);
        const typename V::vec dlog = V::load(acc + i0) - kk * dkv;
        V::store(acc + i0, dlog + rr * V::load(q + i0));
        if (PER_TOKEN_DECAY)
          V::store(out.dw + off + i0, -(V::load(ew + i0) * dlog));
        else
          V::store(dwsum + i0, V::load(dwsum + i0) + dlog);
      }
      for (int c = 0; c < NV; ++c) V::store(dv + c * V::lanes, dvv[c]);
      continue;
    }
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
    for (int64_t i = 0; i < N; ++i) out.dw[i] = -sc.ew[i] * dwsum[i];
}

}  // namespace wkv56
}  // namespace drwkv
