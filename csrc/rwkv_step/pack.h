// Packing a model's parameters into the fused step's buffer (pack.cpp), and the parameter signature
// (version counter, storage pointer) the step compares to decide whether to re-pack.
#pragma once

#include <ATen/ATen.h>

#include <cstdint>

#include "rwkv_step/layout.h"

namespace drwkv {
namespace fused_step {

int64_t version_of(const at::Tensor& t);
int64_t pointer_of(const at::Tensor& t);
// Every parameter is a defined CPU tensor of `dtype` (TypeError naming the parameter otherwise).
void check_params(const char* op, at::TensorList params, at::ScalarType dtype);
// Packs the values and writes the signature into a buffer whose header is already written
// (float and double are instantiated).
template <typename T>
void pack_into(at::TensorList params, const Dims& d, uint8_t* base);

}  // namespace fused_step
}  // namespace drwkv
