"""The WKV ops' per-token PyTorch references under the ops' names (``reference.wkv6(...)`` beside
``ops.wkv6(...)``), for the models' ``wkv_impl="reference"`` and for tests and benchmarks that compare an
op with its definition. Each reference is defined in its op's folder (``drwkv/ops/<op>/reference.py``).
"""
from drwkv.ops.wkv4.reference import WKV4_EMPTY_EXPONENT, wkv4, wkv4_initial_state
from drwkv.ops.wkv5.reference import wkv5
from drwkv.ops.wkv6.reference import wkv6
from drwkv.ops.wkv7.reference import wkv7

__all__ = ["WKV4_EMPTY_EXPONENT", "wkv4", "wkv4_initial_state", "wkv5", "wkv6", "wkv7"]
