"""Split a footprint frame into GAS_FOOTPRINT messages and reassemble them (pure, no I/O)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

MAX_POINTS = 18  # mirrors GAS_FOOTPRINT_MAX_POINTS (float[18] arrays in d2oc.xml)


@dataclass(frozen=True)
class FootprintFrame:
    """One complete frame of footprint readings as the receiver sees it."""

    sysid: int
    """System id of the vehicle that carried the sensor."""
    time_usec: int
    """Sensor time, microseconds since the vehicle booted (sim time in simulation)."""
    frame_seq: int
    """Frame counter of the sender."""
    radius_m: float
    """Footprint radius, metres."""
    offsets_m: np.ndarray
    """(K, 2) float64 offsets (east, north) from the vehicle, metres."""
    values: np.ndarray
    """(K,) float64 measured density per m^2."""


def footprint_messages(
    mavlink: Any,
    time_usec: int,
    frame_seq: int,
    offsets_m: np.ndarray,
    values: np.ndarray,
    radius_m: float,
    target_system: int = 0,
) -> list[Any]:
    """Return the GAS_FOOTPRINT message objects (not yet packed) carrying one frame.

    ``mavlink`` is the module from ``load_mavlink()``. A frame of K readings becomes
    ceil(K / 18) messages (at least one, so an empty frame still says "I sensed nothing").
    """
    offsets = np.asarray(offsets_m, dtype=np.float64).reshape(-1, 2)
    vals = np.asarray(values, dtype=np.float64).reshape(-1)
    if offsets.shape[0] != vals.shape[0]:
        raise ValueError(f"footprint: {offsets.shape[0]} offsets but {vals.shape[0]} values")
    k = vals.shape[0]
    if k > 255 * MAX_POINTS:
        raise ValueError(f"footprint: {k} readings exceed one frame's capacity {255 * MAX_POINTS}")
    n_chunks = max(1, math.ceil(k / MAX_POINTS))
    out = []
    for idx in range(n_chunks):
        lo, hi = idx * MAX_POINTS, min(k, (idx + 1) * MAX_POINTS)
        n = hi - lo
        east = [0.0] * MAX_POINTS
        north = [0.0] * MAX_POINTS
        val = [0.0] * MAX_POINTS
        east[:n] = offsets[lo:hi, 0].tolist()
        north[:n] = offsets[lo:hi, 1].tolist()
        val[:n] = vals[lo:hi].tolist()
        out.append(
            mavlink.MAVLink_gas_footprint_message(
                target_system, int(time_usec), int(frame_seq) & 0xFFFFFFFF, k, idx, n_chunks, n,
                float(radius_m), east, north, val,
            )
        )
    return out


class FootprintAssembler:
    """Collect GAS_FOOTPRINT chunks per sender and emit complete frames.

    Feed every received GAS_FOOTPRINT with ``add(msg)``; it returns a FootprintFrame when
    the last chunk of a frame arrives, else None. A chunk of a newer frame discards an
    incomplete older one (counted in ``dropped_frames``); inconsistent chunks are counted in
    ``rejected`` and ignored.
    """

    def __init__(self) -> None:
        self._partial: dict[int, tuple[int, dict[int, Any]]] = {}
        self.dropped_frames = 0
        self.rejected = 0

    def add(self, msg: Any) -> FootprintFrame | None:
        sysid = msg.get_srcSystem()
        count = int(msg.count)
        if not (1 <= msg.frame_count and msg.frame_index < msg.frame_count and count <= MAX_POINTS):
            self.rejected += 1
            return None
        seq, chunks = self._partial.get(sysid, (msg.frame_seq, {}))
        if seq != msg.frame_seq:
            if chunks:
                self.dropped_frames += 1
            seq, chunks = msg.frame_seq, {}
        chunks[int(msg.frame_index)] = msg
        self._partial[sysid] = (seq, chunks)
        if len(chunks) < msg.frame_count:
            return None
        del self._partial[sysid]
        parts = [chunks[i] for i in range(msg.frame_count)]
        east = np.concatenate([np.asarray(p.offset_east_m[: p.count], dtype=np.float64) for p in parts])
        north = np.concatenate([np.asarray(p.offset_north_m[: p.count], dtype=np.float64) for p in parts])
        vals = np.concatenate([np.asarray(p.value[: p.count], dtype=np.float64) for p in parts])
        if east.shape[0] != parts[0].frame_points or not (
            np.all(np.isfinite(east)) and np.all(np.isfinite(north)) and np.all(np.isfinite(vals))
        ):
            self.rejected += 1
            return None
        return FootprintFrame(
            sysid=sysid, time_usec=int(msg.time_usec), frame_seq=int(msg.frame_seq),
            radius_m=float(msg.radius_m), offsets_m=np.stack([east, north], axis=1), values=vals,
        )
