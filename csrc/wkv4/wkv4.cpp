// WKV4 (RWKV-4 time mixing) forward and backward CPU kernels.
//
// The recurrence is scalar per channel and serial in time, so the parallelism is across (batch, channel):
// one work item is a batch row and a block of kLanes consecutive channels, walked through time together,
// so that every step is a few SIMD instructions over the block (the lane loops below are plain loops the
// compiler vectorises; the exponentials are Eigen's vectorised exp). The state is kept in the max-shifted
// form of docs/kernels.md (WKV4), so exp() only ever sees non-positive arguments: k of +-60 (or more) cannot
// overflow, forward or backward.
//
// Per lane, with d = x - z, the two shift factors exp(x - max(x,z)) and exp(z - max(x,z)) are
// (exp(-|d|), 1) when d < 0 and (1, exp(-|d|)) otherwise: one exp per max-shift instead of two.

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <vector>

#include "wkv4/wkv4.h"

namespace drwkv {
namespace {

// Work items are handed out dynamically: on a shared machine a thread that loses its core for a while
// does not hold up the others (each item's arithmetic is the same whichever thread runs it).
//
// Channels per work item: four 512-bit vectors. It is a compile-time constant (never derived from the
// thread count), so each channel goes through the same instructions whatever the number of threads and
// the results are bitwise identical across thread counts.
template <typename scalar_t>
constexpr int kLanes = 256 / sizeof(scalar_t);

// Below this many batch*time*channel elements a call runs on the calling thread: waking the OpenMP team
// costs more than the work. The T = 1 recurrent inference step lands here.
constexpr int64_t kMinParallelElements = 1 << 14;

// Copies n <= W values and fills the W - n padding lanes with `pad`.
template <int W, typename scalar_t>
inline void load(scalar_t* dst, const scalar_t* src, int64_t n, scalar_t pad) {
  if (n == W) {
    for (int i = 0; i < W; ++i) dst[i] = src[i];
  } else {
    for (int64_t i = 0; i < n; ++i) dst[i] = src[i];
    for (int64_t i = n; i < W; ++i) dst[i] = pad;
  }
}

template <int W, typename scalar_t>
inline void store(scalar_t* dst, const scalar_t* src, int64_t n) {
  if (n == W) {
    for (int i = 0; i < W; ++i) dst[i] = src[i];
  } else {
    for (int64_t i = 0; i < n; ++i) dst[i] = src[i];
  }
}

// ex = exp(-|d|) over N lanes (Eigen's vectorised exp; always of a non-positive argument).
template <int N, typename scalar_t>
inline void exp_neg_abs(scalar_t* ex, const scalar_t* d) {
  using Lanes = Eigen::Array<scalar_t, N, 1>;
  Eigen::Map<Lanes> out(ex);
  out = (-Eigen::Map<const Lanes>(d).abs()).exp();
}

template <typename scalar_t>
struct Inputs {  // contiguous inputs of one call
  const scalar_t* k;
  const scalar_t* v;
  const scalar_t* w;
  const scalar_t* u;
  const scalar_t* state;
  int64_t B, T, C;
};

// The block's constants: lw = -exp(w) (the log decay) and u. Padding lanes get harmless finite values.
template <int W, typename scalar_t>
inline void load_constants(const Inputs<scalar_t>& in, int64_t c0, int64_t n, scalar_t* lw, scalar_t* u) {
  load<W>(lw, in.w + c0, n, scalar_t(0));
  using Lanes = Eigen::Array<scalar_t, W, 1>;
  Eigen::Map<Lanes> log_decay(lw);
  log_decay = -log_decay.exp();
  load<W>(u, in.u + c0, n, scalar_t(0));
}

// Each block walks time with a stride of C elements between its rows (256 bytes each): at long T the rows
// come from L3 or memory and the hardware prefetchers follow such strides poorly (backwards, in the reverse
// scan, hardly at all), so the scans fetch the rows a few steps ahead by hand.
constexpr int64_t kPrefetchSteps = 8;

template <int W, typename scalar_t>
inline void prefetch_row(const scalar_t* row) {
  constexpr int kLine = 64 / sizeof(scalar_t);
  for (int i = 0; i < W; i += kLine) __builtin_prefetch(row + i);
}

// Per step, the backward's replay records the state (aa, bb, pp) before the step and the step's two
// exp(-|d|) factors (output shift, state shift).
constexpr int kHistoryRows = 5;

// The backward replays and reverses time in segments of this many steps, from states checkpointed at the
// segment starts, so its history stays small (160 KiB per block, in L2) whatever T is.
constexpr int64_t kSegment = 128;

enum class Scan {
  kOutput,      // the forward: y and the final state
  kRecord,      // the backward's replay of one segment: history (steps x kHistoryRows x W)
  kCheckpoint,  // the backward's first pass: the state (3 x W) at every segment start
};

// Runs the recurrence of block (b, c0) over steps [t_begin, t_end), starting from the state whose aa, bb,
// pp rows start at `state` and lie `stride` apart (the (B,3,C) input, or a checkpoint).
template <Scan kMode, typename scalar_t>
void scan_block(const Inputs<scalar_t>& in, int64_t b, int64_t c0, const scalar_t* state, int64_t stride,
                int64_t t_begin, int64_t t_end, scalar_t* y, scalar_t* state_out, scalar_t* record,
                const scalar_t* grad_y) {
  constexpr int W = kLanes<scalar_t>;
  const int64_t T = in.T, C = in.C, n = std::min<int64_t>(W, C - c0);
  alignas(64) scalar_t aa[W], bb[W], pp[W], lw[W], u[W], kt[W], vt[W], yt[W], d[2 * W], ex[2 * W];
  load<W>(aa, state, n, scalar_t(0));
  load<W>(bb, state + stride, n, scalar_t(1));  // bb = 1 keeps the padding lanes' denominators positive
  load<W>(pp, state + 2 * stride, n, scalar_t(0));
  load_constants<W>(in, c0, n, lw, u);

  for (int64_t t = t_begin; t < t_end; ++t) {
    const int64_t offset = (b * T + t) * C + c0;
    if (t + kPrefetchSteps < t_end) {
      prefetch_row<W>(in.k + offset + kPrefetchSteps * C);
      prefetch_row<W>(in.v + offset + kPrefetchSteps * C);
      // The replay also pulls in the block's grad_y rows, which the reverse scan reads next.
      if constexpr (kMode == Scan::kRecord) prefetch_row<W>(grad_y + offset + kPrefetchSteps * C);
    }
    load<W>(kt, in.k + offset, n, scalar_t(0));
    load<W>(vt, in.v + offset, n, scalar_t(0));
    if constexpr (kMode == Scan::kCheckpoint) {
      if ((t - t_begin) % kSegment == 0) {
        scalar_t* checkpoint = record + ((t - t_begin) / kSegment) * 3 * W;
        for (int i = 0; i < W; ++i) {
          checkpoint[i] = aa[i];
          checkpoint[W + i] = bb[i];
          checkpoint[2 * W + i] = pp[i];
        }
      }
      for (int i = 0; i < W; ++i) d[W + i] = pp[i] + lw[i] - kt[i];
      exp_neg_abs<W>(ex + W, d + W);  // only the state update's factor is needed
    } else {
      for (int i = 0; i < W; ++i) {
        d[i] = pp[i] - (u[i] + kt[i]);
        d[W + i] = pp[i] + lw[i] - kt[i];
      }
      exp_neg_abs<2 * W>(ex, d);
    }
    if constexpr (kMode == Scan::kRecord) {  // the reverse scan reads these instead of recomputing the exps
      scalar_t* h = record + (t - t_begin) * kHistoryRows * W;
      for (int i = 0; i < W; ++i) {
        h[i] = aa[i];
        h[W + i] = bb[i];
        h[2 * W + i] = pp[i];
        h[3 * W + i] = ex[i];
        h[4 * W + i] = ex[W + i];
      }
    }
    if constexpr (kMode == Scan::kOutput) {
      for (int i = 0; i < W; ++i) {  // output: shift by max(pp, u + k)
        const bool shift_k = d[i] < 0;
        const scalar_t e1 = shift_k ? ex[i] : scalar_t(1), e2 = shift_k ? scalar_t(1) : ex[i];
        yt[i] = (e1 * aa[i] + e2 * vt[i]) / (e1 * bb[i] + e2);
      }
      store<W>(y + offset, yt, n);
    }
    for (int i = 0; i < W; ++i) {  // state update: shift by max(pp + lw, k)
      // A NaN d takes the second branch, whose exp(NaN) factor carries the NaN into aa and bb.
      const bool shift_k = d[W + i] < 0;
      const scalar_t f1 = shift_k ? ex[W + i] : scalar_t(1), f2 = shift_k ? scalar_t(1) : ex[W + i];
      aa[i] = f1 * aa[i] + f2 * vt[i];
      bb[i] = f1 * bb[i] + f2;
      pp[i] = shift_k ? kt[i] : pp[i] + lw[i];
    }
  }
  if constexpr (kMode == Scan::kOutput) {
    scalar_t* so = state_out + b * 3 * C + c0;
    store<W>(so, aa, n);
    store<W>(so + C, bb, n);
    store<W>(so + 2 * C, pp, n);
  }
}

// Scratch of one thread's backward blocks: a segment's history and the checkpoints.
template <typename scalar_t>
struct BackwardScratch {
  std::vector<scalar_t> history, checkpoints;
  explicit BackwardScratch(int64_t T) {
    constexpr int W = kLanes<scalar_t>;
    history.resize(static_cast<size_t>(std::min(T, kSegment) * kHistoryRows * W));
    checkpoints.resize(static_cast<size_t>((T + kSegment - 1) / kSegment * 3 * W));
  }
};

template <typename scalar_t>
struct Grads {  // contiguous incoming gradients and outgoing gradient buffers of one backward call
  const scalar_t* gy;
  const scalar_t* gstate;  // (B,3,C): gradient w.r.t. the final state
  scalar_t* gk;
  scalar_t* gv;
  scalar_t* gstate0;  // (B,3,C): gradient w.r.t. the initial state
  scalar_t* glw;      // (B,C) per-row partial sums of d loss / d lw, reduced over B afterwards
  scalar_t* gu;       // (B,C) per-row partial sums of d loss / d u
};

// The lane arrays of one block's backward: the block's constants, one step's inputs and outputs, and the
// gradients carried backwards through time (of the state after the current step; the parameter sums).
template <typename scalar_t, int W>
struct BlockAdjoint {
  alignas(64) scalar_t lw[W], u[W], kt[W], vt[W], gyt[W], gkt[W], gvt[W], d[2 * W];
  alignas(64) scalar_t gaa[W], gbb[W], gpp[W], glw[W], gu[W];
};

// One step of the adjoint over the block's W lanes, from the step's replay record: the state (aa, bb, pp)
// before the step, then exp(-|d|) of the output shift and of the state shift.
template <int W, typename scalar_t>
inline void adjoint_step(const scalar_t* record, BlockAdjoint<scalar_t, W>& a) {
  const scalar_t* aa = record;
  const scalar_t* bb = aa + W;
  const scalar_t* pp = aa + 2 * W;
  const scalar_t* ex = aa + 3 * W;
  for (int i = 0; i < W; ++i) {
    a.d[i] = pp[i] - (a.u[i] + a.kt[i]);
    a.d[W + i] = pp[i] + a.lw[i] - a.kt[i];
  }
  for (int i = 0; i < W; ++i) {
    // Output y = (e1 aa + e2 v) / (e1 bb + e2).
    const bool out_k = a.d[i] < 0;
    const scalar_t e1 = out_k ? ex[i] : scalar_t(1), e2 = out_k ? scalar_t(1) : ex[i];
    const scalar_t inv_den = scalar_t(1) / (e1 * bb[i] + e2);
    const scalar_t y = (e1 * aa[i] + e2 * a.vt[i]) * inv_den;
    const scalar_t gn = a.gyt[i] * inv_den;     // d loss / d numerator
    const scalar_t guk = gn * e2 * (a.vt[i] - y);  // d loss / d (u + k) through y
    // State update aa' = f1 aa + f2 v, bb' = f1 bb + f2, pp' = max(pp + lw, k).
    const bool state_k = a.d[W + i] < 0;
    const scalar_t f1 = state_k ? ex[W + i] : scalar_t(1), f2 = state_k ? scalar_t(1) : ex[W + i];
    const scalar_t via_f1 = (a.gaa[i] * aa[i] + a.gbb[i] * bb[i]) * f1;  // d loss / d (pp + lw) through f1
    const scalar_t via_f2 = (a.gaa[i] * a.vt[i] + a.gbb[i]) * f2;          // d loss / d k through f2
    // The shift q = pp' takes gpp' minus what f1 and f2 (both exp(. - q)) give back; it goes to the max.
    const scalar_t g_pplw = state_k ? via_f1 : a.gpp[i] - via_f2;
    const scalar_t g_k_state = state_k ? a.gpp[i] - via_f1 : via_f2;
    a.gkt[i] = guk + g_k_state;
    a.gvt[i] = gn * e2 + a.gaa[i] * f2;
    a.gaa[i] = gn * e1 + a.gaa[i] * f1;
    a.gbb[i] = a.gbb[i] * f1 - gn * y * e1;
    a.gpp[i] = g_pplw - guk;  // y's shift-invariance: d y / d pp = -d y / d (u + k)
    a.glw[i] += g_pplw;
    a.gu[i] += guk;
  }
}

// The exact adjoint of scan_block's recurrence for block (b, c0), walking time backwards over the
// replayed states. Why the output's max-shift contributes no gradient: y is invariant to the shift q
// (d y / d q = 0), so only the state update's shift choice routes gradient (to pp + lw or to k).
template <typename scalar_t>
void backward_block(const Inputs<scalar_t>& in, const Grads<scalar_t>& g, int64_t b, int64_t c0,
                    BackwardScratch<scalar_t>& scratch) {
  constexpr int W = kLanes<scalar_t>;
  const int64_t T = in.T, C = in.C, n = std::min<int64_t>(W, C - c0);
  const int64_t segments = (T + kSegment - 1) / kSegment;
  const scalar_t* state0 = in.state + b * 3 * C + c0;
  if (segments > 1) {
    scan_block<Scan::kCheckpoint>(in, b, c0, state0, C, 0, T, static_cast<scalar_t*>(nullptr),
                                  static_cast<scalar_t*>(nullptr), scratch.checkpoints.data(),
                                  static_cast<const scalar_t*>(nullptr));
  }

  BlockAdjoint<scalar_t, W> a;
  load_constants<W>(in, c0, n, a.lw, a.u);
  const scalar_t* gs = g.gstate + b * 3 * C + c0;
  load<W>(a.gaa, gs, n, scalar_t(0));
  load<W>(a.gbb, gs + C, n, scalar_t(0));
  load<W>(a.gpp, gs + 2 * C, n, scalar_t(0));
  for (int i = 0; i < W; ++i) a.glw[i] = a.gu[i] = 0;

  for (int64_t segment = segments - 1; segment >= 0; --segment) {
    const int64_t t_begin = segment * kSegment, t_end = std::min(T, t_begin + kSegment);
    if (segment == 0) {
      scan_block<Scan::kRecord>(in, b, c0, state0, C, t_begin, t_end, static_cast<scalar_t*>(nullptr),
                                static_cast<scalar_t*>(nullptr), scratch.history.data(), g.gy);
    } else {
      scan_block<Scan::kRecord>(in, b, c0, scratch.checkpoints.data() + segment * 3 * W, W, t_begin, t_end,
                                static_cast<scalar_t*>(nullptr), static_cast<scalar_t*>(nullptr),
                                scratch.history.data(), g.gy);
    }
    for (int64_t t = t_end - 1; t >= t_begin; --t) {
      const int64_t offset = (b * T + t) * C + c0;
      if (t >= t_begin + kPrefetchSteps) {
        prefetch_row<W>(in.k + offset - kPrefetchSteps * C);
        prefetch_row<W>(in.v + offset - kPrefetchSteps * C);
        prefetch_row<W>(g.gy + offset - kPrefetchSteps * C);
      }
      load<W>(a.kt, in.k + offset, n, scalar_t(0));
      load<W>(a.vt, in.v + offset, n, scalar_t(0));
      load<W>(a.gyt, g.gy + offset, n, scalar_t(0));
      adjoint_step<W>(scratch.history.data() + (t - t_begin) * kHistoryRows * W, a);
      store<W>(g.gk + offset, a.gkt, n);
      store<W>(g.gv + offset, a.gvt, n);
    }
  }
  scalar_t* gs0 = g.gstate0 + b * 3 * C + c0;
  store<W>(gs0, a.gaa, n);
  store<W>(gs0 + C, a.gbb, n);
  store<W>(gs0 + 2 * C, a.gpp, n);
  store<W>(g.glw + b * C + c0, a.glw, n);
  store<W>(g.gu + b * C + c0, a.gu, n);
}

void check_inputs(const char* op, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                  const at::Tensor& u, const at::Tensor& state) {
  TORCH_CHECK(k.dim() == 3, op, ": k must be (B,T,C), got ", k.sizes());
  const int64_t B = k.size(0), C = k.size(2);
  TORCH_CHECK(v.sizes() == k.sizes(), op, ": v must be (B,T,C) like k ", k.sizes(), ", got ", v.sizes());
  TORCH_CHECK(w.dim() == 1 && w.size(0) == C, op, ": w must be (C,) = (", C, "), got ", w.sizes());
  TORCH_CHECK(u.dim() == 1 && u.size(0) == C, op, ": u must be (C,) = (", C, "), got ", u.sizes());
  TORCH_CHECK(state.dim() == 3 && state.size(0) == B && state.size(1) == 3 && state.size(2) == C, op,
              ": state must be (B,3,C) = (", B, ", 3, ", C, "), got ", state.sizes());
  TORCH_CHECK(k.scalar_type() == at::kFloat || k.scalar_type() == at::kDouble, op,
              ": the kernel takes float32 or float64 tensors, got ", k.scalar_type());
  const std::pair<const char*, const at::Tensor*> named[] = {{"k", &k}, {"v", &v}, {"w", &w}, {"u", &u},
                                                             {"state", &state}};
  for (const auto& [name, t] : named) {
    TORCH_CHECK(t->device().is_cpu(), op, ": ", name, " must be a CPU tensor, got ", t->device());
    TORCH_CHECK(t->scalar_type() == k.scalar_type(), op, ": ", name, " has dtype ", t->scalar_type(),
                " but k has ", k.scalar_type());
  }
}

template <typename scalar_t>
Inputs<scalar_t> inputs_of(const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u,
                           const at::Tensor& state) {
  return {k.data_ptr<scalar_t>(), v.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(), u.data_ptr<scalar_t>(),
          state.data_ptr<scalar_t>(), k.size(0), k.size(1), k.size(2)};
}

int num_threads_for(int64_t elements) {
  return elements >= kMinParallelElements ? std::max(1, at::get_num_threads()) : 1;
}

template <typename scalar_t>
void forward_all(const Inputs<scalar_t>& in, scalar_t* y, scalar_t* state_out) {
  constexpr int W = kLanes<scalar_t>;
  const int64_t blocks = (in.C + W - 1) / W;
  const int threads = num_threads_for(in.B * in.T * in.C);
#pragma omp parallel for num_threads(threads) schedule(dynamic) if (threads > 1)
  for (int64_t item = 0; item < in.B * blocks; ++item) {
    const int64_t b = item / blocks, c0 = (item % blocks) * W;
    scan_block<Scan::kOutput>(in, b, c0, in.state + b * 3 * in.C + c0, in.C, 0, in.T, y, state_out,
                              static_cast<scalar_t*>(nullptr), static_cast<const scalar_t*>(nullptr));
  }
}

// g.glw and g.gu receive per-row partials; gw and gu (C) their sums over the batch.
template <typename scalar_t>
void backward_all(const Inputs<scalar_t>& in, const Grads<scalar_t>& g, scalar_t* gw, scalar_t* gu) {
  constexpr int W = kLanes<scalar_t>;
  const int64_t B = in.B, C = in.C, blocks = (C + W - 1) / W;
  const int threads = num_threads_for(B * in.T * C);
#pragma omp parallel num_threads(threads) if (threads > 1)
  {
    BackwardScratch<scalar_t> scratch(in.T);  // one per thread, reused per block
#pragma omp for schedule(dynamic)
    for (int64_t item = 0; item < B * blocks; ++item) {
      backward_block(in, g, item / blocks, (item % blocks) * W, scratch);
    }
  }
  // Row 0, then row 1, ...: a fixed order, so gw and gu do not depend on how rows were spread over threads
  // (at::sum may split a reduction differently for different thread counts).
  for (int64_t c = 0; c < C; ++c) gw[c] = gu[c] = 0;
  for (int64_t b = 0; b < B; ++b) {
    for (int64_t c = 0; c < C; ++c) {
      gw[c] += g.glw[b * C + c];
      gu[c] += g.gu[b * C + c];
    }
  }
  for (int64_t c = 0; c < C; ++c) gw[c] *= -std::exp(in.w[c]);  // d lw / d w = -exp(w) (lw = -exp(w))
}

}  // namespace

template <typename scalar_t>
void wkv4_scan_in_place(const scalar_t* k, const scalar_t* v, const scalar_t* w, const scalar_t* u, int64_t T,
                        int64_t C, scalar_t* state, scalar_t* y) {
  constexpr int W = kLanes<scalar_t>;
  const Inputs<scalar_t> in{k, v, w, u, state, 1, T, C};
  // scan_block reads a block's state into registers before it writes any of it back, so the state may be
  // read and written in place.
  for (int64_t c0 = 0; c0 < C; c0 += W) {
    scan_block<Scan::kOutput>(in, 0, c0, state + c0, C, 0, T, y, state, static_cast<scalar_t*>(nullptr),
                              static_cast<const scalar_t*>(nullptr));
  }
}
template void wkv4_scan_in_place<float>(const float*, const float*, const float*, const float*, int64_t, int64_t,
                                        float*, float*);
template void wkv4_scan_in_place<double>(const double*, const double*, const double*, const double*, int64_t,
                                         int64_t, double*, double*);

std::tuple<at::Tensor, at::Tensor> wkv4_forward(const at::Tensor& k_in, const at::Tensor& v_in,
                                                const at::Tensor& w_in, const at::Tensor& u_in,
                                                const at::Tensor& state_in) {
  check_inputs("wkv4_forward", k_in, v_in, w_in, u_in, state_in);
  const at::Tensor k = k_in.contiguous(), v = v_in.contiguous(), w = w_in.contiguous(), u = u_in.contiguous(),
                   state = state_in.contiguous();
  at::Tensor y = at::empty_like(v, at::MemoryFormat::Contiguous);
  at::Tensor state_out = at::empty_like(state, at::MemoryFormat::Contiguous);
  const int64_t B = k.size(0), T = k.size(1), C = k.size(2);
  if (T == 0) state_out.copy_(state);
  if (T == 0 || B == 0 || C == 0) return {y, state_out};

  AT_DISPATCH_FLOATING_TYPES(k.scalar_type(), "wkv4_forward", [&] {
    forward_all(inputs_of<scalar_t>(k, v, w, u, state), y.data_ptr<scalar_t>(), state_out.data_ptr<scalar_t>());
  });
  return {y, state_out};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv4_backward(
    const at::Tensor& k_in, const at::Tensor& v_in, const at::Tensor& w_in, const at::Tensor& u_in,
    const at::Tensor& state_in, const at::Tensor& grad_y_in, const at::Tensor& grad_state_in) {
  check_inputs("wkv4_backward", k_in, v_in, w_in, u_in, state_in);
  TORCH_CHECK(grad_y_in.sizes() == k_in.sizes(), "wkv4_backward: grad_y must be (B,T,C) like k ", k_in.sizes(),
              ", got ", grad_y_in.sizes());
  TORCH_CHECK(grad_state_in.sizes() == state_in.sizes(), "wkv4_backward: grad_state must be (B,3,C) like state ",
              state_in.sizes(), ", got ", grad_state_in.sizes());
  for (const at::Tensor* t : {&grad_y_in, &grad_state_in}) {
    TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == k_in.scalar_type(),
                "wkv4_backward: gradients must be CPU tensors of dtype ", k_in.scalar_type(), ", got ",
                t->scalar_type(), " on ", t->device());
  }
  const at::Tensor k = k_in.contiguous(), v = v_in.contiguous(), w = w_in.contiguous(), u = u_in.contiguous(),
                   state = state_in.contiguous(), grad_y = grad_y_in.contiguous(),
                   grad_state = grad_state_in.contiguous();
  const int64_t B = k.size(0), T = k.size(1), C = k.size(2);
  at::Tensor gk = at::empty_like(k, at::MemoryFormat::Contiguous);
  at::Tensor gv = at::empty_like(v, at::MemoryFormat::Contiguous);
  at::Tensor gstate0 = at::empty_like(state, at::MemoryFormat::Contiguous);
  if (T == 0 || B == 0 || C == 0) {  // nothing ran: the state passes through unchanged
    gstate0.copy_(grad_state);
    return {gk, gv, at::zeros_like(w, at::MemoryFormat::Contiguous), at::zeros_like(u, at::MemoryFormat::Contiguous),
            gstate0};
  }
  // Per-(b, c) partial sums of the shared parameters' gradients (reduced over b by backward_all).
  at::Tensor glw_rows = at::empty({B, C}, k.options());
  at::Tensor gu_rows = at::empty({B, C}, k.options());
  at::Tensor gw = at::empty_like(w, at::MemoryFormat::Contiguous);
  at::Tensor gu = at::empty_like(u, at::MemoryFormat::Contiguous);

  AT_DISPATCH_FLOATING_TYPES(k.scalar_type(), "wkv4_backward", [&] {
    const Grads<scalar_t> g{grad_y.data_ptr<scalar_t>(), grad_state.data_ptr<scalar_t>(),
                            gk.data_ptr<scalar_t>(),     gv.data_ptr<scalar_t>(),
                            gstate0.data_ptr<scalar_t>(), glw_rows.data_ptr<scalar_t>(),
                            gu_rows.data_ptr<scalar_t>()};
    backward_all(inputs_of<scalar_t>(k, v, w, u, state), g, gw.data_ptr<scalar_t>(), gu.data_ptr<scalar_t>());
  });
  return {gk, gv, gw, gu, gstate0};
}

}  // namespace drwkv
