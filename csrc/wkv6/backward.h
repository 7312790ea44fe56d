// The backward of the WKV5/WKV6 recurrence for one (batch, head) pair, in the notation of kernel.h.
//
// With g = dL/dy and, on entry, D = dL/dS_final:
//  1. Forward scan recomputing S_{t-1}: dq_t = S_{t-1} g_t, dr_t = u k_t (v_t.g_t) + dq_t, du += r k (v.g).
//     S is kept transposed (value index first) so that dq accumulates along contiguous rows, without a
//     horizontal reduction per row.
//  2. Reverse scan with D = dL/dS_t: dk_t = u r_t (v_t.g_t) + D v_t, dv_t = (sum u r k) g_t + D^T k_t,
//     D <- diag(d_t) D + r_t g_t^T. The decay gradient dlog_t = dL/d(log d_t) = sum_j D_t (S_t - k_t v_t^T)
//     follows the recursion dlog_t = dlog_{t+1} + r_{t+1} dq_{t+1} - k_t (D_t v_t), started from
//     sum_j gS[i,j] S_final[i,j]: exact for any initial state and any final-state gradient.
#pragma once

#include <algorithm>
#include <cstdint>

#include "common/aligned_buffer.h"
#include "common/simd.h"
#include "wkv6/kernel.h"

