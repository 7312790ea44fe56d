// The packed weight buffer of the fused step: the model's sizes (Dims), where every parameter lies in the
// packed values (Layout), and the buffer's header. Matrices are stored as (in, out), split into column
// blocks of kBlockVectors SIMD vectors stored one after another (what gemm.h streams).
#pragma once

#include <ATen/ATen.h>

#include <cstdint>
#include <vector>

#include "common/simd.h"

namespace drwkv {
namespace fused_step {

// ----------------------------------------------------------------------------------------------------
// Sizes
// ----------------------------------------------------------------------------------------------------
enum DimIndex : int { kVersion, kLayers, kEmbed, kHeads, kHeadSize, kHidden, kMixRank, kDecayRank, kStateDim,
                      kActDim, kTimesteps, kNumDims };

struct Dims {
  int64_t version, L, C, H, N, F, R, D, S, A, E;
  int64_t n_mix() const { return version == 4 ? 3 : version == 5 ? 4 : 5; }
  int64_t n_scalars() const { return 3 + 3 * L; }
};

inline Dims dims_from(c10::IntArrayRef d) {
  TORCH_CHECK_VALUE(d.size() == kNumDims, "rwkv_pack: dims must hold ", int(kNumDims),
                    " sizes (version, layers, C, H, N, F, R, D, S, A, E), got ", d.size());
  const Dims x{d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], d[10]};
  TORCH_CHECK_VALUE(x.version == 4 || x.version == 5 || x.version == 6, "rwkv_pack: version must be 4, 5 or 6, got ",
                    x.version);
  TORCH_CHECK_VALUE(x.L >= 1 && x.C >= 1 && x.F >= 1 && x.S >= 1 && x.A >= 1 && x.E >= 1,
                    "rwkv_pack: layers, C, F, S, A and E must be positive, got ", d);
  if (x.version != 4) {
    TORCH_CHECK_VALUE(x.H >= 1 && x.N >= 1 && x.H * x.N == x.C, "rwkv_pack: H * N must equal C, got ", d);
  }
  if (x.version == 6) TORCH_CHECK_VALUE(x.R >= 1 && x.D >= 1, "rwkv_pack: v6 needs R, D >= 1, got ", d);
  return x;
}

inline int64_t round_up(int64_t n, int64_t m) { return (n + m - 1) / m * m; }

// ----------------------------------------------------------------------------------------------------
// Packed layout (offsets in elements of the scalar type, each piece starting on a 64-byte boundary)
// ----------------------------------------------------------------------------------------------------
// A packed (K, N) matrix: column blocks of kBlockVectors vectors, block j at offset + K * j * block width,
// each K rows of its width (the last block's width rounded up to whole vectors, zero-padded).
struct Mat {
  int64_t offset = 0, K = 0, N = 0;
};
constexpr int kBlockVectors = 8;

struct LayerLayout {
  int64_t ln1_w, ln1_b, ln2_w, ln2_b;
  int64_t mix;      // n_mix x C: v4 (k, v, r), v5 (r, k, v, g), v6 (w, r, k, v, g)
  int64_t mix_x;    // v6: the LoRA input's mix
  int64_t decay, first;  // time_decay, time_first (C each)
  int64_t lnx_w, lnx_b;  // v5/v6 GroupNorm
  int64_t ffn_mix;  // 2 x C: (k, r)
  Mat proj[4];      // v4: k, v, r; v5/v6: r, k, v, g
  Mat out;
  Mat lora_a, lora_b[5];  // v6: C x 5R, then 5 x (R x C)
  Mat decay_a, decay_b;   // v6: C x D, D x C
  Mat ffn_key, ffn_value, ffn_rec;
};

struct Layout {
  int64_t scalars;  // max_action, embedding eps, head eps, then (ln1, ln2, GroupNorm) eps per layer
  int64_t ret_w, ret_b, state_b, act_b, time, emb_w, emb_b, head_w, head_b, out_b;
  Mat state_in, act_in, head;
  std::vector<LayerLayout> layers;
  int64_t size;
};

inline Layout make_layout(const Dims& d, int64_t lanes) {
  int64_t cursor = 0;
  auto vec = [&](int64_t n) {
    const int64_t at = cursor;
    cursor += round_up(n, lanes);
    return at;
  };
  auto mat = [&](int64_t K, int64_t N) {
    const Mat m{cursor, K, N};
    cursor += K * round_up(N, lanes);
    return m;
  };
  const int64_t C = d.C;
  Layout l;
  l.scalars = vec(d.n_scalars());
  l.ret_w = vec(C);
  l.ret_b = vec(C);
  l.state_in = mat(d.S, C);
  l.state_b = vec(C);
  l.act_in = mat(d.A, C);
  l.act_b = vec(C);
  l.time = vec(d.E * C);
  l.emb_w = vec(C);
  l.emb_b = vec(C);
  l.head_w = vec(C);
  l.head_b = vec(C);
  l.head = mat(C, d.A);
  l.out_b = vec(d.A);
  for (int64_t i = 0; i < d.L; ++i) {
    LayerLayout y{};
    y.ln1_w = vec(C);
    y.ln1_b = vec(C);
    y.mix = vec(d.n_mix() * C);
    if (d.version == 6) {
      y.mix_x = vec(C);
      y.lora_a = mat(C, 5 * d.R);
      for (auto& m : y.lora_b) m = mat(d.R, C);
      y.decay_a = mat(C, d.D);
      y.decay_b = mat(d.D, C);
    }
    y.decay = vec(C);
    y.first = vec(C);
    for (int64_t j = 0; j < (d.version == 4 ? 3 : 4); ++j) y.proj[j] = mat(C, C);
    if (d.version != 4) {
      y.lnx_w = vec(C);
      y.lnx_b = vec(C);
    }
    y.out = mat(C, C);
    y.ln2_w = vec(C);
    y.ln2_b = vec(C);
    y.ffn_mix = vec(2 * C);
    y.ffn_key = mat(C, d.F);
    y.ffn_value = mat(d.F, C);
    y.ffn_rec = mat(C, C);
    l.layers.push_back(y);
  }
  l.size = cursor;
  return l;
}

// The byte buffer: a header of int64 words, then the packed values (64-byte aligned).
//   magic, dtype (0 float32, 1 float64), dims[kNumDims], number of parameters P, then P (version, pointer)
//   pairs: the signature of the parameters the values were packed from.
constexpr int64_t kMagic = 0x314B415056524B44;  // "DKRVPAK1"
constexpr int64_t kFixedWords = 2 + kNumDims + 1;

inline int64_t data_offset_bytes(int64_t n_params) { return round_up((kFixedWords + 2 * n_params) * 8, 64); }

template <typename T>
constexpr int64_t lanes_of() {
  return Simd<T>::lanes;
}

}  // namespace fused_step
}  // namespace drwkv
