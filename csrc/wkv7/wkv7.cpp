// WKV7 CPU op: argument checks (shapes, dtypes, finite values), the decay factors, allocation, the
// OpenMP loop over (batch, head) pairs and the dispatch on dtype and head size. The recurrences are in
// kernel.h.
#include "wkv7/wkv7.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <array>
#include <algorithm>
#include <cstdlib>
#include <new>
#include <type_traits>
#include <vector>

#include "wkv7/kernel.h"

namespace drwkv {
namespace {

constexpr const char* kOp = "wkv7";
// Below this many state-element updates a call runs on the calling thread: the recurrent inference
// step (T = 1) must not pay for starting an OpenMP region.
constexpr int64_t kParallelWork = int64_t(1) << 16;

void check_tensor(const char* name, const at::Tensor& t, const at::Tensor& ref, at::IntArrayRef shape,
                  const char* layout) {
  TORCH_CHECK_VALUE(t.defined(), kOp, ": ", name, " is undefined");
  TORCH_CHECK_VALUE(t.device().is_cpu(), kOp, ": ", name, " must be a CPU tensor, got ", t.device());
  TORCH_CHECK_TYPE(t.scalar_type() == at::kFloat || t.scalar_type() == at::kDouble, kOp, ": ", name,
                   " must be float32 or float64, got ", t.scalar_type());
  TORCH_CHECK_TYPE(t.scalar_type() == ref.scalar_type(), kOp, ": ", name, " has dtype ", t.scalar_type(),
                   " but r has ", ref.scalar_type());
  TORCH_CHECK_VALUE(t.sizes() == shape, kOp, ": ", name, " must be ", layout, " = ", shape, ", got ", t.sizes());
}

// Checks every argument's device, dtype and shape; returns (B, T, H, N).
std::array<int64_t, 4> check_args(const std::vector<std::pair<const char*, const at::Tensor*>>& tokens,
                                  const at::Tensor& state) {
  const at::Tensor& r = *tokens[0].second;
  TORCH_CHECK_VALUE(r.defined() && r.dim() == 4, kOp, ": r must be (B,T,H,N), got ",
                    r.defined() ? r.sizes() : at::IntArrayRef{});
  const int64_t B = r.size(0), T = r.size(1), H = r.size(2), N = r.size(3);
  for (const auto& [name, t] : tokens) check_tensor(name, *t, r, {B, T, H, N}, "(B,T,H,N) like r");
  check_tensor("state", state, r, {B, H, N, N}, "(B,H,N,N)");
  return {B, T, H, N};
}

// Whether t holds only finite values: x - x is 0 for finite x and NaN for NaN and infinity, and NaN
// survives the sum.
template <typename scalar_t>
bool all_finite(const at::Tensor& t) {
  const at::Tensor c = t.contiguous();
  const scalar_t* p = c.data_ptr<scalar_t>();
  const int64_t n = c.numel();
  scalar_t acc = 0;
#pragma omp simd reduction(+ : acc)
  for (int64_t i = 0; i < n; ++i) acc += p[i] - p[i];
  return acc == scalar_t(0);
}

// A 64-byte aligned scratch array per thread, kept between calls: a fresh multi-megabyte allocation
// per call would cost a page fault per 4 KiB. (Eigen's vectorised exp computes elements one by one until
// its destination is aligned, hence the alignment.)
template <typename scalar_t>
scalar_t* thread_scratch(int64_t n) {
  struct Buffer {
    scalar_t* data = nullptr;
    int64_t size = 0;
    ~Buffer() { std::free(data); }
  };
  static thread_local Buffer buffer;
  if (buffer.size < n) {
    std::free(buffer.data);
    buffer.data = nullptr;
    buffer.size = 0;
    const size_t bytes = (std::max<int64_t>(n, 16) * sizeof(scalar_t) + 63) / 64 * 64;
    buffer.data = static_cast<scalar_t*>(std::aligned_alloc(64, bytes));
    if (buffer.data == nullptr) throw std::bad_alloc();
    buffer.size = n;
  }
  return buffer.data;
}

// Runs body(pair, scratch) for every (b, h) pair, in parallel when the work is large enough; scratch is
// allocated once per thread. Dynamic scheduling: which thread computes a pair never changes its result.
template <typename scalar_t, typename Body>
void for_each_pair(int64_t pairs, int64_t work, int64_t scratch_size, Body body) {
  const int threads = at::get_num_threads();
  if (threads <= 1 || pairs <= 1 || work < kParallelWork) {
    scalar_t* scratch = thread_scratch<scalar_t>(scratch_size);
    for (int64_t p = 0; p < pairs; ++p) body(p, scratch);
    return;
  }
#pragma omp parallel num_threads(threads)
  {
    scalar_t* scratch = thread_scratch<scalar_t>(scratch_size);
#pragma omp for schedule(dynamic, 1)
    for (int64_t p = 0; p < pairs; ++p) body(p, scratch);
  }
}

template <typename scalar_t>
wkv7::Inputs<scalar_t> make_inputs(const std::array<int64_t, 4>& shape, const std::array<at::Tensor, 7>& c) {
  return {shape[0], shape[1], shape[2], shape[3],
          c[0].data_ptr<scalar_t>(), c[1].data_ptr<scalar_t>(), c[2].data_ptr<scalar_t>(),
          c[3].data_ptr<scalar_t>(), c[4].data_ptr<scalar_t>(), c[5].data_ptr<scalar_t>(),
          c[6].data_ptr<scalar_t>()};
}

std::array<at::Tensor, 7> contiguous(const at::Tensor& r, const at::Tensor& w, const at::Tensor& k,
                                     const at::Tensor& v, const at::Tensor& a, const at::Tensor& b,
                                     const at::Tensor& state) {
  return {r.contiguous(), w.contiguous(), k.contiguous(), v.contiguous(),
          a.contiguous(), b.contiguous(), state.contiguous()};
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> wkv7_forward(const at::Tensor& r, const at::Tensor& w, const at::Tensor& k,
                                                const at::Tensor& v, const at::Tensor& a, const at::Tensor& b,
                                                const at::Tensor& state) {
  const auto shape = check_args({{"r", &r}, {"w", &w}, {"k", &k}, {"v", &v}, {"a", &a}, {"b", &b}}, state);
  const int64_t B = shape[0], T = shape[1], H = shape[2], N = shape[3];
  const std::array<at::Tensor, 7> c = contiguous(r, w, k, v, a, b, state);
  const char* names[] = {"r", "w", "k", "v", "a", "b", "state"};
  at::Tensor y = at::empty({B, T, H, N}, r.options());
  at::Tensor s_out = c[6].clone();
  AT_DISPATCH_FLOATING_TYPES(r.scalar_type(), "wkv7_forward", [&] {
    for (int i = 0; i < 7; ++i)
      TORCH_CHECK_VALUE(all_finite<scalar_t>(c[i]), kOp, ": ", names[i],
                        " has a non-finite value (NaN or infinity)");
    const wkv7::Inputs<scalar_t> in = make_inputs<scalar_t>(shape, c);
    scalar_t* yp = y.data_ptr<scalar_t>();
    scalar_t* sp = s_out.data_ptr<scalar_t>();
    wkv7::dispatch_head_size<scalar_t>(N, [&](auto lanes, auto nv) {
      using V = decltype(lanes);
      constexpr int NV = decltype(nv)::value;
      for_each_pair<scalar_t>(B * H, B * H * T * N * N, wkv7::forward_scratch(N), [&](int64_t p, scalar_t* scratch) {
        wkv7::forward_pair<scalar_t, V, NV>(in, p / H, p % H, yp, sp + p * N * N, scratch);
      });
    });
  });
  return {y, s_out};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv7_backward(
    const at::Tensor& r, const at::Tensor& w, const at::Tensor& k, const at::Tensor& v, const at::Tensor& a,
    const at::Tensor& b, const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state) {
  const auto shape = check_args(
      {{"r", &r}, {"w", &w}, {"k", &k}, {"v", &v}, {"a", &a}, {"b", &b}, {"grad_y", &grad_y}}, state);
  const int64_t B = shape[0], T = shape[1], H = shape[2], N = shape[3];
  check_tensor("grad_state", grad_state, r, {B, H, N, N}, "(B,H,N,N)");
  const std::array<at::Tensor, 7> c = contiguous(r, w, k, v, a, b, state);
  const at::Tensor gy = grad_y.contiguous(), gs = grad_state.contiguous();
  at::Tensor dr = at::empty({B, T, H, N}, r.options());
  at::Tensor dw = at::empty_like(dr), dk = at::empty_like(dr), dv = at::empty_like(dr);
  at::Tensor da = at::empty_like(dr), db = at::empty_like(dr);
  at::Tensor ds = at::empty({B, H, N, N}, r.options());
  AT_DISPATCH_FLOATING_TYPES(r.scalar_type(), "wkv7_backward", [&] {
    const wkv7::Inputs<scalar_t> in = make_inputs<scalar_t>(shape, c);
    const scalar_t* gyp = gy.data_ptr<scalar_t>();
    const scalar_t* gsp = gs.data_ptr<scalar_t>();
    scalar_t* dsp = ds.data_ptr<scalar_t>();
    const wkv7::Grads<scalar_t> g{dr.data_ptr<scalar_t>(), dw.data_ptr<scalar_t>(), dk.data_ptr<scalar_t>(),
                                  dv.data_ptr<scalar_t>(), da.data_ptr<scalar_t>(), db.data_ptr<scalar_t>()};
    wkv7::dispatch_head_size<scalar_t>(N, [&](auto lanes, auto nv) {
      using V = decltype(lanes);
      constexpr int NV = decltype(nv)::value;
      const wkv7::ScratchLayout layout(T, N);
      for_each_pair<scalar_t>(B * H, 4 * B * H * T * N * N, layout.total, [&](int64_t p, scalar_t* scratch) {
        wkv7::backward_pair<scalar_t, V, NV>(in, gyp, p / H, p % H, gsp + p * N * N, dsp + p * N * N, g,
                                             scratch);
      });
    });
  });
  return {dr, dw, dk, dv, da, db, ds};
}

}  // namespace drwkv
