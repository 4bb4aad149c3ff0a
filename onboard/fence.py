"""The autopilot's geofence, from the agent's side. Pure: messages and the agent's wall time in,
messages to send out; no sockets, no clock.

- ``grow_polygon_m`` / ``local_polygon_to_e7`` / ``e7_to_local_polygon``: the survey polygon plus
  a margin, and its vertices in degE7 through the vehicle's geodetic reference (HOME_POSITION:
  its lat/lon and its position in the vehicle's local frame).
- ``FenceUpload``: the MAVLink mission protocol for MISSION_TYPE_FENCE, one polygon of
  MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION items: MISSION_COUNT, answer the vehicle's
  MISSION_REQUEST_INT with MISSION_ITEM_INT until its MISSION_ACK; then read it back
  (MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_REQUEST_INT / MISSION_ITEM_INT, our MISSION_ACK)
  and compare vertex by vertex. Every step is resent after ``retry_s`` without an answer, at
  most ``attempts`` times; the whole transfer is bounded by ``timeout_s``. It ends ``done`` or
  ``failed`` with a one-line ``error``.
- ``fence_params``: the parameters that enable the fence (PX4 GF_ACTION; ArduPilot FENCE_TYPE,
  FENCE_ACTION, FENCE_ENABLE), set by the flight sequence with PARAM_SET and read back.
- ``FenceWatch``: notices a vehicle capped by its fence (a breach STATUSTEXT, SYS_STATUS geofence
  unhealthy, the position pinned at the fence while commanded outward) or a setpoint leading
  outside it; each event is reported once, not per tick.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from comms.dialect import load_mavlink
from comms.geodesy import Geodetic, enu_to_geodetic, geodetic_to_enu
from comms.mavlink.enums import MAV_COMP_ID_ONBOARD_COMPUTER
from comms.polygon import signed_distance_m

__all__ = ["fence_polygons", "grow_deg_polygon_e7", "grow_polygon_m", "local_polygon_to_e7", "e7_to_local_polygon", "FenceUploadConfig",
           "FenceUpload", "fence_params", "FENCE_ACTIONS", "FenceWatch", "signed_distance_m"]

log = logging.getLogger(__name__)
mavlink = load_mavlink()

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
VERTEX = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
_OUR_COMPIDS = (0, MAV_COMP_ID_ONBOARD_COMPUTER)
FENCE_ACTIONS = {"hold": (2, 4), "rtl": (3, 1), "land": (5, 2)}
"""Agent fence action -> (PX4 GF_ACTION, ArduPilot FENCE_ACTION): Hold / Brake-or-Land,
Return / RTL-or-Land, Land / Land."""
ARDU_FENCE_POLYGON, ARDU_FENCE_CIRCLE = 4, 2


def _result_name(result: int) -> str:
    e = mavlink.enums["MAV_MISSION_RESULT"].get(int(result))
    return e.name if e is not None else f"MAV_MISSION_RESULT {result}"


# ---------------------------------------------------------------------- geometry
def grow_polygon_m(poly_m, margin_m: float) -> np.ndarray:
    """The polygon (N, 2) with every edge moved ``margin_m`` outwards: each vertex goes to where
    its two offset edges meet (mitre), so every edge keeps exactly ``margin_m``; only a near
    hairpin (turn > ~170 degrees) is capped at 10·margin. Works for either winding."""
    p = np.asarray(poly_m, dtype=float).reshape(-1, 2)
    if margin_m == 0:
        return p.copy()
    x, y = p[:, 0], p[:, 1]
    ccw = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) > 0
    n = len(p)
    out = np.empty_like(p)
    for i in range(n):
        a, b, c = p[i - 1], p[i], p[(i + 1) % n]
        normals = []
        for u, v in ((a, b), (b, c)):
            d = (v - u) / max(float(np.hypot(*(v - u))), 1e-12)
            normals.append(np.array([d[1], -d[0]]) if ccw else np.array([-d[1], d[0]]))  # outward
        bis = normals[0] + normals[1]
        nb = float(np.hypot(*bis))
        if nb < 1e-9:  # a 180-degree spike: push along the normal
            out[i] = b + margin_m * normals[0]
            continue
        bis /= nb
        cos_half = max(float(np.dot(bis, normals[0])), 0.1)  # mitre limit 10·margin
        out[i] = b + bis * margin_m / cos_half
    return out


def grow_deg_polygon_e7(vertices_deg, margin_m: float) -> list[tuple[int, int]]:
    """A WGS84 (lat, lon) polygon grown by ``margin_m``, as degE7 (grown in the ENU plane of its
    first vertex; exact to millimetres over a survey area)."""
    v = np.asarray(vertices_deg, dtype=float).reshape(-1, 2)
    ref = Geodetic(float(v[0, 0]), float(v[0, 1]), 0.0)
    local = geodetic_to_enu(v[:, 0], v[:, 1], np.zeros(len(v)), ref)[:, :2]
    return local_polygon_to_e7(grow_polygon_m(local, margin_m), ref, (0.0, 0.0))


def fence_polygons(cfg) -> dict:
    """The FlightConfig fence fields of an AgentConfig, in this order of preference:
    none with ``--no-fence``; ``fence_polygon_deg`` (WGS84) grown by the margin; with a mission
    frame (``cfg.mission_frame``: a geodetic mission origin, onboard.framing) its area, or the
    ``domain_m`` box, in that frame, grown and placed through the mission origin; else the
    ``domain_m`` box grown, in the vehicle's local frame (placed through HOME_POSITION later)."""
    if not cfg.fence:
        return {}
    margin = cfg.autopilot_fence_margin_m
    if cfg.fence_polygon_deg:
        return {"fence_vertices_e7": tuple(grow_deg_polygon_e7(cfg.fence_polygon_deg, margin))}
    x0, x1, y0, y1 = cfg.domain_m
    box = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    frame = getattr(cfg, "mission_frame", None)
    if frame is not None:
        area = frame.area_m if getattr(frame, "area_m", None) else box
        return {"fence_vertices_e7": tuple(local_polygon_to_e7(grow_polygon_m(area, margin), frame.origin, (0.0, 0.0)))}
    return {"fence_local_m": tuple((float(x), float(y)) for x, y in grow_polygon_m(box, margin))}


