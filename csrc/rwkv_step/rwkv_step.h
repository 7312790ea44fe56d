// Declarations of the fused recurrent step of a Decision-RWKV policy (csrc/rwkv_step/): one call per
// action runs the trajectory embedding, every RWKV block (v4, v5, v6 or v7) and the action head.
#pragma once
#include <ATen/ATen.h>
#include <optional>
#include <vector>

namespace drwkv {

// Packs a model's parameters (in the order drwkv/ops/rwkv_step/op.py lists them) into one byte buffer laid
// out for rwkv_step. dims = (version, layers, embed C, heads H, head size N, channel-mix hidden F, mix
// LoRA rank R, decay LoRA rank D, state dim S, action dim A, timestep table rows E, then v7's low-rank
// sizes of a, g and the value residual); scalars = (max_action,
// embedding LayerNorm eps, head LayerNorm eps, then per layer ln1 eps, ln2 eps, GroupNorm eps).
at::Tensor rwkv_pack(at::TensorList params, c10::IntArrayRef dims, c10::ArrayRef<double> scalars);

// One action: feeds the pending action a_{t-1} (if given) and R_t, s_t through the model from the
// recurrent state (3 tensors per layer, updated in place) and returns a_t (B, A). The packed buffer is
// re-packed in place first if any parameter changed (version counter or storage) since it was packed.
at::Tensor rwkv_step(at::TensorList params, const at::Tensor& packed, at::TensorList state,
                     const at::Tensor& returns_to_go, const at::Tensor& observations, const at::Tensor& timesteps,
                     const std::optional<at::Tensor>& actions, const std::optional<at::Tensor>& action_timesteps);

}  // namespace drwkv
