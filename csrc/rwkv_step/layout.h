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
                      kActDim, kTimesteps, kIclrRank, kGateRank, kValueRank, kNumDims };

// R: v6's mix LoRA rank; D: the decay LoRA rank (v6's decay_w, v7's w); v7 only: the ranks of the
// in-context learning rate (a), the gate (g) and the value residual (v; 0 for a 1-layer model).
struct Dims {
  int64_t version, L, C, H, N, F, R, D, S, A, E, iclr_rank, gate_rank, value_rank;
  int64_t n_mix() const { return version == 4 ? 3 : version == 5 ? 4 : version == 6 ? 5 : 6; }
  int64_t n_ffn_mix() const { return version == 7 ? 1 : 2; }  // x070's channel mix has no receptance
  int64_t n_scalars() const { return 3 + 3 * L; }
};

inline Dims dims_from(c10::IntArrayRef d) {
  TORCH_CHECK_VALUE(d.size() == kNumDims, "rwkv_pack: dims must hold ", int(kNumDims),
                    " sizes (version, layers, C, H, N, F, R, D, S, A, E, iclr rank, gate rank, value rank), got ",
                    d.size());
  const Dims x{d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], d[10], d[11], d[12], d[13]};
  TORCH_CHECK_VALUE(x.version >= 4 && x.version <= 7, "rwkv_pack: version must be 4, 5, 6 or 7, got ", x.version);
  TORCH_CHECK_VALUE(x.L >= 1 && x.C >= 1 && x.F >= 1 && x.S >= 1 && x.A >= 1 && x.E >= 1,
                    "rwkv_pack: layers, C, F, S, A and E must be positive, got ", d);
  if (x.version != 4) {
    TORCH_CHECK_VALUE(x.H >= 1 && x.N >= 1 && x.H * x.N == x.C, "rwkv_pack: H * N must equal C, got ", d);
  }
  if (x.version == 6) TORCH_CHECK_VALUE(x.R >= 1 && x.D >= 1, "rwkv_pack: v6 needs R, D >= 1, got ", d);
  if (x.version == 7) {
    TORCH_CHECK_VALUE(x.D >= 1 && x.iclr_rank >= 1 && x.gate_rank >= 1 && (x.value_rank >= 1 || x.L == 1),
                      "rwkv_pack: v7 needs the decay, iclr and gate ranks >= 1 (and the value rank with 2+ layers), got ",
                      d);
  }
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
  int64_t mix;      // n_mix x C: v4 (k, v, r), v5 (r, k, v, g), v6 (w, r, k, v, g), v7 (r, w, k, v, a, g)
  int64_t mix_x;    // v6: the LoRA input's mix
  int64_t decay, first;  // time_decay (v7: w0), time_first (C each; v7 has none)
  int64_t iclr0, value0, k_k, k_a, r_k;  // v7: a0, v0 (not in layer 0), the key scales, the bonus (C each)
  int64_t lnx_w, lnx_b;  // v5/v6/v7 GroupNorm
  int64_t ffn_mix;  // n_ffn_mix x C: (k, r); v7 (k)
  Mat proj[4];      // v4: k, v, r; v5/v6: r, k, v, g; v7: r, k, v
  Mat out;
  Mat lora_a, lora_b[5];  // v6: C x 5R, then 5 x (R x C)
  Mat decay_a, decay_b;   // v6, v7: C x D, D x C
  Mat iclr_a, iclr_b, gate_a, gate_b, value_a, value_b;  // v7: C x rank, rank x C each
  Mat ffn_key, ffn_value, ffn_rec;  // v7: no ffn_rec
};

struct Layout {
  int64_t scalars;  // max_action, embedding eps, head eps, then (ln1, ln2, GroupNorm) eps per layer
  int64_t ret_w, ret_b, state_b, act_b, time, emb_w, emb_b, head_w, head_b, out_b;
  Mat state_in, act_in, head;
  std::vector<LayerLayout> layers;
  int64_t size;
};

