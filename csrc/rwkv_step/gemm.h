// The fused step's matmul: y (M, N) = x (M, K) @ W with W packed (layout.h), in register tiles of up to
// kTileRows rows x kBlockVectors vectors. Work is split over threads only in whole tiles, so every output
// element is computed by the same instructions whatever the thread count.
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstring>
#include <utility>

#include "common/simd.h"
#include "rwkv_step/layout.h"

namespace drwkv {
namespace fused_step {

constexpr int kTileRows = 3;
// At batch 1 the weights (2.5 MB at the default size) stream from L3 once per action: the tile asks for
// the lines this far ahead while it works on the current ones (the next tiles' weights follow in memory).
constexpr int64_t kPrefetchBytes = 4096;  // 3 rows x 8 vectors = 24 accumulators, of the 32 AVX-512 registers

template <typename T, int MR, int NV>
void tile(const T* __restrict x, int64_t ldx, const T* __restrict w, int64_t K, T* __restrict y, int64_t ldy,
          int64_t ncols) {
  using V = Simd<T>;
  using vec = typename V::vec;
  constexpr int L = V::lanes, WP = NV * L;
  vec acc[MR][NV];
  for (int m = 0; m < MR; ++m)
    for (int j = 0; j < NV; ++j) acc[m][j] = vec{};
  for (int64_t k = 0; k < K; ++k) {
    const T* wk = w + k * WP;
    vec wv[NV];
    for (int j = 0; j < NV; ++j) {
      __builtin_prefetch(wk + kPrefetchBytes / sizeof(T) + j * L);
      wv[j] = V::load(wk + j * L);
    }
    for (int m = 0; m < MR; ++m) {
      const vec xm = V::splat(x[m * ldx + k]);
      for (int j = 0; j < NV; ++j) acc[m][j] += xm * wv[j];
    }
  }
  for (int m = 0; m < MR; ++m) {
    T* ym = y + m * ldy;
    if (ncols == WP) {
      for (int j = 0; j < NV; ++j) V::store(ym + j * L, acc[m][j]);
    } else {  // the last block of a matrix whose width is not a whole number of vectors
      alignas(64) T row[WP];
      for (int j = 0; j < NV; ++j) V::store(row + j * L, acc[m][j]);
      std::memcpy(ym, row, ncols * sizeof(T));
    }
  }
}

template <typename T>
using TileFn = void (*)(const T*, int64_t, const T*, int64_t, T*, int64_t, int64_t);

template <typename T, int MR, int... I>
constexpr std::array<TileFn<T>, sizeof...(I)> tile_row(std::integer_sequence<int, I...>) {
  return {&tile<T, MR, I + 1>...};
}

template <typename T>
TileFn<T> tile_for(int64_t rows, int64_t vectors) {
  using Seq = std::make_integer_sequence<int, kBlockVectors>;
  static const std::array<std::array<TileFn<T>, kBlockVectors>, kTileRows> table = {
      tile_row<T, 1>(Seq{}), tile_row<T, 2>(Seq{}), tile_row<T, 3>(Seq{})};
  return table[rows - 1][vectors - 1];
}

// Below this many multiply-adds a matmul runs on the calling thread (batch 1: all of them).
constexpr int64_t kParallelMacs = int64_t(1) << 20;

template <typename T>
void matmul(const T* x, int64_t ldx, int64_t M, const Mat& m, const T* P, T* y, int64_t ldy) {
  constexpr int64_t L = lanes_of<T>(), block = kBlockVectors * L;
  const int64_t blocks = (m.N + block - 1) / block, groups = (M + kTileRows - 1) / kTileRows;
  // Block-major order: consecutive items share a weight block, which stays in cache across row groups.
  auto run = [&](int64_t item) {
    const int64_t bi = item / groups, g = item % groups;
    const int64_t c0 = bi * block, w = std::min(block, m.N - c0), r0 = g * kTileRows;
    const int64_t rows = std::min<int64_t>(kTileRows, M - r0);
    tile_for<T>(rows, (w + L - 1) / L)(x + r0 * ldx, ldx, P + m.offset + m.K * c0, m.K, y + r0 * ldy + c0, ldy, w);
  };
  const int64_t items = blocks * groups;
  if (items == 1 || M * m.K * m.N < kParallelMacs || at::get_num_threads() == 1) {
    for (int64_t i = 0; i < items; ++i) run(i);
  } else {
    at::parallel_for(0, items, 1, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) run(i);
    });
  }
}

}  // namespace fused_step
}  // namespace drwkv
