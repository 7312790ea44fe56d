// The WKV7 recurrence for one (batch, head) pair: the forward scan, and the backward's checkpoint,
// recompute and reverse scans. Per head, with decay factors d_t in (0, 1] (the caller passes
// d = exp(-exp(w)); the kernel never divides by it):
//
//   S_t = (diag(d_t) + b_t a_t^T) S_{t-1} + k_t v_t^T,   y_t = S_t^T r_t,
//
// S is N x N. The forward keeps it key-first (row i = key index, as the op's state layout): a row update
// S[i,:] = d[i] S[i,:] + b[i] sa + k[i] v needs sa = S^T a (a vector over j) and feeds y += r[i] S[i,:]
// and the next step's sa += a'[i] S[i,:], so a step is one pass over S with no horizontal sums.
// The backward keeps states and the state gradient value-first (row j = value index): there the
// gradients dk, db, dd (the decay factor's) and da accumulate along rows, and only u = D^T b and
// dv = D^T k need one dot product per row.
//
// Backward, with g_t = dL/dy_t and D_t = dL/dS_t (r_t g_t^T included):
//   dr_t = S_t g_t,  dk_t = D_t v_t,  dv_t = D_t^T k_t,  dd_t[i] = sum_j D_t[i,j] S_{t-1}[i,j],
//   db_t = D_t sa_t (sa_t = S_{t-1}^T a_t),  da_t = S_{t-1} u_t (u_t = D_t^T b_t),
//   D_{t-1} = diag(d_t) D_t + a_t u_t^T + r_{t-1} g_{t-1}^T,   dL/dS_0 = D_{-1}.
// States are not rebuilt backwards (that would divide by d): the backward stores the state at the start
// of every chunk of C steps, then recomputes and keeps a chunk's states while it walks that chunk back.
#pragma once

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <utility>
#include <vector>

#include "common/simd.h"

namespace drwkv {
namespace wkv7 {

// L lanes of scalar_t: a GCC/Clang vector extension, or the scalar itself for L = 1 (the path for head
// sizes that are not a multiple of a vector width).
template <typename scalar_t, int L>
struct Lanes {
  typedef scalar_t vec __attribute__((vector_size(L * sizeof(scalar_t))));
  static constexpr int lanes = L;
  static inline vec load(const scalar_t* p) {
    vec x;
    std::memcpy(&x, p, sizeof(vec));
    return x;
  }
  static inline void store(scalar_t* p, vec x) { std::memcpy(p, &x, sizeof(vec)); }
  static inline vec splat(scalar_t a) { return a - vec{}; }  // a - 0 is a (also -0, NaN): one broadcast
  // Sum of the lanes as a tree (upper half onto lower half), log2(L) register-wide adds.
  static inline scalar_t sum(vec x) { return half_sum(x, std::make_index_sequence<L / 2>{}); }

