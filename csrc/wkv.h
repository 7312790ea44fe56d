// Declarations of drwkv's CPU WKV kernels. The op schemas live in ops.cpp (one place);
// each kernel family lives in its own file (wkv4.cpp, wkv6.cpp for v5 and v6).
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
// (the recurrent step, rwkv_step.cpp): k, v, y (T,C); w, u (C); state (3,C) = (aa, bb, pp), updated in place.
template <typename scalar_t>
void wkv4_scan_in_place(const scalar_t* k, const scalar_t* v, const scalar_t* w, const scalar_t* u, int64_t T,
                        int64_t C, scalar_t* state, scalar_t* y);

// WKV5: r, k, v (B,T,H,N); w, u (H,N); state (B,H,N,N), key index first. Returns (y, final_state).
std::tuple<at::Tensor, at::Tensor> wkv5_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v,
                                                const at::Tensor& w, const at::Tensor& u, const at::Tensor& state);
// Returns (grad_r, grad_k, grad_v, grad_w, grad_u, grad_state).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv5_backward(
    const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u,
    const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state);

// WKV6: as WKV5 but w is (B,T,H,N), one decay per token.
std::tuple<at::Tensor, at::Tensor> wkv6_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v,
                                                const at::Tensor& w, const at::Tensor& u, const at::Tensor& state);
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv6_backward(
    const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u,
    const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state);

}  // namespace drwkv
