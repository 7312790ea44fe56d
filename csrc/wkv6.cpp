// placeholder until the WKV5/WKV6 kernels land
#include "wkv.h"
namespace drwkv {
using T2 = std::tuple<at::Tensor, at::Tensor>;
using T6 = std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;
T2 wkv5_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                const at::Tensor& u, const at::Tensor& state) { TORCH_CHECK(false, "todo"); }
T6 wkv5_backward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                 const at::Tensor& u, const at::Tensor& state, const at::Tensor& gy, const at::Tensor& gs) {
  TORCH_CHECK(false, "todo");
}
T2 wkv6_forward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                const at::Tensor& u, const at::Tensor& state) { TORCH_CHECK(false, "todo"); }
T6 wkv6_backward(const at::Tensor& r, const at::Tensor& k, const at::Tensor& v, const at::Tensor& w,
                 const at::Tensor& u, const at::Tensor& state, const at::Tensor& gy, const at::Tensor& gs) {
  TORCH_CHECK(false, "todo");
}
}  // namespace drwkv
