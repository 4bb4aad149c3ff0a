"""The vehicle's uploaded geofence: the MAVLink mission protocol for MISSION_TYPE_FENCE, and the
pure geometry that enforces a polygon fence. No I/O, no clock: messages and ``now_s`` in,
``Out`` messages back.

Protocol (as PX4's ``MavlinkMissionManager`` runs it; ArduPilot answers the same way):

- upload: MISSION_COUNT -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) -> ... -> MISSION_ACK.
  An item with an unexpected ``seq`` is ignored; the vehicle asks again for the item it wants
  after ``retry_s`` (PX4: 250 ms) of silence and gives the transfer up after ``timeout_s``
  (PX4: 5 s) with a STATUSTEXT and no ACK. COUNT 0 clears the fence. The new fence replaces the
  old one only when the whole list arrived and is valid (ACK ACCEPTED); anything else leaves
  the stored fence untouched.
- download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(i) -> MISSION_ITEM_INT(i)
  ... -> MISSION_ACK (from the ground). MISSION_REQUEST (float items) is answered with
  MISSION_ITEM, for old ground stations.
- MISSION_CLEAR_ALL with mission_type FENCE clears it.

Items: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (5001), param1 = vertex count, x/y = lat/lon in
degE7, frame GLOBAL / GLOBAL_INT / GLOBAL_RELATIVE_ALT(_INT). One inclusion polygon is
supported; any other fence command is answered MAV_MISSION_UNSUPPORTED.

Enforcement helpers (used by the endpoint and the personalities): the polygon in the field frame,
signed distance, the stopping point of a moving vehicle (PX4 GF_PREDICT) and ArduPilot's
AC_Avoid-style velocity cap that stops the vehicle ``margin_m`` before an edge.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from comms.polygon import signed_distance_m

from .common import Out, mavlink
from .geo import GeoOrigin

__all__ = ["FenceVertex", "FenceProtocol", "FENCE", "polygon_field_m", "signed_distance_m",
           "stopping_distance_m", "avoid_velocity", "BRAKE_DECEL_M_S2", "BRAKE_REACTION_S"]

log = logging.getLogger(__name__)

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
VERTEX_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
_GLOBAL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
MAX_FENCE_ITEMS = 64
"""Largest fence list the vehicle stores (a larger MISSION_COUNT gets MAV_MISSION_NO_SPACE)."""
BRAKE_DECEL_M_S2 = 1.2
"""Deceleration the stopping-distance model assumes (m/s²): below the simulated quadrotor's
g·tan(10°) = 1.73 m/s², so a predicted stop is reached with room to spare."""
BRAKE_REACTION_S = 0.5
"""Time before full braking (tilt-rate limit, control lag) in the stopping-distance model (s)."""


@dataclass(frozen=True)
class FenceVertex:
    """One stored fence item."""

    lat_e7: int
    """Latitude in degE7."""
    lon_e7: int
    """Longitude in degE7."""
    count: int
    """param1: vertices of the polygon this vertex belongs to."""
    frame: int
    """MAV_FRAME the item arrived in (given back on download)."""


class FenceProtocol:
    """MISSION_TYPE_FENCE transfers of one vehicle, and the fence it stores."""

    def __init__(self, sysid: int, enc, retry_s: float = 0.25, timeout_s: float = 5.0,
                 max_items: int = MAX_FENCE_ITEMS):
        self.sysid = sysid
        self.enc = enc
        self.retry_s = retry_s
        self.timeout_s = timeout_s
        self.max_items = max_items
        self.vertices: tuple[FenceVertex, ...] = ()
        """The stored fence (one inclusion polygon, or empty)."""
        self.version = 0
        """Bumped on every change of ``vertices``."""
        self.state = "idle"
        """'idle', 'receiving' (an upload) or 'sending' (a download)."""
        self._partner: tuple[int, int] = (0, 0)
        self._link = ""
        self._expected = 0
        self._count = 0
        self._incoming: list[FenceVertex] = []
        self._last_rx_s = 0.0
        self._last_request_s = 0.0
        self.counters = {"uploads": 0, "downloads": 0, "rejected": 0, "timeouts": 0,
                         "ignored_items": 0, "re_requests": 0}

    # ------------------------------------------------------------------ helpers
    def _ack(self, result: int, link: str, to: tuple[int, int]) -> list[Out]:
        return [Out(link, self.enc.mission_ack_encode(to[0], to[1], result, FENCE))]

    def _request(self, seq: int) -> Out:
        return Out(self._link, self.enc.mission_request_int_encode(*self._partner, seq, FENCE))

    @staticmethod
    def _src(msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _reject(self, result: int, why: str, link: str, to: tuple[int, int]) -> list[Out]:
        self.counters["rejected"] += 1
        log.info("sysid %d: fence upload rejected (%s): %s", self.sysid,
                 mavlink.enums["MAV_MISSION_RESULT"][result].name, why)
        self.state = "idle"
        return self._ack(result, link, to)

    # ------------------------------------------------------------------ messages in
    def on_clear_all(self, msg, link: str, now_s: float) -> list[Out]:
        self.state = "idle"
        self._set(())
        return self._ack(mavlink.MAV_MISSION_ACCEPTED, link, self._src(msg))

    def on_count(self, msg, link: str, now_s: float) -> list[Out]:
        src = self._src(msg)
        if self.state != "idle" and src != self._partner and now_s - self._last_rx_s < self.timeout_s:
            self.counters["rejected"] += 1
            return self._ack(mavlink.MAV_MISSION_DENIED, link, src)  # busy with another partner
        count = int(msg.count)
        if count == 0:
            self.state = "idle"
            self._set(())
            return self._ack(mavlink.MAV_MISSION_ACCEPTED, link, src)
        if count > self.max_items:
            return self._reject(mavlink.MAV_MISSION_NO_SPACE, f"{count} items > {self.max_items}", link, src)
        self.state, self._partner, self._link = "receiving", src, link
        self._expected, self._count, self._incoming = 0, count, []
        self._last_rx_s = self._last_request_s = now_s
        return [self._request(0)]

    def on_item(self, msg, link: str, now_s: float, is_int: bool) -> list[Out]:
        src = self._src(msg)
        if self.state != "receiving" or src != self._partner:
            self.counters["ignored_items"] += 1
            return []
        seq = int(msg.seq)
        if seq != self._expected:  # a duplicate or one out of order: ask again on the retry timer
            self.counters["ignored_items"] += 1
            return []
        self._last_rx_s = now_s
        if int(msg.command) != VERTEX_INCLUSION:
            return self._reject(mavlink.MAV_MISSION_UNSUPPORTED,
                                f"item {seq}: command {int(msg.command)} (only polygon inclusion vertices)", link, src)
        if int(msg.frame) not in _GLOBAL_FRAMES:
            return self._reject(mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"item {seq}: frame {int(msg.frame)}", link, src)
        lat_e7, lon_e7 = (int(msg.x), int(msg.y)) if is_int else (int(round(msg.x * 1e7)), int(round(msg.y * 1e7)))
        if not -900_000_000 <= lat_e7 <= 900_000_000:
            return self._reject(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"item {seq}: latitude {lat_e7}", link, src)
        if not -1_800_000_000 <= lon_e7 <= 1_800_000_000:
            return self._reject(mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"item {seq}: longitude {lon_e7}", link, src)
        n = msg.param1
        if not (math.isfinite(n) and n == int(n) and int(n) == self._count):
            return self._reject(mavlink.MAV_MISSION_INVALID_PARAM1,
                                f"item {seq}: vertex count {n} (one polygon of {self._count} vertices)", link, src)
        self._incoming.append(FenceVertex(lat_e7, lon_e7, int(n), int(msg.frame)))
        self._expected += 1
        if self._expected < self._count:
            self._last_request_s = now_s
            return [self._request(self._expected)]
        if self._count < 3:
            return self._reject(mavlink.MAV_MISSION_INVALID_PARAM1, f"{self._count} vertices < 3", link, src)
        self.state = "idle"
        self._set(tuple(self._incoming))
        self.counters["uploads"] += 1
        log.info("sysid %d: fence of %d vertices stored", self.sysid, self._count)
        return self._ack(mavlink.MAV_MISSION_ACCEPTED, link, src)

    def on_request_list(self, msg, link: str, now_s: float) -> list[Out]:
        src = self._src(msg)
        n = len(self.vertices)
        if n:
            self.state, self._partner, self._link, self._last_rx_s = "sending", src, link, now_s
        return [Out(link, self.enc.mission_count_encode(src[0], src[1], n, FENCE))]

    def on_request(self, msg, link: str, now_s: float, is_int: bool) -> list[Out]:
        src = self._src(msg)
        seq = int(msg.seq)
        if not 0 <= seq < len(self.vertices):
            return self._ack(mavlink.MAV_MISSION_INVALID_SEQUENCE, link, src)
        if self.state == "receiving" and src != self._partner:
            return self._ack(mavlink.MAV_MISSION_DENIED, link, src)
        self.state, self._partner, self._link, self._last_rx_s = "sending", src, link, now_s
        v = self.vertices[seq]
        if is_int:
            m = self.enc.mission_item_int_encode(src[0], src[1], seq, v.frame, VERTEX_INCLUSION, 0, 1,
                                                 float(v.count), 0.0, 0.0, 0.0, v.lat_e7, v.lon_e7, 0.0, FENCE)
        else:
            m = self.enc.mission_item_encode(src[0], src[1], seq, v.frame, VERTEX_INCLUSION, 0, 1,
                                             float(v.count), 0.0, 0.0, 0.0, v.lat_e7 / 1e7, v.lon_e7 / 1e7, 0.0, FENCE)
        return [Out(link, m)]

    def on_ack(self, msg, link: str, now_s: float) -> list[Out]:
        if self.state == "sending" and self._src(msg) == self._partner:
            self.state = "idle"
            self.counters["downloads"] += 1
        return []

    # ------------------------------------------------------------------ timers
    def poll(self, now_s: float) -> list[Out]:
        """Retries and timeouts of a transfer under way."""
        if self.state == "idle":
            return []
        if now_s - self._last_rx_s >= self.timeout_s:
            self.counters["timeouts"] += 1
            log.info("sysid %d: fence transfer (%s) timed out", self.sysid, self.state)
            was = self.state
            self.state = "idle"
            if was == "receiving":
                text = b"Fence upload: operation timeout"
                return [Out(self._link, self.enc.statustext_encode(mavlink.MAV_SEVERITY_CRITICAL, text))]
            return []
        if self.state == "receiving" and now_s - self._last_request_s >= self.retry_s:
            self._last_request_s = now_s
            self.counters["re_requests"] += 1
            return [self._request(self._expected)]
        return []

    def _set(self, vertices: tuple[FenceVertex, ...]) -> None:
        if vertices != self.vertices:
            self.vertices = vertices
            self.version += 1


# ---------------------------------------------------------------------- geometry
def polygon_field_m(vertices: tuple[FenceVertex, ...], origin: GeoOrigin) -> np.ndarray | None:
    """(N, 2) field-frame vertices (x east, y north, m) of a stored fence, or None without one."""
    if len(vertices) < 3:
        return None
    pts = [origin.to_local(v.lat_e7 / 1e7, v.lon_e7 / 1e7, origin.alt_m)[:2] for v in vertices]
    return np.asarray(pts, dtype=float)


def stopping_distance_m(speed_m_s: float, decel_m_s2: float = BRAKE_DECEL_M_S2,
                        reaction_s: float = BRAKE_REACTION_S) -> float:
    """How far a vehicle at ``speed_m_s`` travels before it stands (m)."""
    return speed_m_s * reaction_s + speed_m_s * speed_m_s / (2.0 * decel_m_s2)


def avoid_velocity(poly: np.ndarray, pos_xy, vel_xy, margin_m: float,
                   decel_m_s2: float = BRAKE_DECEL_M_S2, lookahead_m: float = 40.0) -> np.ndarray:
    """ArduPilot-style fence avoidance: the commanded horizontal velocity with its component
    towards every nearby edge cut to what can still stop ``margin_m`` inside that edge
    (``v <= sqrt(2 a d)``); motion along or away from the edges is kept."""
    p = np.asarray(pos_xy, dtype=float)[:2]
    v = np.array(vel_xy, dtype=float)[:2]
    n = len(poly)
    inside = signed_distance_m(poly, p) <= 0.0
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ab = b - a
        t = min(max(float(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12)), 0.0), 1.0)
        c = a + t * ab
        d = float(np.hypot(*(c - p)))
        if d > lookahead_m:
            continue
        if d < 1e-6:
            continue
        u = (c - p) / d if inside else (p - c) / d  # outward direction at this edge
        room = (d - margin_m) if inside else -(d + margin_m)
        v_out = float(np.dot(v, u))
        v_max = math.sqrt(2.0 * decel_m_s2 * room) if room > 0 else 0.0
        if v_out > v_max:
            v = v - (v_out - v_max) * u
    return v
