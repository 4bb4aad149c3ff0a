"""argparse value types shared by the experiments CLIs (one-line errors, no traceback)."""
from __future__ import annotations

import argparse

__all__ = ["nonneg_int", "pos_int"]


def nonneg_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def pos_int(s: str) -> int:
    v = nonneg_int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v
