// WKV6 CPU kernels (forward and backward): the matrix-state driver (driver.h) with one decay per token.
#include "wkv6/wkv6.h"

#include "wkv6/driver.h"

namespace drwkv {

std::tuple<at::Tensor, at::Tensor> wkv6_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v,
                                                const at::Tensor& w, const at::Tensor& u,
                                                const at::Tensor& state) {
  return wkv56::forward<true>("wkv6", r, k, v, w, u, state);
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv6_backward(
    const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u,
    const at::Tensor& state, const at::Tensor& grad_y, const at::Tensor& grad_state) {
  return wkv56::backward<true>("wkv6", r, k, v, w, u, state, grad_y, grad_state);
}

}  // namespace drwkv
