"""Polling helpers for every test package (importable as ``polling`` through pytest's
``pythonpath = ["tests"]``)."""
from __future__ import annotations

import time
from typing import Callable, TypeVar

T = TypeVar("T")

__all__ = ["wait_for", "wait_or_fail"]


def wait_for(pred: Callable[[], T], timeout_s: float, poll_s: float = 0.05) -> T:
    """Call ``pred`` every ``poll_s`` until it returns a truthy value or ``timeout_s`` passes;
    return that value (or the falsy result of one last call)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(poll_s)
    return pred()


def wait_or_fail(pred: Callable[[], T], timeout_s: float, what: str = "condition",
                 poll_s: float = 0.05) -> T:
    """:func:`wait_for` that raises AssertionError naming ``what`` on timeout."""
    v = wait_for(pred, timeout_s, poll_s)
    if not v:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
    return v
