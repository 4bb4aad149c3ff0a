"""argparse value types shared by the CLIs (one-line errors, no traceback): counts, sizes, probabilities."""
from __future__ import annotations

import argparse
import math

__all__ = ["nonneg_int", "pos_int", "pos_float", "prob", "ESTIMATORS", "DEFAULT_ESTIMATOR"]

ESTIMATORS = ("samples", "kernel")
"""``--estimator`` of onboard, the mission launcher and experiments vehicles: the paper's sample
map, or the kernel map (docs/ALGORITHM.md). One list, since the launcher passes it on."""
DEFAULT_ESTIMATOR = "kernel"
"""The kernel map (since session 12, when it met issue 14's bounds on the report seeds); the
paper's sample map is ``--estimator samples``."""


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


def _number(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None


def pos_float(s: str) -> float:
    """A finite number > 0 (a cell size, a duration)."""
    v = _number(s)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {s}")
    return v


def prob(s: str) -> float:
    """A probability in [0, 1)."""
    v = _number(s)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {s}")
    return v
