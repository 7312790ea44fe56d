// Declarations of the WKV4 CPU kernels (wkv4.cpp). The op schemas live in ops.cpp (one place).
#pragma once
#include <ATen/ATen.h>
#include <tuple>

namespace drwkv {

// WKV4: k, v (B,T,C); w, u (C); state (B,3,C) = (aa, bb, pp). Returns (y, final_state).
std::tuple<at::Tensor, at::Tensor> wkv4_forward(const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                                                const at::Tensor& u, const at::Tensor& state);
// Returns (grad_k, grad_v, grad_w, grad_u, grad_state).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv4_backward(
    const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u, const at::Tensor& state,
    const at::Tensor& grad_y, const at::Tensor& grad_state);

// The WKV4 forward of one batch row on raw pointers, serial, for callers that fuse it with other work
// (the recurrent step, csrc/rwkv_step/): k, v, y (T,C); w, u (C); state (3,C) = (aa, bb, pp), updated in place.
template <typename scalar_t>
void wkv4_scan_in_place(const scalar_t* k, const scalar_t* v, const scalar_t* w, const scalar_t* u, int64_t T,
                        int64_t C, scalar_t* state, scalar_t* y);

}  // namespace drwkv
