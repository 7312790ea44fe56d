// Declarations of the WKV6 CPU kernels (wkv6.cpp). The op schemas live in ops.cpp (one place).
#pragma once
#include <ATen/ATen.h>
#include <tuple>

namespace drwkv {

// WKV6: r, k, v, w (B,T,H,N), one decay per token; u (H,N); state (B,H,N,N), key index first.
// Returns (y, final_state).
std::tuple<at::Tensor, at::Tensor> wkv6_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v,
                                                const at::Tensor& w, const at::Tensor& u, const at::Tensor& state);
// Returns (grad_r, grad_k, grad_v, grad_w, grad_u, grad_state).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv6_backward(
    const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u,
    const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state);

}  // namespace drwkv
