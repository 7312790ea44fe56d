// The one place where drwkv's operator schemas are defined and bound to their CPU kernels.
// Each op's kernels live in its folder, csrc/<op>/; its autograd, fake (meta) kernel and autocast rule are
// registered from Python, in drwkv/ops/<op>/op.py.
#include <Python.h>
#include <torch/library.h>

#include "norm_gate/norm_gate.h"
#include "rwkv_step/rwkv_step.h"
#include "token_mix/token_mix.h"
#include "wkv4/wkv4.h"
#include "wkv5/wkv5.h"
#include "wkv6/wkv6.h"
#include "wkv7/wkv7.h"

extern "C" {
// `import drwkv._C` loads this shared library, which runs the TORCH_LIBRARY registrations below.
PyObject* PyInit__C(void) {
  static struct PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
  return PyModule_Create(&module_def);
}
}

TORCH_LIBRARY(drwkv, m) {
  m.def("wkv4_forward(Tensor k, Tensor v, Tensor w, Tensor u, Tensor state) -> (Tensor, Tensor)");
  m.def(
      "wkv4_backward(Tensor k, Tensor v, Tensor w, Tensor u, Tensor state, Tensor grad_y, Tensor grad_state)"
      " -> (Tensor, Tensor, Tensor, Tensor, Tensor)");
  m.def("wkv5_forward(Tensor r, Tensor k, Tensor v, Tensor w, Tensor u, Tensor state) -> (Tensor, Tensor)");
  m.def(
      "wkv5_backward(Tensor r, Tensor k, Tensor v, Tensor w, Tensor u, Tensor state, Tensor grad_y,"
      " Tensor grad_state) -> (Tensor, Tensor, Tensor, Tensor, Tensor, Tensor)");
  m.def("wkv6_forward(Tensor r, Tensor k, Tensor v, Tensor w, Tensor u, Tensor state) -> (Tensor, Tensor)");
  m.def(
      "wkv6_backward(Tensor r, Tensor k, Tensor v, Tensor w, Tensor u, Tensor state, Tensor grad_y,"
      " Tensor grad_state) -> (Tensor, Tensor, Tensor, Tensor, Tensor, Tensor)");
  m.def(
      "wkv7_forward(Tensor r, Tensor w, Tensor k, Tensor v, Tensor a, Tensor b, Tensor state) -> (Tensor, Tensor)");
  m.def(
      "wkv7_backward(Tensor r, Tensor w, Tensor k, Tensor v, Tensor a, Tensor b, Tensor state, Tensor grad_y,"
      " Tensor grad_state) -> (Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor)");
  m.def("token_mix_forward(Tensor x, Tensor prev, Tensor mix, Tensor? lora) -> Tensor");
  m.def(
      "token_mix_backward(Tensor x, Tensor prev, Tensor mix, Tensor? lora, Tensor grad_out)"
      " -> (Tensor, Tensor, Tensor, Tensor)");
  m.def(
      "token_mix_backward_inplace(Tensor x, Tensor prev, Tensor mix, Tensor lora, Tensor(a!) grad_out)"
      " -> (Tensor, Tensor, Tensor)");
  m.def("group_norm_gate_forward(Tensor y, Tensor g, Tensor weight, Tensor bias, int groups, float eps) -> Tensor");
  m.def(
      "group_norm_gate_backward(Tensor y, Tensor g, Tensor weight, Tensor bias, int groups, float eps,"
      " Tensor grad_out) -> (Tensor, Tensor, Tensor, Tensor)");
  m.def("rwkv_pack(Tensor[] params, int[] dims, float[] scalars) -> Tensor");
  m.def(
      "rwkv_step(Tensor[] params, Tensor(a!) packed, Tensor(b!)[] state, Tensor returns_to_go, Tensor observations,"
      " Tensor timesteps, Tensor? actions, Tensor? action_timesteps) -> Tensor");
}

TORCH_LIBRARY_IMPL(drwkv, CPU, m) {
  m.impl("wkv4_forward", &drwkv::wkv4_forward);
  m.impl("wkv4_backward", &drwkv::wkv4_backward);
  m.impl("wkv5_forward", &drwkv::wkv5_forward);
  m.impl("wkv5_backward", &drwkv::wkv5_backward);
  m.impl("wkv6_forward", &drwkv::wkv6_forward);
  m.impl("wkv6_backward", &drwkv::wkv6_backward);
  m.impl("wkv7_forward", &drwkv::wkv7_forward);
  m.impl("wkv7_backward", &drwkv::wkv7_backward);
  m.impl("token_mix_forward", &drwkv::token_mix_forward);
  m.impl("token_mix_backward", &drwkv::token_mix_backward);
  m.impl("token_mix_backward_inplace", &drwkv::token_mix_backward_inplace);
  m.impl("group_norm_gate_forward", &drwkv::group_norm_gate_forward);
  m.impl("group_norm_gate_backward", &drwkv::group_norm_gate_backward);
  m.impl("rwkv_pack", &drwkv::rwkv_pack);
  m.impl("rwkv_step", &drwkv::rwkv_step);
}
