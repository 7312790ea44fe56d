"""WKV4: the op (``op``) and its per-token definition (``reference``)."""
from drwkv.ops.wkv4.op import wkv4, wkv4_initial_state

__all__ = ["wkv4", "wkv4_initial_state"]
