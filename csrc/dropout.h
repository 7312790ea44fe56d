// Declarations of drwkv's fused residual dropout (csrc/dropout.cpp): x + dropout(out) in one pass, with a
// mask that is a hash of (seed, element index) and so is recomputed by the backward instead of stored.
#pragma once
#include <ATen/ATen.h>

namespace drwkv {

// x + out * keep / (1 - p), keep[i] = 1 where the hash of (seed, i) is at least p (probability 1 - p, to
// 2^-24); at most 2^32 elements.
// x and out have one shape; i is the element's index in that shape's row-major order.
at::Tensor residual_dropout_forward(const at::Tensor& x, const at::Tensor& out, double p, int64_t seed);
// grad_out of the forward's `out` for grad (its `x` gets grad itself): grad * keep / (1 - p).
at::Tensor residual_dropout_backward(const at::Tensor& grad, double p, int64_t seed);

}  // namespace drwkv
