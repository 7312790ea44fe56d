// WKV5 CPU kernels (forward and backward): WKV6's matrix-state driver (wkv6/driver.h) with one decay
// vector per head for every step.
#include "wkv5/wkv5.h"

#include "wkv6/driver.h"

namespace drwkv {

std::tuple<at::Tensor, at::Tensor> wkv5_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v,
                                                const at::Tensor& w, const at::Tensor& u,
                                                const at::Tensor& state) {
  return wkv56::forward<false>("wkv5", r, k, v, w, u, state);
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv5_backward(
    const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u,
    const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state) {
  return wkv56::backward<false>("wkv5", r, k, v, w, u, state, grad_y, grad_state);
}

}  // namespace drwkv
