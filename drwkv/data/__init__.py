"""``python -m drwkv.data``: the short name of the datasets' command line (``drwkv.datasets.cli``)."""
from drwkv.datasets.cli import main

__all__ = ["main"]
