// The fused residual dropout of the RWKV blocks (see dropout.h). torch's dropout draws a Bernoulli
// tensor (about as slow per element as the rest of a block's elementwise work together), multiplies,
// stores the mask for the backward, and the residual add is another pass. Here the mask of element i is
// a counter-based hash of (seed, i): one pass forward, one backward that recomputes it, nothing stored,
// and the same mask whatever the thread count. The hash is 32-bit integer arithmetic (murmur3's
// finaliser, twice, with the two halves of the seed), which the compiler vectorises.
#include "dropout.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <cstdint>

namespace drwkv {
namespace {

constexpr int64_t kGrain = int64_t(1) << 15;

inline uint32_t fmix32(uint32_t h) {
  h ^= h >> 16;
  h *= 0x85ebca6bu;
  h ^= h >> 13;
  h *= 0xc2b2ae35u;
  h ^= h >> 16;
  return h;
}

// Element i (i < 2^32) is kept where hash(i) >> 8 >= threshold = p * 2^24.
struct Mask {
  uint32_t lo, hi;
  int32_t threshold;
  Mask(double p, int64_t seed)
      : lo(uint32_t(uint64_t(seed))), hi(uint32_t(uint64_t(seed) >> 32)),
        threshold(int32_t(std::min(p, 1.0) * double(1 << 24))) {}
};

inline int32_t hash24(uint32_t i, uint32_t lo, uint32_t hi) { return int32_t(fmix32(fmix32(i ^ lo) + hi) >> 8); }

// 32-bit lanes throughout (index, hash, comparison of 24-bit values), so that the loops vectorise.
template <typename scalar_t>
void forward_range(const scalar_t* __restrict__ X, const scalar_t* __restrict__ O, scalar_t* __restrict__ R,
                   const Mask mask, const scalar_t scale, int64_t i0, int64_t i1) {
  const uint32_t start = uint32_t(i0), lo = mask.lo, hi = mask.hi;
  const int32_t threshold = mask.threshold;
  const int64_t n = i1 - i0;
  X += i0, O += i0, R += i0;
#pragma omp simd
  for (int64_t j = 0; j < n; ++j) {
    R[j] = X[j] + O[j] * (hash24(start + uint32_t(j), lo, hi) >= threshold ? scale : scalar_t(0));
  }
}

template <typename scalar_t>
void backward_range(const scalar_t* __restrict__ G, scalar_t* __restrict__ R, const Mask mask, const scalar_t scale,
                    int64_t i0, int64_t i1) {
  const uint32_t start = uint32_t(i0), lo = mask.lo, hi = mask.hi;
  const int32_t threshold = mask.threshold;
  const int64_t n = i1 - i0;
  G += i0, R += i0;
#pragma omp simd
  for (int64_t j = 0; j < n; ++j) {
    R[j] = G[j] * (hash24(start + uint32_t(j), lo, hi) >= threshold ? scale : scalar_t(0));
  }
}

void check(const char* op, double p, int64_t n) {
  TORCH_CHECK(p >= 0.0 && p < 1.0, op, ": p must be in [0, 1), got ", p);
  TORCH_CHECK(n <= (int64_t(1) << 32), op, ": at most 2^32 elements, got ", n);
}

}  // namespace

at::Tensor residual_dropout_forward(const at::Tensor& x_, const at::Tensor& out_, double p, int64_t seed) {
  TORCH_CHECK(x_.device().is_cpu() && out_.device().is_cpu(), "residual_dropout: x and out must be CPU tensors");
  TORCH_CHECK(x_.scalar_type() == at::kFloat || x_.scalar_type() == at::kDouble,
              "residual_dropout: x must be float32 or float64, got ", x_.scalar_type());
  TORCH_CHECK(out_.scalar_type() == x_.scalar_type(), "residual_dropout: out must have x's dtype ",
              x_.scalar_type(), ", got ", out_.scalar_type());
  TORCH_CHECK(out_.sizes() == x_.sizes(), "residual_dropout: out must have x's shape ", x_.sizes(), ", got ",
              out_.sizes());
  check("residual_dropout", p, x_.numel());
  const at::Tensor x = x_.contiguous(), out = out_.contiguous();
  at::Tensor result = at::empty_like(x, at::MemoryFormat::Contiguous);
  const Mask mask(p, seed);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "residual_dropout", [&] {
    const scalar_t* X = x.data_ptr<scalar_t>();
    const scalar_t* O = out.data_ptr<scalar_t>();
    scalar_t* R = result.data_ptr<scalar_t>();
    const scalar_t scale = scalar_t(1.0 / (1.0 - p));
    at::parallel_for(0, x.numel(), kGrain,
                     [&](int64_t i0, int64_t i1) { forward_range(X, O, R, mask, scale, i0, i1); });
  });
  return result;
}

at::Tensor residual_dropout_backward(const at::Tensor& grad_, double p, int64_t seed) {
  TORCH_CHECK(grad_.device().is_cpu() && (grad_.scalar_type() == at::kFloat || grad_.scalar_type() == at::kDouble),
              "residual_dropout_backward: grad must be a float32 or float64 CPU tensor");
  check("residual_dropout_backward", p, grad_.numel());
  const at::Tensor grad = grad_.contiguous();
  at::Tensor result = at::empty_like(grad, at::MemoryFormat::Contiguous);
  const Mask mask(p, seed);
  AT_DISPATCH_FLOATING_TYPES(grad.scalar_type(), "residual_dropout_backward", [&] {
    const scalar_t* G = grad.data_ptr<scalar_t>();
    scalar_t* R = result.data_ptr<scalar_t>();
    const scalar_t scale = scalar_t(1.0 / (1.0 - p));
    at::parallel_for(0, grad.numel(), kGrain, [&](int64_t i0, int64_t i1) { backward_range(G, R, mask, scale, i0, i1); });
  });
  return result;
}

}  // namespace drwkv
