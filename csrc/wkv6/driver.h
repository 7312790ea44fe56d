// The matrix-state WKV ops (WKV5, WKV6) on whole tensors: argument checks, allocation, the OpenMP loop over
// (batch, head) pairs, and dispatch on dtype and head size, around the per-pair recurrences of kernel.h.
// wkv5/wkv5.cpp and wkv6/wkv6.cpp each instantiate one decay kind (PER_TOKEN_DECAY false, true).
#pragma once

#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <array>
#include <tuple>
#include <type_traits>
#include <vector>

#include "common/aligned_buffer.h"
#include "wkv6/backward.h"
#include "wkv6/kernel.h"

namespace drwkv {
namespace wkv56 {

// Below this many state-element updates (pairs * T * N * N) a call runs on the calling thread: the
// recurrent inference step (T = 1) must not pay for starting an OpenMP region.
constexpr int64_t kParallelWork = int64_t(1) << 16;

inline void check_tensor(const char* op, const char* name, const at::Tensor& t, const at::Tensor& ref) {
  TORCH_CHECK(t.defined(), op, ": ", name, " is undefined");
  TORCH_CHECK(t.device().is_cpu(), op, ": ", name, " must be a CPU tensor, got ", t.device());
  TORCH_CHECK(t.scalar_type() == at::kFloat || t.scalar_type() == at::kDouble, op, ": ", name,
              " must be float32 or float64, got ", t.scalar_type());
  TORCH_CHECK(t.scalar_type() == ref.scalar_type(), op, ": ", name, " has dtype ", t.scalar_type(),
              " but r has ", ref.scalar_type());
}

inline void check_shape(const char* op, const char* name, const at::Tensor& t, at::IntArrayRef expected,
                 const char* layout) {
  TORCH_CHECK(t.sizes() == expected, op, ": ", name, " must be ", layout, " = ", expected, ", got ",
              t.sizes());
}

// Checks every argument; returns (B, T, H, N).
inline std::array<int64_t, 4> check_args(const char* op, bool per_token_decay, const at::Tensor& r,
                                  const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                                  const at::Tensor& u, const at::Tensor& state) {
  check_tensor(op, "r", r, r);
  TORCH_CHECK(r.dim() == 4, op, ": r must be (B,T,H,N), got ", r.sizes());
  const int64_t B = r.size(0), T = r.size(1), H = r.size(2), N = r.size(3);
  const char* names[] = {"k", "v", "w", "u", "state"};
  const at::Tensor* tensors[] = {&k, &v, &w, &u, &state};
  for (int i = 0; i < 5; ++i) check_tensor(op, names[i], *tensors[i], r);
  check_shape(op, "k", k, {B, T, H, N}, "(B,T,H,N) like r");
  check_shape(op, "v", v, {B, T, H, N}, "(B,T,H,N) like r");
  if (per_token_decay)
    check_shape(op, "w", w, {B, T, H, N}, "(B,T,H,N) like r");
  else
    check_shape(op, "w", w, {H, N}, "(H,N)");
  check_shape(op, "u", u, {H, N}, "(H,N)");
  check_shape(op, "state", state, {B, H, N, N}, "(B,H,N,N)");
  return {B, T, H, N};
}

// Runs body(pair, thread_scratch_index) for every (b, h) pair, in parallel when the work is large enough.
// make_scratch() is called once per thread, so scratch buffers are allocated once, not per pair.
template <typename MakeScratch, typename Body>
void for_each_pair(int64_t pairs, int64_t work, MakeScratch make_scratch, Body body) {
  const int threads = at::get_num_threads();
  if (threads <= 1 || pairs <= 1 || work < kParallelWork) {
    auto scratch = make_scratch();
    for (int64_t p = 0; p < pairs; ++p) body(p, scratch);
    return;
  }
  // Dynamic scheduling: on a shared machine one thread may be descheduled for a while, and the other
  // then takes over its pairs instead of idling at the barrier. Which thread computes a pair never
  // changes the pair's result, so the outputs stay independent of the schedule.
#pragma omp parallel num_threads(threads)
  {
    auto scratch = make_scratch();
#pragma omp for schedule(dynamic, 1)
    for (int64_t p = 0; p < pairs; ++p) body(p, scratch);
  }
}

template <bool PER_TOKEN_DECAY>
std::tuple<at::Tensor, at::Tensor> forward(const char* op, const at::Tensor& r_, const at::Tensor& k_,
                                           const at::Tensor& v_, const at::Tensor& w_, const at::Tensor& u_,
                                           const at::Tensor& state_) {
  const std::array<int64_t, 4> shape = check_args(op, PER_TOKEN_DECAY, r_, k_, v_, w_, u_, state_);
  const int64_t B = shape[0], T = shape[1], H = shape[2], N = shape[3];
  const at::Tensor r = r_.contiguous(), k = k_.contiguous(), v = v_.contiguous(), w = w_.contiguous(),
                   u = u_.contiguous(), state = state_.contiguous();
  at::Tensor y = at::empty({B, T, H, N}, r.options());
  at::Tensor s_out = at::empty({B, H, N, N}, r.options());
  AT_DISPATCH_FLOATING_TYPES(r.scalar_type(), "wkv56", [&] {
    Inputs<scalar_t> in{B, T, H, N, r.data_ptr<scalar_t>(), k.data_ptr<scalar_t>(), v.data_ptr<scalar_t>(),
                        w.data_ptr<scalar_t>(), u.data_ptr<scalar_t>(), state.data_ptr<scalar_t>()};
    scalar_t* yp = y.data_ptr<scalar_t>();
    scalar_t* sp = s_out.data_ptr<scalar_t>();
    dispatch_head_size(N, [&](auto nc) {
      constexpr int NC = decltype(nc)::value;
      for_each_pair(
          B * H, B * H * T * N * N, [&] { return AlignedBuffer<scalar_t>(2 * AlignedBuffer<scalar_t>::round_up(N)); },
          [&](int64_t p, AlignedBuffer<scalar_t>& scratch) {
            const int64_t b = p / H, h = p % H;
            scalar_t* S = sp + p * N * N;
            std::copy(in.state + p * N * N, in.state + (p + 1) * N * N, S);
            forward_pair<scalar_t, NC, PER_TOKEN_DECAY>(in, b, h, yp, S, scratch.data(),
                                                               scratch.data() + AlignedBuffer<scalar_t>::round_up(N));
          });
    });
  });
  return {y, s_out};
}

// Sums a contiguous (B,H,N) tensor over b, in order b = 0, 1, ...: unlike a library reduction, the
// summation order can never depend on the thread count.
inline at::Tensor sum_over_batch(const at::Tensor& parts) {
  const int64_t B = parts.size(0), HN = parts.size(1) * parts.size(2);
  at::Tensor total = at::zeros({parts.size(1), parts.size(2)}, parts.options());
  AT_DISPATCH_FLOATING_TYPES(parts.scalar_type(), "sum_over_batch", [&] {
    const scalar_t* src = parts.data_ptr<scalar_t>();
    scalar_t* dst = total.data_ptr<scalar_t>();
    for (int64_t b = 0; b < B; ++b)
      for (int64_t i = 0; i < HN; ++i) dst[i] += src[b * HN + i];
  });
  return total;
}

template <bool PER_TOKEN_DECAY>
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> backward(
    const char* op, const at::Tensor& r_, const at::Tensor& k_, const at::Tensor& v_, const at::Tensor& w_,
    const at::Tensor& u_, const at::Tensor& state_, const at::Tensor& gy_, const at::Tensor& gs_) {
  const std::array<int64_t, 4> shape = check_args(op, PER_TOKEN_DECAY, r_, k_, v_, w_, u_, state_);
  const int64_t B = shape[0], T = shape[1], H = shape[2], N = shape[3];
  check_tensor(op, "grad_y", gy_, r_);
  check_tensor(op, "grad_state", gs_, r_);
  check_shape(op, "grad_y", gy_, {B, T, H, N}, "(B,T,H,N) like r");
  check_shape(op, "grad_state", gs_, {B, H, N, N}, "(B,H,N,N)");
  const at::Tensor r = r_.contiguous(), k = k_.contiguous(), v = v_.contiguous(), w = w_.contiguous(),
                   u = u_.contiguous(), state = state_.contiguous(), gy = gy_.contiguous();
  at::Tensor dr = at::empty({B, T, H, N}, r.options());
  at::Tensor dk = at::empty_like(dr), dv = at::empty_like(dr);
  // v5's dw and du are sums over batch (and time): each pair writes its own partial sums, which are
  // reduced over the batch afterwards in a fixed order, so the result does not depend on the threads.
  at::Tensor dw_pairs = PER_TOKEN_DECAY ? at::empty_like(dr) : at::empty({B, H, N}, r.options());
  at::Tensor du_pairs = at::empty({B, H, N}, r.options());
  at::Tensor ds = gs_.contiguous().clone();
  AT_DISPATCH_FLOATING_TYPES(r.scalar_type(), "wkv56", [&] {
    Inputs<scalar_t> in{B, T, H, N, r.data_ptr<scalar_t>(), k.data_ptr<scalar_t>(), v.data_ptr<scalar_t>(),
                        w.data_ptr<scalar_t>(), u.data_ptr<scalar_t>(), state.data_ptr<scalar_t>()};
    const scalar_t* gyp = gy.data_ptr<scalar_t>();
    scalar_t *drp = dr.data_ptr<scalar_t>(), *dkp = dk.data_ptr<scalar_t>(), *dvp = dv.data_ptr<scalar_t>();
    scalar_t *dwp = dw_pairs.data_ptr<scalar_t>(), *dup = du_pairs.data_ptr<scalar_t>();
    scalar_t* dsp = ds.data_ptr<scalar_t>();
    dispatch_head_size(N, [&](auto nc) {
      constexpr int NC = decltype(nc)::value;
      for_each_pair(
          B * H, 3 * B * H * T * N * N,
          [&] { return AlignedBuffer<scalar_t>(Scratch<scalar_t>::size(T, N)); },
          [&](int64_t p, AlignedBuffer<scalar_t>& buf) {
            const int64_t b = p / H, h = p % H;
            const auto sc = Scratch<scalar_t>::carve(buf.data(), T, N);
            Grads<scalar_t> g{drp, dkp, dvp, PER_TOKEN_DECAY ? dwp : dwp + p * N, dup + p * N,
                                     dsp + p * N * N};
            backward_pair<scalar_t, NC, PER_TOKEN_DECAY>(in, gyp, b, h, g, sc);
          });
    });
  });
  at::Tensor du = sum_over_batch(du_pairs);
  at::Tensor dw = PER_TOKEN_DECAY ? dw_pairs : sum_over_batch(dw_pairs);
  return {dr, dk, dv, dw, du, ds};
}

}  // namespace wkv56
}  // namespace drwkv
