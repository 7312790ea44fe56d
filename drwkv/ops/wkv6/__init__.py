"""WKV6: the op (``op``), its per-token definition (``reference``), and the matrix-state contract it
shares with WKV5 (``matrix_state``)."""
from drwkv.ops.wkv6.op import wkv6

__all__ = ["wkv6"]
