// The WKV5/WKV6 recurrence for one (batch, head) pair: the forward scan (its backward is backward.h).
// WKV5 is WKV6 with one decay vector per head for every step, so both are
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

}  // namespace wkv56
}  // namespace drwkv
