// Declarations of drwkv's fused token-shift mix (csrc/token_mix/token_mix.cpp): the RWKV input of every projection,
// lerp(x_{t-1}, x_t, weight), for n weights at once, with its own backward.
#pragma once
#include <ATen/ATen.h>
#include <optional>
#include <tuple>

namespace drwkv {

// x (B,T,C), prev (B,C) = the token before x[:, 0], mix (n,C), lora (n,B,T,C) or none.
// out[i,b,t] = s + (x[b,t] - s) * (mix[i] - lora[i,b,t]) with s = x[b,t-1] (prev[b] at t = 0): (n,B,T,C).
at::Tensor token_mix_forward(const at::Tensor& x, const at::Tensor& prev, const at::Tensor& mix,
                             const std::optional<at::Tensor>& lora);
// Returns (grad_x, grad_prev, grad_mix, grad_lora); grad_lora is an empty tensor when lora is none.
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> token_mix_backward(
    const at::Tensor& x, const at::Tensor& prev, const at::Tensor& mix, const std::optional<at::Tensor>& lora,
    const at::Tensor& grad_out);
// The same backward with a lora, writing grad_lora over grad_out (contiguous), which it no longer needs:
// one (n,B,T,C) tensor fewer at the peak of a training backward. Returns (grad_x, grad_prev, grad_mix).
std::tuple<at::Tensor, at::Tensor, at::Tensor> token_mix_backward_inplace(
    const at::Tensor& x, const at::Tensor& prev, const at::Tensor& mix, const at::Tensor& lora,
    at::Tensor& grad_out);

}  // namespace drwkv
