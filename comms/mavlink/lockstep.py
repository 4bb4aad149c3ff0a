"""The lockstep wire rule, once (docs/SIM_VEHICLE.md "Lockstep"): the simulator ends period k with
``SYSTEM_TIME{time_boot_ms = T_k}``; the agent answers with a SYSTEM_TIME of the same
``time_boot_ms``. Both sides stamp and recognise period ends with these two functions."""
from __future__ import annotations

__all__ = ["marker_ms", "is_period_end_ms"]


def marker_ms(t_s: float) -> int:
    """``time_boot_ms`` of the end-of-period marker at vehicle time ``t_s`` (rounded, 32-bit)."""
    return int(round(t_s * 1000.0)) & 0xFFFFFFFF


def is_period_end_ms(time_boot_ms: int, period_ms: int) -> bool:
    """True when ``time_boot_ms`` is a multiple of the period: a SYSTEM_TIME there is an
    end-of-period marker; one between period ends (a faster SYSTEM_TIME stream) is not."""
    return period_ms > 0 and int(time_boot_ms) % int(period_ms) == 0
