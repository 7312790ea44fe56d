"""WKV5: the op (``op``) and its per-token definition (``reference``)."""
from drwkv.ops.wkv5.op import wkv5

__all__ = ["wkv5"]