def local_polygon_to_e7(poly_local_m, ref: Geodetic, ref_local_m) -> list[tuple[int, int]]:
    """degE7 (lat, lon) of vertices given in a local ENU frame (x east, y north) in which the
    geodetic reference point ``ref`` sits at ``ref_local_m`` (x, y)."""
    p = np.asarray(poly_local_m, dtype=float).reshape(-1, 2) - np.asarray(ref_local_m, dtype=float)[:2]
    enu = np.column_stack([p, np.zeros(len(p))])
    lat, lon, _ = enu_to_geodetic(enu, ref)
    return [(int(round(a * 1e7)), int(round(o * 1e7))) for a, o in zip(np.atleast_1d(lat), np.atleast_1d(lon))]


def e7_to_local_polygon(vertices_e7, ref: Geodetic, ref_local_m) -> np.ndarray:
    """Inverse of :func:`local_polygon_to_e7`: (N, 2) local ENU vertices in metres."""
    v = np.asarray(vertices_e7, dtype=float).reshape(-1, 2) * 1e-7
    enu = geodetic_to_enu(v[:, 0], v[:, 1], np.full(len(v), ref.alt_m), ref)
    return enu[:, :2] + np.asarray(ref_local_m, dtype=float)[:2]




# ---------------------------------------------------------------------- the transfer
@dataclass(frozen=True)
class FenceUploadConfig:
    """Timing of one fence transfer (agent wall time)."""

    retry_s: float = 1.0
    """Resend the last request when the vehicle said nothing for this long (PX4 itself
    re-requests a missing item after 250 ms and drops a transfer after 5 s of silence)."""
    attempts: int = 5
    """Sends of one message before the transfer fails."""
    timeout_s: float = 30.0
    """The whole upload plus readback must end within this long."""

    def __post_init__(self) -> None:
        if not (self.retry_s > 0 and self.attempts >= 1 and self.timeout_s > self.retry_s):
            raise ValueError(f"FenceUploadConfig: need retry_s > 0, attempts >= 1, timeout_s > retry_s; got {self}")