namespace drwkv {
namespace wkv56 {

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

// ---- 1. forward scan ----------------------------------------------------------------------------
// One step over the transposed state ST (row j = column j of S): q = S_{t-1} g, and S <- diag(d) S + k v^T.
template <typename scalar_t, int NC>
inline void recompute_step(scalar_t* __restrict ST, const scalar_t* __restrict k, const scalar_t* __restrict v,
                           const scalar_t* __restrict g, const scalar_t* __restrict d, int64_t N,
                           scalar_t* __restrict q) {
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
}

// The whole forward scan: dq (sc.dq, one row per step), dr and du; leaves S_final transposed in sc.ST and
// the decays in sc.d, sc.ew for the reverse scan (v6: one row per step).
template <typename scalar_t, int NC, bool PER_TOKEN_DECAY>
void recompute_forward(const Inputs<scalar_t>& in, const scalar_t* __restrict gy, int64_t b, int64_t h,
                       const Grads<scalar_t>& out, const Scratch<scalar_t>& sc) {
  const int64_t N = NC > 0 ? NC : in.N;
  const int64_t T = in.T, H = in.H;
  const scalar_t* __restrict u = in.u + h * N;
  const scalar_t* __restrict S0 = in.state + (b * H + h) * N * N;
  scalar_t* __restrict ST = sc.ST;
  scalar_t* __restrict du = out.du_part;
  for (int64_t i = 0; i < N; ++i)
    for (int64_t j = 0; j < N; ++j) ST[j * N + i] = S0[i * N + j];
  for (int64_t i = 0; i < N; ++i) du[i] = 0;
  if (!PER_TOKEN_DECAY) decay_factors(in.w + h * N, sc.ew, sc.d, N);
  for (int64_t t = 0; t < T; ++t) {
    const int64_t off = token_offset(b, t, h, T, H, N);
    const scalar_t* __restrict r = in.r + off;
    const scalar_t* __restrict k = in.k + off;
    const scalar_t* __restrict v = in.v + off;
    const scalar_t* __restrict g = gy + off;
    scalar_t* __restrict q = sc.dq + t * N;
    if (PER_TOKEN_DECAY) decay_factors(in.w + off, sc.ew + t * N, sc.d + t * N, N);
    const scalar_t* __restrict d = PER_TOKEN_DECAY ? sc.d + t * N : sc.d;
    const scalar_t vg = dot(v, g, N);
    recompute_step<scalar_t, NC>(ST, k, v, g, d, N, q);
    scalar_t* __restrict dr = out.dr + off;
    for (int64_t i = 0; i < N; ++i) {
      dr[i] = u[i] * k[i] * vg + q[i];
      du[i] += r[i] * k[i] * vg;
    }
  }
}

// ---- 2. reverse scan ----------------------------------------------------------------------------
// The start of the decay gradient's recursion: acc[i] = sum_j gS[i,j] S_final[i,j], with ST = S_final
// transposed. The final state's gradient is often exactly zero (the state is not used), which makes this
// O(N^2) pass unnecessary.
template <typename scalar_t>
inline void final_state_term(const scalar_t* __restrict D, const scalar_t* __restrict ST, int64_t N,
                             scalar_t* __restrict acc) {
  for (int64_t i = 0; i < N; ++i) acc[i] = 0;
  if (std::any_of(D, D + N * N, [](scalar_t x) { return x != scalar_t(0); })) {
    for (int64_t j = 0; j < N; ++j) {
      const scalar_t* __restrict col = ST + j * N;  // S_final[:, j]
      for (int64_t i = 0; i < N; ++i) acc[i] += D[i * N + j] * col[i];
    }
  }
}

// One reverse step's inputs and outputs. dw is the step's (N) decay gradient for v6, unused for v5 (whose
// per-step dlog is summed into dwsum); D, acc and dwsum carry over from step to step.
template <typename scalar_t>
struct ReverseStep {
  const scalar_t *r, *k, *v, *g, *q, *d, *ew, *u;
  scalar_t vg, ruk;
  scalar_t *dk, *dv, *dw, *D, *acc, *dwsum;
};

// Rows in groups of V::lanes: each row's dot product D[i,:].v is left as a vector of partial sums and
// the group's partials are merged into one vector of V::lanes row sums (Simd::merge); the per-row scalar
// work (dk, dlog, dw) then runs vectorised over the group.
template <typename scalar_t, int NC, bool PER_TOKEN_DECAY>
inline void reverse_step_in_registers(const ReverseStep<scalar_t>& s, int64_t N) {
  using V = Simd<scalar_t>;
  constexpr int NV = NC / V::lanes;
  constexpr int G = V::lanes;
  const scalar_t* __restrict r = s.r;
  const scalar_t* __restrict k = s.k;
  const scalar_t* __restrict d = s.d;
  scalar_t* __restrict D = s.D;
  typename V::vec vv[NV], gv[NV], dvv[NV];
  for (int c = 0; c < NV; ++c) {
    vv[c] = V::load(s.v + c * V::lanes);
    gv[c] = V::load(s.g + c * V::lanes);
    dvv[c] = gv[c] * s.ruk;
  }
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
    const typename V::vec rr = V::load(r + i0), kk = V::load(k + i0), uu = V::load(s.u + i0);
    V::store(s.dk + i0, uu * rr * s.vg + dkv);
    const typename V::vec dlog = V::load(s.acc + i0) - kk * dkv;
    V::store(s.acc + i0, dlog + rr * V::load(s.q + i0));
    if (PER_TOKEN_DECAY)
      V::store(s.dw + i0, -(V::load(s.ew + i0) * dlog));
    else
      V::store(s.dwsum + i0, V::load(s.dwsum + i0) + dlog);
  }
  for (int c = 0; c < NV; ++c) V::store(s.dv + c * V::lanes, dvv[c]);
}

// The same step one row at a time, for head sizes known only at run time.
template <typename scalar_t, bool PER_TOKEN_DECAY>
inline void reverse_step_by_rows(const ReverseStep<scalar_t>& s, int64_t N) {
  const scalar_t* __restrict v = s.v;
  const scalar_t* __restrict g = s.g;
  scalar_t* __restrict dv = s.dv;
  scalar_t* __restrict acc = s.acc;
  for (int64_t j = 0; j < N; ++j) dv[j] = s.ruk * g[j];
  for (int64_t i = 0; i < N; ++i) {
    const scalar_t ri = s.r[i], ki = s.k[i], di = s.d[i];
    scalar_t* __restrict row = s.D + i * N;
    scalar_t dkv = 0;  // (D_t v_t)[i]
#pragma omp simd reduction(+ : dkv)
    for (int64_t j = 0; j < N; ++j) {
      const scalar_t x = row[j];
      dkv += x * v[j];
      dv[j] += ki * x;
      row[j] = di * x + ri * g[j];
    }
    s.dk[i] = s.u[i] * ri * s.vg + dkv;
    const scalar_t dlog = acc[i] - ki * dkv;
    acc[i] = dlog + ri * s.q[i];
    if (PER_TOKEN_DECAY)
      s.dw[i] = -s.ew[i] * dlog;
    else
      s.dwsum[i] += dlog;
  }
}

// The whole reverse scan: dk, dv, dw and, in out.D, the initial state's gradient.
template <typename scalar_t, int NC, bool PER_TOKEN_DECAY>
void reverse_scan(const Inputs<scalar_t>& in, const scalar_t* __restrict gy, int64_t b, int64_t h,
                  const Grads<scalar_t>& out, const Scratch<scalar_t>& sc) {
  const int64_t N = NC > 0 ? NC : in.N;
  const int64_t T = in.T, H = in.H;
  const scalar_t* __restrict u = in.u + h * N;
  final_state_term(out.D, sc.ST, N, sc.acc);
  for (int64_t i = 0; i < N; ++i) sc.dwsum[i] = 0;
  for (int64_t t = T - 1; t >= 0; --t) {
    const int64_t off = token_offset(b, t, h, T, H, N);
    ReverseStep<scalar_t> s;
    s.r = in.r + off;
    s.k = in.k + off;
    s.v = in.v + off;
    s.g = gy + off;
    s.q = sc.dq + t * N;
    s.d = PER_TOKEN_DECAY ? sc.d + t * N : sc.d;
    s.ew = PER_TOKEN_DECAY ? sc.ew + t * N : sc.ew;
    s.u = u;
    s.vg = dot(s.v, s.g, N);
    s.ruk = dot3(u, s.r, s.k, N);
    s.dk = out.dk + off;
    s.dv = out.dv + off;
    s.dw = PER_TOKEN_DECAY ? out.dw + off : nullptr;
    s.D = out.D;
    s.acc = sc.acc;
    s.dwsum = sc.dwsum;
    if constexpr (kRegisterRows<scalar_t, NC>)
      reverse_step_in_registers<scalar_t, NC, PER_TOKEN_DECAY>(s, N);
    else
      reverse_step_by_rows<scalar_t, PER_TOKEN_DECAY>(s, N);
  }
  if (!PER_TOKEN_DECAY)
    for (int64_t i = 0; i < N; ++i) out.dw[i] = -sc.ew[i] * sc.dwsum[i];
}

// Backward of pair (b, h): the forward scan, then the reverse scan (see the top of this file).
template <typename scalar_t, int NC, bool PER_TOKEN_DECAY>
void backward_pair(const Inputs<scalar_t>& in, const scalar_t* __restrict gy, int64_t b, int64_t h,
                   const Grads<scalar_t>& out, const Scratch<scalar_t>& sc) {
  recompute_forward<scalar_t, NC, PER_TOKEN_DECAY>(in, gy, b, h, out, sc);
  reverse_scan<scalar_t, NC, PER_TOKEN_DECAY>(in, gy, b, h, out, sc);
}

}  // namespace wkv56
}  // namespace drwkv
