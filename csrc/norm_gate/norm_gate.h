// Declarations of drwkv's fused GroupNorm + SiLU gate (csrc/norm_gate/norm_gate.cpp): the output of the v5/v6 time
// mix before its output projection, GroupNorm(y) * silu(g), in one pass forward and one backward.
#pragma once
#include <ATen/ATen.h>
#include <tuple>

namespace drwkv {

// y, g (M, C) with C = groups * N; weight, bias (C). Normalises each group of N consecutive channels of
// a row (mean and biased variance, eps inside the square root), applies the per-channel affine map, and
// multiplies by silu(g): out (M, C).
at::Tensor group_norm_gate_forward(const at::Tensor& y, const at::Tensor& g, const at::Tensor& weight,
                                   const at::Tensor& bias, int64_t groups, double eps);
// Returns (grad_y, grad_g, grad_weight, grad_bias).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> group_norm_gate_backward(
    const at::Tensor& y, const at::Tensor& g, const at::Tensor& weight, const at::Tensor& bias, int64_t groups,
    double eps, const at::Tensor& grad_out);

}  // namespace drwkv
