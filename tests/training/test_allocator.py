"""The trainer's allocator policy: applying it is safe, idempotent, and leaves tensors working."""
import torch

from drwkv.training.allocator import keep_freed_memory


def test_keep_freed_memory_is_idempotent_and_harmless():
    first = keep_freed_memory()
    assert keep_freed_memory() == first
    big = torch.ones(64, 600, 448)  # above glibc's largest mmap threshold (32 MiB)
    assert float(big.sum()) == big.numel()
    del big
    assert float(torch.ones(64, 600, 448).sum()) == 64 * 600 * 448
