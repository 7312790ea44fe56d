"""Loads drwkv's compiled C++ library (which registers ``torch.ops.drwkv.*``), or says how to build it."""
try:
    from drwkv import _C  # noqa: F401
except ImportError as error:  # pragma: no cover - exercised only on a broken install
    raise ImportError(
        "drwkv's C++ extension (drwkv._C) is not built or does not match the installed torch "
        f"({error}). Build it from the repository root with:\n"
        "    pip install -r requirements.txt && pip install -e .\n"
        "(rebuild after changing torch or editing csrc/)."
    ) from error