// Hands out consecutive pieces of the packed values, each on a whole number of SIMD vectors.
class Cursor {
 public:
  explicit Cursor(int64_t lanes) : lanes_(lanes) {}
  int64_t vec(int64_t n) {
    const int64_t at = at_;
    at_ += round_up(n, lanes_);
    return at;
  }
  Mat mat(int64_t K, int64_t N) {
    const Mat m{at_, K, N};
    at_ += K * round_up(N, lanes_);
    return m;
  }
  int64_t size() const { return at_; }

 private:
  int64_t lanes_, at_ = 0;
};

// v7's time-mix parameters of layer i (drwkv/models/rwkv7.py: TimeMix7).
inline void layout_time_mix7(const Dims& d, int64_t i, Cursor& c, LayerLayout& y) {
  const int64_t C = d.C;
  y.decay = c.vec(C);
  y.decay_a = c.mat(C, d.D);
  y.decay_b = c.mat(d.D, C);
  y.iclr0 = c.vec(C);
  y.iclr_a = c.mat(C, d.iclr_rank);
  y.iclr_b = c.mat(d.iclr_rank, C);
  if (i > 0) {  // the value residual: layer 0's v is the one the later layers move towards
    y.value0 = c.vec(C);
    y.value_a = c.mat(C, d.value_rank);
    y.value_b = c.mat(d.value_rank, C);
  }
  y.gate_a = c.mat(C, d.gate_rank);
  y.gate_b = c.mat(d.gate_rank, C);
  y.k_k = c.vec(C);
  y.k_a = c.vec(C);
  y.r_k = c.vec(C);
}

inline LayerLayout layout_layer(const Dims& d, int64_t i, Cursor& c) {
  const int64_t C = d.C;
  LayerLayout y{};
  y.ln1_w = c.vec(C);
  y.ln1_b = c.vec(C);
  y.mix = c.vec(d.n_mix() * C);
  if (d.version == 7) {
    layout_time_mix7(d, i, c, y);
  } else {
    if (d.version == 6) {
      y.mix_x = c.vec(C);
      y.lora_a = c.mat(C, 5 * d.R);
      for (auto& m : y.lora_b) m = c.mat(d.R, C);
      y.decay_a = c.mat(C, d.D);
      y.decay_b = c.mat(d.D, C);
    }
    y.decay = c.vec(C);
    y.first = c.vec(C);
  }
  const int n_proj = d.version == 4 || d.version == 7 ? 3 : 4;
  for (int j = 0; j < n_proj; ++j) y.proj[j] = c.mat(C, C);
  if (d.version != 4) {
    y.lnx_w = c.vec(C);
    y.lnx_b = c.vec(C);
  }
  y.out = c.mat(C, C);
  y.ln2_w = c.vec(C);
  y.ln2_b = c.vec(C);
  y.ffn_mix = c.vec(d.n_ffn_mix() * C);
  y.ffn_key = c.mat(C, d.F);
  y.ffn_value = c.mat(d.F, C);
  if (d.version != 7) y.ffn_rec = c.mat(C, C);
  return y;
}

inline Layout make_layout(const Dims& d, int64_t lanes) {
  Cursor c(lanes);
  const int64_t C = d.C;
  Layout l;
  l.scalars = c.vec(d.n_scalars());
  l.ret_w = c.vec(C);
  l.ret_b = c.vec(C);
  l.state_in = c.mat(d.S, C);
  l.state_b = c.vec(C);
  l.act_in = c.mat(d.A, C);
  l.act_b = c.vec(C);
  l.time = c.vec(d.E * C);
  l.emb_w = c.vec(C);
  l.emb_b = c.vec(C);
  l.head_w = c.vec(C);
  l.head_b = c.vec(C);
  l.head = c.mat(C, d.A);
  l.out_b = c.vec(d.A);
  for (int64_t i = 0; i < d.L; ++i) l.layers.push_back(layout_layer(d, i, c));
  l.size = c.size();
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
