"""Offline training machinery shared by ``drwkv.train`` (single task) and ``drwkv.lifelong``."""
