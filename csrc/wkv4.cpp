// placeholder until the WKV4 kernel lands
#include "wkv.h"
namespace drwkv {
std::tuple<at::Tensor, at::Tensor> wkv4_forward(const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                                                const at::Tensor& u, const at::Tensor& state) {
  TORCH_CHECK(false, "wkv4 not implemented yet");
}
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> wkv4_backward(
    const at::Tensor& k, const at::Tensor& v, const at::Tensor& w, const at::Tensor& u, const at::Tensor& state,
    const at::Tensor& grad_y, const at::Tensor& grad_state) {
  TORCH_CHECK(false, "wkv4 not implemented yet");
}
}  // namespace drwkv