class FenceUpload:
    """Upload ``vertices_e7`` (one inclusion polygon) to vehicle ``sysid`` and verify it."""

    def __init__(self, cfg: FenceUploadConfig, sysid: int, target_compid: int,
                 vertices_e7: list[tuple[int, int]], now_s: float):
        if len(vertices_e7) < 3:
            raise ValueError(f"a fence polygon needs >= 3 vertices, got {len(vertices_e7)}")
        self.cfg = cfg
        self.sysid = sysid
        self.compid = target_compid
        self.vertices = [(int(a), int(o)) for a, o in vertices_e7]
        self.state = "upload"
        """'upload', 'readback', 'done' or 'failed'."""
        self.error = ""
        self.readback: list[tuple[int, int]] = []
        self._t0 = now_s
        self._last: object | None = None
        self._sent_s = -math.inf
        self._tries = 0
        self._requested: set[int] = set()
        self._rb_count = -1
        self._out: list = []
        self._send(mavlink.MAVLink_mission_count_message(sysid, target_compid, len(self.vertices), FENCE), now_s)

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed")

    def _send(self, msg, now_s: float, fresh: bool = True) -> None:
        self._out.append(msg)
        self._last, self._sent_s = msg, now_s
        self._tries = 1 if fresh else self._tries + 1

    def _fail(self, why: str) -> None:
        self.state, self.error = "failed", why
        log.warning("sysid %d: geofence: %s", self.sysid, why)

    def _item(self, seq: int):
        lat, lon = self.vertices[seq]
        return mavlink.MAVLink_mission_item_int_message(
            self.sysid, self.compid, seq, mavlink.MAV_FRAME_GLOBAL_INT, VERTEX, 0, 1,
            float(len(self.vertices)), 0.0, 0.0, 0.0, lat, lon, 0.0, FENCE)

    # ------------------------------------------------------------------ input
    def feed(self, msg, now_s: float) -> None:
        """Take one message from the vehicle (others are ignored)."""
        if self.finished or msg.get_srcSystem() != self.sysid:
            return
        kind = msg.get_type()
        if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT",
                        "MISSION_ITEM_INT"):
            return
        if int(getattr(msg, "mission_type", 0)) != FENCE:
            return
        if getattr(msg, "target_system", self.sysid) not in (0, self.sysid) or \
                getattr(msg, "target_component", 0) not in _OUR_COMPIDS:
            return
        if self.state == "upload":
            self._feed_upload(kind, msg, now_s)
        else:
            self._feed_readback(kind, msg, now_s)

    def _feed_upload(self, kind: str, msg, now_s: float) -> None:
        n = len(self.vertices)
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < n:
                self._fail(f"vehicle asked for fence item {seq} of {n}")
                return
            self._requested.add(seq)
            self._send(self._item(seq), now_s)
        elif kind == "MISSION_ACK":
            result = int(msg.type)
            if result == mavlink.MAV_MISSION_ACCEPTED:
                if len(self._requested) < n:
                    self._fail(f"vehicle accepted the fence after asking for {len(self._requested)} of {n} vertices")
                    return
                self.state = "readback"
                self._send(mavlink.MAVLink_mission_request_list_message(self.sysid, self.compid, FENCE), now_s)
            elif result == mavlink.MAV_MISSION_UNSUPPORTED:
                self._fail("vehicle refused the fence upload: MAV_MISSION_UNSUPPORTED (it does not take "
                           "polygon fences over MISSION_TYPE_FENCE)")
            else:
                self._fail(f"vehicle refused the fence upload: {_result_name(result)}")

    def _feed_readback(self, kind: str, msg, now_s: float) -> None:
        n = len(self.vertices)
        if kind == "MISSION_COUNT" and self._rb_count < 0:
            self._rb_count = int(msg.count)
            if self._rb_count != n:
                self._fail(f"fence read back with {self._rb_count} vertices, uploaded {n}")
                return
            self._send(mavlink.MAVLink_mission_request_int_message(self.sysid, self.compid, 0, FENCE), now_s)
        elif kind == "MISSION_ITEM_INT" and self._rb_count == n:
            seq = int(msg.seq)
            if seq != len(self.readback):  # a duplicate or out of order: the retry asks again
                return
            if int(msg.command) != VERTEX:
                self._fail(f"fence vertex {seq} read back as command {int(msg.command)}, not a polygon inclusion vertex")
                return
            got, want = (int(msg.x), int(msg.y)), self.vertices[seq]
            if abs(got[0] - want[0]) > 1 or abs(got[1] - want[1]) > 1:  # degE7 rounding
                self._fail(f"fence vertex {seq} read back as {got[0]} {got[1]} degE7, uploaded {want[0]} {want[1]}")
                return
            self.readback.append(got)
            if len(self.readback) < n:
                self._send(mavlink.MAVLink_mission_request_int_message(self.sysid, self.compid, seq + 1, FENCE), now_s)
            else:
                self._out.append(mavlink.MAVLink_mission_ack_message(
                    self.sysid, self.compid, mavlink.MAV_MISSION_ACCEPTED, FENCE))
                self.state = "done"
                log.info("sysid %d: geofence of %d vertices uploaded and read back", self.sysid, n)
        elif kind == "MISSION_ACK" and int(msg.type) != mavlink.MAV_MISSION_ACCEPTED:
            self._fail(f"vehicle refused the fence readback: {_result_name(int(msg.type))}")

    # ------------------------------------------------------------------ output
    def poll(self, now_s: float) -> list:
        """Messages to send now (first sends and retries)."""
        if not self.finished:
            if now_s - self._t0 > self.cfg.timeout_s:
                self._fail(f"fence {self.state} not finished after {self.cfg.timeout_s:.0f} s")
            elif now_s - self._sent_s >= self.cfg.retry_s:
                if self._tries >= self.cfg.attempts:
                    what = self._last.get_type() if self._last is not None else "?"
                    self._fail(f"no answer to {what} after {self._tries} attempts ({self.state})")
                else:
                    self._send(self._last, now_s, fresh=False)
        out, self._out = self._out, []
        return out


