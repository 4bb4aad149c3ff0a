"""The project's MAVLink dialect: common.xml plus the GAS_FOOTPRINT sensor message.

Both the simulator and the onboard agent load the dialect from here::

    from comms.dialect import load_mavlink, GAS_FOOTPRINT_ID
    mavlink = load_mavlink()              # the mavgen-generated module (MAVLink 2)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

and ``comms.dialect.footprint`` splits a reading frame into messages and reassembles it.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from .footprint import (
    FootprintAssembler,
    FootprintFrame,
    footprint_messages,
)

__all__ = [
    "GAS_FOOTPRINT_ID",
    "GAS_FOOTPRINT_MAX_POINTS",
    "DIALECT_NAME",
    "load_mavlink",
    "FootprintAssembler",
    "FootprintFrame",
    "footprint_messages",
    "mavutil_connection",
]

GAS_FOOTPRINT_ID = 44100
"""MAVLink message id of GAS_FOOTPRINT (free in pymavlink's all.xml as of 2.4.50)."""
GAS_FOOTPRINT_MAX_POINTS = 18
"""Readings carried by one GAS_FOOTPRINT message (payload 238 bytes <= 255)."""
DIALECT_NAME = "d2oc_mavlink"


def load_mavlink() -> ModuleType:
    """Return the generated dialect module (imported on first call; MAVLink 2 framing)."""
    return importlib.import_module(f"{__name__}.d2oc_mavlink")


def mavutil_connection(device: str, **kwargs):
    """A ``pymavlink.mavutil`` connection that parses and sends with our dialect (MAVLink 2).

    ``mavutil.mavlink_connection(device, **kwargs)`` with its parser swapped for the dialect's
    (so ``recv_match(type="GAS_FOOTPRINT")`` works) and its automatic protocol switch disabled
    (it would reinstall pymavlink's global dialect). No global state of pymavlink is changed.
    """
    from pymavlink import mavutil  # local import: mavutil is ~0.3 s, only connection users pay

    mod = load_mavlink()
    conn = mavutil.mavlink_connection(device, **kwargs)
    old = conn.mav
    conn.mav = mod.MAVLink(conn, srcSystem=old.srcSystem, srcComponent=old.srcComponent)
    conn.mav.robust_parsing = conn.robust_parsing
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False
    return conn