 private:
  template <size_t... I>
  static inline scalar_t half_sum(vec x, std::index_sequence<I...>) {
    if constexpr (L == 2) {
      return x[0] + x[1];
    } else {
      using Half = Lanes<scalar_t, L / 2>;
      const typename Half::vec lo = __builtin_shufflevector(x, x, I...);
      const typename Half::vec hi = __builtin_shufflevector(x, x, (I + L / 2)...);
      return Half::sum(lo + hi);
    }
  }
};
template <typename scalar_t>
struct Lanes<scalar_t, 1> {
  typedef scalar_t vec;
  static constexpr int lanes = 1;
  static inline vec load(const scalar_t* p) { return *p; }
  static inline void store(scalar_t* p, vec x) { *p = x; }
  static inline vec splat(scalar_t a) { return a; }
  static inline scalar_t sum(vec x) { return x; }
};

// A row of NV vectors: registers when NV is a compile-time constant, else scratch memory (NV = 0 means
// "N vectors of one lane", the run-time head size path).
template <typename V, int NV>
struct Row {
  typename V::vec x[NV];
  explicit Row(typename V::vec*) {}
  typename V::vec& operator[](int64_t c) { return x[c]; }
};
template <typename V>
struct Row<V, 0> {
  typename V::vec* x;
  explicit Row(typename V::vec* memory) : x(memory) {}
  typename V::vec& operator[](int64_t c) { return x[c]; }
};

// Pointers into contiguous (B,T,H,N) tensors of one call (w: the raw decay), and (B,H,N,N) states.
template <typename scalar_t>
struct Inputs {
  int64_t B, T, H, N;
  const scalar_t *r, *w, *k, *v, *a, *b;
  const scalar_t* state;
  int64_t offset(int64_t bi, int64_t t, int64_t h) const { return ((bi * T + t) * H + h) * N; }
};

// One token's vectors, each of N; d holds the decay factors exp(-exp(w)), computed by the caller.
template <typename scalar_t>
struct Token {
  const scalar_t *r, *w, *k, *v, *a, *b, *d;
  static Token at(const Inputs<scalar_t>& in, int64_t off, const scalar_t* d = nullptr) {
    return {in.r + off, in.w + off, in.k + off, in.v + off, in.a + off, in.b + off, d};
  }
};

// Sizes rounded up to whole 64-byte lines (for float32; float64 gets two lines), so that consecutive
// pieces of one aligned buffer stay aligned.
inline int64_t round_up(int64_t n) { return (n + 15) / 16 * 16; }

inline int64_t forward_scratch(int64_t N) { return round_up(N) + 4 * N; }

template <typename scalar_t>
using ArrayMap = Eigen::Map<Eigen::Array<scalar_t, Eigen::Dynamic, 1>>;
template <typename scalar_t>
using ConstArrayMap = Eigen::Map<const Eigen::Array<scalar_t, Eigen::Dynamic, 1>>;

// d = exp(-exp(w)) for one step's N decays (Eigen's vectorised exp; d should start on a cache line, or
// Eigen computes its first elements one by one).
template <typename scalar_t>
inline void decay_factors(const scalar_t* w, scalar_t* d, int64_t n) {
  ArrayMap<scalar_t>(d, n) = (-ConstArrayMap<scalar_t>(w, n).exp()).exp();
}

// In place, dd = dL/dd becomes dL/dw = dd * (-exp(w) exp(-exp(w))) = -dd exp(w - exp(w)): finite for any
// finite w (exp(w) alone overflows for large w, and the product would be inf * 0).
template <typename scalar_t>
inline void decay_gradient(const scalar_t* w, scalar_t* dd, int64_t n) {
  const ConstArrayMap<scalar_t> wm(w, n);
  ArrayMap<scalar_t> g(dd, n);
  g = -g * (wm - wm.exp()).exp();
}

// Calls f(Lanes type, std::integral_constant<int, NV>) with NV vectors per state row for the head
// sizes compiled as constants, else one-lane "vectors" and NV = 0 (head size known at run time).
template <typename scalar_t, typename F>
void dispatch_head_size(int64_t N, F&& f) {
  constexpr int L = kVecBytes / int(sizeof(scalar_t));
  using V = Lanes<scalar_t, L>;
  using S = Lanes<scalar_t, 1>;
  switch (N) {
    case 64: f(V{}, std::integral_constant<int, 64 / L>{}); break;
    case 32: f(V{}, std::integral_constant<int, 32 / L>{}); break;
    case 128: f(V{}, std::integral_constant<int, 128 / L>{}); break;
    case 16: f(V{}, std::integral_constant<int, 16 / L>{}); break;
    default: f(S{}, std::integral_constant<int, 0>{}); break;
  }
}

// Forward scan of pair (bi, h), key-first. S holds the initial state on entry, the final one on exit.
// scratch: 64-byte aligned, forward_scratch(N) values: up(N) for the decays, then 4 * N (rows of the
// run-time N path).
template <typename scalar_t, typename V, int NV>
void forward_pair(const Inputs<scalar_t>& in, int64_t bi, int64_t h, scalar_t* __restrict y,
                  scalar_t* __restrict S, scalar_t* scratch) {
  const int64_t N = in.N, T = in.T;
  const int64_t n_vec = NV > 0 ? NV : N;
  constexpr int L = V::lanes;
  if (T == 0) return;
  scalar_t* d = scratch;
  auto* rows = reinterpret_cast<typename V::vec*>(scratch + round_up(N));
  Row<V, NV> sa(rows), nsa(rows + n_vec), vv(rows + 2 * n_vec), yv(rows + 3 * n_vec);
  const scalar_t* a0 = in.a + in.offset(bi, 0, h);
  for (int64_t c = 0; c < n_vec; ++c) sa[c] = typename V::vec{};
  for (int64_t i = 0; i < N; ++i) {
    const typename V::vec ai = V::splat(a0[i]);
#pragma GCC unroll 16
    for (int64_t c = 0; c < n_vec; ++c) sa[c] += ai * V::load(S + i * N + c * L);
  }
  for (int64_t t = 0; t < T; ++t) {
    const int64_t off = in.offset(bi, t, h);
    const Token<scalar_t> tk = Token<scalar_t>::at(in, off, d);
    decay_factors(tk.w, d, N);
    // The next step's removal key (zero after the last step, whose sa is not needed).
    const scalar_t* an = t + 1 < T ? in.a + in.offset(bi, t + 1, h) : nullptr;
    for (int64_t c = 0; c < n_vec; ++c) {
      vv[c] = V::load(tk.v + c * L);
      yv[c] = nsa[c] = typename V::vec{};
    }
    for (int64_t i = 0; i < N; ++i) {
      const typename V::vec di = V::splat(d[i]), bi_ = V::splat(tk.b[i]), ki = V::splat(tk.k[i]),
                            ri = V::splat(tk.r[i]), ani = V::splat(an ? an[i] : scalar_t(0));
      scalar_t* row = S + i * N;
#pragma GCC unroll 16
      for (int64_t c = 0; c < n_vec; ++c) {
        const typename V::vec x = di * V::load(row + c * L) + bi_ * sa[c] + ki * vv[c];
        V::store(row + c * L, x);
        yv[c] += ri * x;
        nsa[c] += ani * x;
      }
    }
    for (int64_t c = 0; c < n_vec; ++c) {
      V::store(y + off + c * L, yv[c]);
      sa[c] = nsa[c];
    }
  }
}

// One value-first step t: dst[j,:] = d o src[j,:] + sa[j] b + v[j] k with sa[j] = a . src[j,:].
// src and dst may be the same (each row depends on itself only). With GRAD, also writes sa (N) and
// dr = S_t g_t (N) of the step. rows: N values on the run-time head size path.
template <typename scalar_t, typename V, int NV, bool GRAD>
void step_value_first(const Token<scalar_t>& tk, int64_t N, const scalar_t* src, scalar_t* dst,
                      scalar_t* __restrict sa_out, const scalar_t* __restrict g, scalar_t* __restrict dr,
                      typename V::vec* rows) {
  const int64_t n_vec = NV > 0 ? NV : N;
  constexpr int L = V::lanes;
  Row<V, NV> drv(rows);
  for (int64_t c = 0; c < n_vec; ++c) drv[c] = typename V::vec{};
  for (int64_t j = 0; j < N; ++j) {
    const scalar_t* in_row = src + j * N;
    scalar_t* out_row = dst + j * N;
    typename V::vec acc{};
#pragma GCC unroll 16
    for (int64_t c = 0; c < n_vec; ++c) acc += V::load(tk.a + c * L) * V::load(in_row + c * L);
    const scalar_t saj = V::sum(acc);
    const typename V::vec sas = V::splat(saj), vs = V::splat(tk.v[j]);
    const typename V::vec gs = V::splat(GRAD ? g[j] : scalar_t(0));
#pragma GCC unroll 16
    for (int64_t c = 0; c < n_vec; ++c) {
      const typename V::vec x =
          V::load(tk.d + c * L) * V::load(in_row + c * L) + sas * V::load(tk.b + c * L) + vs * V::load(tk.k + c * L);
      V::store(out_row + c * L, x);
      if (GRAD) drv[c] += gs * x;
    }
    if (GRAD) sa_out[j] = saj;
  }
  if (GRAD)
    for (int64_t c = 0; c < n_vec; ++c) V::store(dr + c * L, drv[c]);
}

// Gradient outputs of one call, (B,T,H,N) each.
template <typename scalar_t>
struct Grads {
  scalar_t *dr, *dw, *dk, *dv, *da, *db;
};

// Reverse step t, value-first. On entry D = D_t, u = D_t^T b_t, dv_acc = D_t^T k_t; S_prev = S_{t-1},
// sa = sa_t. Writes dk_t, db_t, da_t, dv_t and dL/dd_t (into dw) at `off`; on exit D = D_{t-1} (the
// initial state's gradient when prev is null), u and dv_acc the same for step t-1. gp = g_{t-1}.
// rows: 4 * N values on the run-time head size path.
template <typename scalar_t, typename V, int NV>
void reverse_step(const Token<scalar_t>& tk, const Token<scalar_t>* prev, const scalar_t* __restrict gp,
                  int64_t N, const scalar_t* __restrict S_prev, const scalar_t* __restrict sa,
                  scalar_t* __restrict D, scalar_t* __restrict u, scalar_t* __restrict dv_acc,
                  const Grads<scalar_t>& out, int64_t off, typename V::vec* rows) {
  const int64_t n_vec = NV > 0 ? NV : N;
  constexpr int L = V::lanes;
  Row<V, NV> dk(rows), db(rows + n_vec), dd(rows + 2 * n_vec), da(rows + 3 * n_vec);
  for (int64_t c = 0; c < n_vec; ++c) dk[c] = db[c] = dd[c] = da[c] = typename V::vec{};
  std::copy(dv_acc, dv_acc + N, out.dv + off);
  // Without a previous step, its vectors are zero: point them at a zero row (sa's slot is not read then).
  static thread_local std::vector<scalar_t> zeros;
  if (!prev && int64_t(zeros.size()) < N) zeros.assign(N, scalar_t(0));
  const scalar_t* rp = prev ? prev->r : zeros.data();
  const scalar_t* bp = prev ? prev->b : zeros.data();
  const scalar_t* kp = prev ? prev->k : zeros.data();
  for (int64_t j = 0; j < N; ++j) {
    scalar_t* drow = D + j * N;
    const scalar_t* srow = S_prev + j * N;
    const typename V::vec vj = V::splat(tk.v[j]), saj = V::splat(sa[j]), uj = V::splat(u[j]);
    const typename V::vec gj = V::splat(prev ? gp[j] : scalar_t(0));
    typename V::vec un{}, dvn{};
#pragma GCC unroll 16
    for (int64_t c = 0; c < n_vec; ++c) {
      const typename V::vec x = V::load(drow + c * L), s = V::load(srow + c * L);
      dk[c] += vj * x;
      db[c] += saj * x;
      dd[c] += x * s;
      da[c] += uj * s;
      const typename V::vec nx = V::load(tk.d + c * L) * x + uj * V::load(tk.a + c * L) + gj * V::load(rp + c * L);
      V::store(drow + c * L, nx);
      un += V::load(bp + c * L) * nx;
      dvn += V::load(kp + c * L) * nx;
    }
    u[j] = V::sum(un);
    dv_acc[j] = V::sum(dvn);
  }
  for (int64_t c = 0; c < n_vec; ++c) {
    V::store(out.dk + off + c * L, dk[c]);
    V::store(out.db + off + c * L, db[c]);
    V::store(out.dw + off + c * L, dd[c]);
    V::store(out.da + off + c * L, da[c]);
  }
  decay_gradient(tk.w, out.dw + off, N);
}

// The chunk length of the backward: states at every chunk start are kept for the whole reverse scan,
// a chunk's states while it is walked back, so both stores grow as sqrt(T) for long sequences.
inline int64_t chunk_length(int64_t T) {
  int64_t c = 64;
  while (c * c < T) c *= 2;
  return c;
}

// Per-thread scratch of the backward, in values (every piece on whole cache lines): checkpoints (one
// state per chunk), the chunk's states, sa vectors and decays, D, u, dv and the vector rows of the
// run-time head size path.
struct ScratchLayout {
  int64_t chunk, chunks, steps, nn, n, checkpoints, states, sa, decays, D, u, dv, rows, total;
  ScratchLayout(int64_t T, int64_t N) {
    chunk = chunk_length(T);
    chunks = std::max<int64_t>(1, (T + chunk - 1) / chunk);
    steps = std::min(chunk, std::max<int64_t>(T, 1));
    nn = round_up(N * N);
    n = round_up(N);
    checkpoints = 0;
    states = checkpoints + chunks * nn;
    sa = states + steps * nn;
    decays = sa + steps * n;
    D = decays + steps * n;
    u = D + nn;
    dv = u + n;
    rows = dv + n;
    total = rows + round_up(4 * N);
  }
};

// D = D_{T-1} = gS^T + g r^T (value-first) for the last step's g and r, and its u = D^T b, dv = D^T k.
template <typename scalar_t, typename V, int NV>
void final_step_gradient(const Token<scalar_t>& tk, const scalar_t* __restrict g, int64_t N,
                         const scalar_t* __restrict gS, scalar_t* __restrict D, scalar_t* __restrict u,
                         scalar_t* __restrict dv_acc) {
  const int64_t n_vec = NV > 0 ? NV : N;
  constexpr int L = V::lanes;
  if (std::any_of(gS, gS + N * N, [](scalar_t x) { return x != scalar_t(0); })) {
    for (int64_t i = 0; i < N; ++i)
      for (int64_t j = 0; j < N; ++j) D[j * N + i] = gS[i * N + j];
  } else {
    std::fill(D, D + N * N, scalar_t(0));  // the final state is often unused
  }
  for (int64_t j = 0; j < N; ++j) {
    scalar_t* row = D + j * N;
    const typename V::vec gj = V::splat(g[j]);
    typename V::vec un{}, dvn{};
    for (int64_t c = 0; c < n_vec; ++c) {
      const typename V::vec x = V::load(row + c * L) + gj * V::load(tk.r + c * L);
      V::store(row + c * L, x);
      un += V::load(tk.b + c * L) * x;
      dvn += V::load(tk.k + c * L) * x;
    }
    u[j] = V::sum(un);
    dv_acc[j] = V::sum(dvn);
  }
}

// Walks chunk [t0, t1) back: recomputes its states from the checkpoint ck (S_{t0-1}), then the reverse
// steps. D, u, dv_acc carry the state gradient from chunk to chunk.
template <typename scalar_t, typename V, int NV>
void reverse_chunk(const Inputs<scalar_t>& in, const scalar_t* __restrict gy, int64_t bi, int64_t h, int64_t t0,
                   int64_t t1, const scalar_t* ck, const ScratchLayout& lay, scalar_t* base,
                   const Grads<scalar_t>& out) {
  const int64_t N = in.N;
  auto* rows = reinterpret_cast<typename V::vec*>(base + lay.rows);
  scalar_t *states = base + lay.states, *sa = base + lay.sa, *decays = base + lay.decays;
  scalar_t *D = base + lay.D, *u = base + lay.u, *dv_acc = base + lay.dv;
  // states + s * nn holds S_{t0+s} (value-first).
  for (int64_t t = t0; t < t1; ++t) {
    const int64_t off = in.offset(bi, t, h), s = t - t0;
    scalar_t* d = decays + s * lay.n;
    decay_factors(in.w + off, d, N);
    const scalar_t* src = s == 0 ? ck : states + (s - 1) * lay.nn;
    step_value_first<scalar_t, V, NV, true>(Token<scalar_t>::at(in, off, d), N, src, states + s * lay.nn,
                                            sa + s * lay.n, gy + off, out.dr + off, rows);
  }
  for (int64_t t = t1 - 1; t >= t0; --t) {
    const int64_t off = in.offset(bi, t, h), s = t - t0;
    const scalar_t* S_prev = s == 0 ? ck : states + (s - 1) * lay.nn;
    const Token<scalar_t> prev = t > 0 ? Token<scalar_t>::at(in, in.offset(bi, t - 1, h)) : Token<scalar_t>{};
    const scalar_t* gp = t > 0 ? gy + in.offset(bi, t - 1, h) : nullptr;
    reverse_step<scalar_t, V, NV>(Token<scalar_t>::at(in, off, decays + s * lay.n), t > 0 ? &prev : nullptr, gp,
                                  N, S_prev, sa + s * lay.n, D, u, dv_acc, out, off, rows);
  }
}

// Backward of pair (bi, h). g = dL/dy; gS = dL/dS_final and dS0 = dL/dS_0 are key-first (N*N each).
// base: 64-byte aligned scratch of ScratchLayout(T, N).total values.
template <typename scalar_t, typename V, int NV>
void backward_pair(const Inputs<scalar_t>& in, const scalar_t* __restrict gy, int64_t bi, int64_t h,
                   const scalar_t* __restrict gS, scalar_t* __restrict dS0, const Grads<scalar_t>& out,
                   scalar_t* base) {
  const int64_t N = in.N, T = in.T;
  const ScratchLayout lay(T, N);
  auto* rows = reinterpret_cast<typename V::vec*>(base + lay.rows);
  scalar_t *ck = base + lay.checkpoints, *D = base + lay.D, *d = base + lay.decays;
  const scalar_t* S0 = in.state + (bi * in.H + h) * N * N;
  for (int64_t i = 0; i < N; ++i)
    for (int64_t j = 0; j < N; ++j) ck[j * N + i] = S0[i * N + j];
  // Checkpoints: the state before each chunk.
  for (int64_t c = 1; c < lay.chunks; ++c) {
    scalar_t* S = ck + c * lay.nn;
    std::copy(S - lay.nn, S - lay.nn + N * N, S);
    for (int64_t t = (c - 1) * lay.chunk; t < c * lay.chunk; ++t) {
      const int64_t off = in.offset(bi, t, h);
      decay_factors(in.w + off, d, N);
      step_value_first<scalar_t, V, NV, false>(Token<scalar_t>::at(in, off, d), N, S, S, nullptr, nullptr,
                                               nullptr, rows);
    }
  }
  if (T > 0) {
    const int64_t off = in.offset(bi, T - 1, h);
    final_step_gradient<scalar_t, V, NV>(Token<scalar_t>::at(in, off), gy + off, N, gS, D, base + lay.u,
                                         base + lay.dv);
  } else {
    for (int64_t i = 0; i < N; ++i)
      for (int64_t j = 0; j < N; ++j) D[j * N + i] = gS[i * N + j];
  }
  for (int64_t c = lay.chunks - 1; c >= 0 && T > 0; --c)
    reverse_chunk<scalar_t, V, NV>(in, gy, bi, h, c * lay.chunk, std::min(T, (c + 1) * lay.chunk), ck + c * lay.nn,
                                   lay, base, out);
  for (int64_t i = 0; i < N; ++i)
    for (int64_t j = 0; j < N; ++j) dS0[i * N + j] = D[j * N + i];
}

}  // namespace wkv7
}  // namespace drwkv
