// WKV7 (RWKV-7's generalised delta rule) on the CPU: forward and exact backward. The per-pair
// recurrences are in kernel.h; the schema is registered with the others (see ops.cpp).
#pragma once
#include <ATen/ATen.h>
#include <tuple>

namespace drwkv {

// r, w, k, v, a, b: (B,T,H,N); state (B,H,N,N), key index first. w is the raw decay (each step
// multiplies row i of the state by exp(-exp(w[i]))). Returns (y, final_state).
std::tuple<at::Tensor, at::Tensor> wkv7_forward(const at::Tensor& r, const at::Tensor& w, const at::Tensor& k,
                                                const at::Tensor& v, const at::Tensor& a, const at::Tensor& b,
                                                const at::Tensor& state);
// Returns (grad_r, grad_w, grad_k, grad_v, grad_a, grad_b, grad_state).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv7_backward(
    const at::Tensor& r, const at::Tensor& w, const at::Tensor& k, const at::Tensor& v, const at::Tensor& a,
    const at::Tensor& b, const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state);

}  // namespace drwkv
