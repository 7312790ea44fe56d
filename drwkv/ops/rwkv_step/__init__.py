"""The fused recurrent step of a Decision-RWKV model (``op``); its reference is the model's Python step,
``DecisionModel.step(..., fused=False)``."""
from drwkv.ops.rwkv_step.op import FusedStep, fused_step_unavailable, packing_order

__all__ = ["FusedStep", "fused_step_unavailable", "packing_order"]
