// The fused residual dropout of the RWKV blocks (see dropout.h). torch's dropout draws a Bernoulli
// tensor (about as slow per element as the rest of a block's elementwise work together), multiplies,
// stores the mask for the backward, and the residual add is another pass. Here the mask of element i is
// a counter-based hash of (seed, i): one pass forward, one backward that recomputes it, nothing stored,
// and the same mask whatever the thread count. The hash is 32-bit integer arithmetic (murmur3's
// finaliser, twice, with the two halves of the seed), which the compiler vectorises.
#include "dropout.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <cmath>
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

struct Mask {
  uint32_t lo, hi, threshold;  // keep element i where (hash(i) >> 8) >= threshold = p * 2^24
  Mask(double p, int64_t seed)
      : lo(uint32_t(uint64_t(seed))), hi(uint32_t(uint64_t(seed) >> 32)),
        threshold(uint32_t(std::min(p, 1.0) * double(1 << 24))) {}
  inline bool keep(int64_t i) const {
    const uint32_t h = fmix32(fmix32(uint32_t(i) ^ lo) + (hi ^ uint32_t(uint64_t(i) >> 32)));
    return (h >> 8) >= threshold;
  }
};

template <typename scalar_t>
void forward_range(const scalar_t* __restrict__ X, const scalar_t* __restrict__ O, scalar_t* __restrict__ R,
                   const Mask& mask, scalar_t scale, int64_t i0, int64_t i1) {
#pragma omp simd
  for (int64_t i = i0; i < i1; ++i) R[i] = X[i] + (mask.keep(i) ? O[i] * scale : scalar_t(0));
}

template <typename scalar_t>
void backward_range(const scalar_t* __restrict__ G, scalar_t* __restrict__ R, const Mask& mask, scalar_t scale,
                    int64_t i0, int64_t i1) {
#pragma omp simd
  for (int64_t i = i0; i < i1; ++i) R[i] = mask.keep(i) ? G[i] * scale : scalar_t(0);
}

void check_p(const char* op, double p) {
  TORCH_CHECK(p >= 0.0 && p < 1.0, op, ": p must be in [0, 1), got ", p);
}

}  // namespace

at::Tensor residual_dropout_forward(const at::Tensor& x_, const at::Tensor& out_, double p, int64_t seed) {
  check_p("residual_dropout", p);
  TORCH_CHECK(x_.device().is_cpu() && out_.device().is_cpu(), "residual_dropout: x and out must be CPU tensors");
  TORCH_CHECK(x_.scalar_type() == at::kFloat || x_.scalar_type() == at::kDouble,
              "residual_dropout: x must be float32 or float64, got ", x_.scalar_type());
  TORCH_CHECK(out_.scalar_type() == x_.scalar_type(), "residual_dropout: out must have x's dtype ",
              x_.scalar_type(), ", got ", out_.scalar_type());
  TORCH_CHECK(out_.sizes() == x_.sizes(), "residual_dropout: out must have x's shape ", x_.sizes(), ", got ",
              out_.sizes());
  const at::Tensor x = x_.contiguous(), out = out_.contiguous();
  at::Tensor result = at::empty_like(x, at::MemoryFormat::Contiguous);
  const Mask mask(p, seed);
  const int64_t n = x.numel();
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "residual_dropout", [&] {
    const scalar_t* X = x.data_ptr<scalar_t>();
    const scalar_t* O = out.data_ptr<scalar_t>();
    scalar_t* R = result.data_ptr<scalar_t>();
    const scalar_t scale = scalar_t(1.0 / (1.0 - p));
    at::parallel_for(0, n, kGrain, [&](int64_t i0, int64_t i1) { forward_range(X, O, R, mask, scale, i0, i1); });
  });
  return result;
}

at::Tensor residual_dropout_backward(const at::Tensor& grad_, double p, int64_t seed) {
  check_p("residual_dropout_backward", p);
  TORCH_CHECK(grad_.device().is_cpu() && (grad_.scalar_type() == at::kFloat || grad_.scalar_type() == at::kDouble),
              "residual_dropout_backward: grad must be a float32 or float64 CPU tensor");
  const at::Tensor grad = grad_.contiguous();
  at::Tensor result = at::empty_like(grad, at::MemoryFormat::Contiguous);
  const Mask mask(p, seed);
  const int64_t n = grad.numel();
  AT_DISPATCH_FLOATING_TYPES(grad.scalar_type(), "residual_dropout_backward", [&] {
    const scalar_t* G = grad.data_ptr<scalar_t>();
    scalar_t* R = result.data_ptr<scalar_t>();
    const scalar_t scale = scalar_t(1.0 / (1.0 - p));
    at::parallel_for(0, n, kGrain, [&](int64_t i0, int64_t i1) { backward_range(G, R, mask, scale, i0, i1); });
  });
  return result;
}

}  // namespace drwkv