def fence_params(stack_name: str, action: str, fence_type_now: float | None) -> list[tuple[str, float]]:
    """(name, value) PARAM_SETs that enable the uploaded polygon, in order (enable last).

    PX4: GF_ACTION. ArduPilot: FENCE_TYPE gains the polygon bit (4) and loses the circle (2), whose
    radius about home would cap the survey (ArduCopter capped a run at 148 m with FENCE_RADIUS
    150); the altitude bits are kept. Then FENCE_ACTION, then FENCE_ENABLE = 1."""
    px4_action, ardu_action = FENCE_ACTIONS[action]
    if stack_name == "px4":
        return [("GF_ACTION", float(px4_action))]
    cur = int(fence_type_now) if fence_type_now is not None and math.isfinite(fence_type_now) else 0
    new_type = (cur | ARDU_FENCE_POLYGON) & ~ARDU_FENCE_CIRCLE
    return [("FENCE_TYPE", float(new_type)), ("FENCE_ACTION", float(ardu_action)), ("FENCE_ENABLE", 1.0)]


# ---------------------------------------------------------------------- the watch
class FenceWatch:
    """Events about the vehicle's fence, each reported once per episode."""

    def __init__(self, sysid: int, pin_distance_m: float = 6.0, pin_time_s: float = 2.0):
        self.sysid = sysid
        self.poly_local_m: np.ndarray | None = None
        """The enforced polygon in the vehicle's local frame (set once it is uploaded)."""
        self.pin_distance_m = pin_distance_m
        self.pin_time_s = pin_time_s
        self.events: list[str] = []
        self._pending: list[str] = []
        self._sys_unhealthy = False
        self._pinned_since: float | None = None
        self._pinned = False
        self._outside_sp = False
        self._last_text = ""

    @property
    def capped(self) -> bool:
        """The vehicle is held by its fence now (breach health bit, or pinned at the edge)."""
        return self._sys_unhealthy or self._pinned

    def _event(self, text: str) -> None:
        self.events.append(text)
        self._pending.append(text)

    def take(self) -> list[str]:
        """New events since the last call."""
        out, self._pending = self._pending, []
        return out

    def feed(self, msg) -> None:
        if msg.get_srcSystem() != self.sysid:
            return
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
            text = text.split("\x00", 1)[0]
            low = text.lower()
            if "fence" in low and ("breach" in low or "violat" in low) and text != self._last_text:
                self._last_text = text
                self._event(f"vehicle reports a fence breach: {text!r}")
        elif kind == "SYS_STATUS":
            bit = mavlink.MAV_SYS_STATUS_GEOFENCE
            on = msg.onboard_control_sensors_present & bit and msg.onboard_control_sensors_enabled & bit
            bad = bool(on) and not msg.onboard_control_sensors_health & bit
            if bad and not self._sys_unhealthy:
                self._event("vehicle's geofence unhealthy (SYS_STATUS): it is at or beyond its fence")
            elif not bad and self._sys_unhealthy:
                self._last_text = ""
            self._sys_unhealthy = bad

    def observe(self, t_s: float, pos_m, vel_m_s, cmd_xy_m_s) -> None:
        """One setpoint: the vehicle's local position and velocity and the commanded velocity."""
        poly = self.poly_local_m
        if poly is None:
            return
        p = np.asarray(pos_m, dtype=float)[:2]
        cmd = np.asarray(cmd_xy_m_s, dtype=float)[:2]
        d = signed_distance_m(poly, p)
        ahead = signed_distance_m(poly, p + cmd * 1.0)
        if ahead > 0 and not self._outside_sp:
            self._event(f"setpoint leads outside the fence (to {ahead:.1f} m beyond it)")
        self._outside_sp = ahead > 0
        # pinned: near the edge, commanded outwards, not moving outwards
        speed_cmd = float(np.hypot(*cmd))
        outward = ahead > d + 0.3 * speed_cmd  # the command heads towards the boundary
        moving = float(np.dot(np.asarray(vel_m_s, dtype=float)[:2], cmd)) / max(speed_cmd, 1e-9)
        cond = -self.pin_distance_m <= d and speed_cmd > 0.5 and outward and moving < 0.25 * speed_cmd
        if cond:
            if self._pinned_since is None:
                self._pinned_since = t_s
            if not self._pinned and t_s - self._pinned_since >= self.pin_time_s:
                self._pinned = True
                self._event(f"vehicle pinned at its fence ({-d:.1f} m inside): commanded {speed_cmd:.1f} m/s "
                            f"outward, moving {moving:.1f} m/s")
        else:
            self._pinned_since = None
            self._pinned = False
