"""Versioned wire schemas: the fixed header and the four message types, with strict validation.

Every payload = 38-byte little-endian header + body (arrays as raw little-endian bytes):

    offset size field
    0      2    magic b"D2"
    2      1    schema version (SCHEMA_VERSION)
    3      1    message type (1 sample set, 2 status, 3 command, 4 kernel statistics)
    4      2    sender sysid (uint16)
    6      4    sequence number (uint32)
    10     8    sim time (float64 s)
    18     16   sender position x, y (2 x float64 m)
    34     4    body length (uint32 bytes)

Decoders never trust the payload: each rule that fails raises DecodeError with a DropReason;
``Inbox`` (comms.inbox) turns those into counted drops so nothing is ever raised into a loop.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Union

import numpy as np

from .errors import DecodeError, DropReason, EncodeError

__all__ = [
    "AgentStatusMsg", "CommandCode", "DecodeLimits", "FlightState", "HEADER_SIZE", "Header",
    "MAGIC", "Message", "MsgType", "OperatorCommandMsg", "SCHEMA_VERSION", "STATUS_NO_READINGS", "SampleSetMsg",
    "decode", "decode_command", "decode_sample_set", "decode_status", "encode",
    "encode_command", "encode_sample_set", "encode_status", "peek_header",
    "KernelBlockMsg", "KernelStatsMsg", "encode_kernel_stats", "decode_kernel_stats", "KERNEL_SIG_BYTES",
    "kernel_block_signed_bytes",
]

MAGIC = b"D2"
SCHEMA_VERSION = 1
STATUS_NO_READINGS = "no_readings_s"
"""Status estimate an agent adds while its gas sensor has been silent for its warning time
(value: seconds without readings). Carried in the optional estimates, so decoders that predate
it accept the status unchanged (schema version stays 1)."""
_HEADER = struct.Struct("<2sBBHIdddI")
HEADER_SIZE = _HEADER.size  # 38
_MAX_ABS = 1e12  # bound on any float on the wire (keeps sums and squares finite)
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


class MsgType(IntEnum):
    SAMPLE_SET = 1
    STATUS = 2
    COMMAND = 3
    KERNEL_STATS = 4


class FlightState(IntEnum):
    """Coarse flight state an agent reports (mapped from the autopilot's mode by the agent)."""

    UNKNOWN = 0
    ON_GROUND = 1
    TAKING_OFF = 2
    HOLD = 3
    OFFBOARD = 4     # flying the D2OC mission
    LANDING = 5
    RTL = 6
    FAILSAFE = 7
    LANDED = 8       # mission over, on the ground


class CommandCode(IntEnum):
    """Operator commands to agents."""

    HOLD = 1
    RESUME = 2           # allow (re-)entering OFFBOARD and continue the mission
    ALLOW_OFFBOARD = 2   # alias of RESUME
    LAND = 3
    RTL = 4
    STOP_MISSION = 5     # stop D2OC steps, keep hovering where it is


@dataclass(frozen=True)
class DecodeLimits:
    """What a receiver accepts. Positions outside extent +- margin are dropped."""

    extent_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)  # xmin, xmax, ymin, ymax
    margin_m: float = 50.0          # slack around the extent for positions (sender and samples)
    max_samples: int = 4096         # most samples accepted in one sample set
    max_agents: int = 64            # most per-agent ledger slots (columns of `consumed`)
    max_payload_bytes: int = 1 << 20  # size cap on a whole payload

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = (float(v) for v in self.extent_m)
        if not all(math.isfinite(v) for v in (x0, x1, y0, y1)) or x1 <= x0 or y1 <= y0:
            raise ValueError(f"DecodeLimits.extent_m must be finite with max > min, got {self.extent_m}")
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"DecodeLimits.margin_m must be finite >= 0, got {self.margin_m}")
        if self.max_samples < 1 or self.max_agents < 1 or self.max_payload_bytes < HEADER_SIZE:
            raise ValueError("DecodeLimits max_samples/max_agents must be >= 1 and max_payload_bytes >= 38")

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) -> (K,) bool: inside extent +- margin."""
        x0, x1, y0, y1 = self.extent_m
        m = self.margin_m
        return ((xy[:, 0] >= x0 - m) & (xy[:, 0] <= x1 + m) & (xy[:, 1] >= y0 - m) & (xy[:, 1] <= y1 + m))


@dataclass(frozen=True)
class Header:
    version: int
    msg_type: int
    sender_sysid: int
    seq: int
    sim_time_s: float
    sender_pos_m: tuple[float, float]
    body_len: int


@dataclass(frozen=True, eq=False)
class SampleSetMsg:
    """One agent's sample set (map + coverage ledger), what Stage C exchanges."""

    sender_sysid: int
    seq: int
    sim_time_s: float
    sender_pos_m: tuple[float, float]
    positions_m: np.ndarray   # (N, 2) float64
    mu: np.ndarray            # (N,) float64 relative intensity, finite
    var: np.ndarray           # (N,) float64 >= 0
    sigma_v: np.ndarray       # (N,) float64 >= 0 virtual std
    n_obs: np.ndarray         # (N,) uint32 readings folded into mu/var
    last_visit_s: np.ndarray  # (N,) float64 sim time of the last reading, -1 = never
    provenance: np.ndarray    # (N,) uint16 sysid that created the sample (0 = prior)
    map_weights: np.ndarray   # (N,) float64 >= 0, sums to 1
    consumed: np.ndarray      # (N, A) float64 >= 0 per-agent coverage mass consumed

    @property
    def n_samples(self) -> int:
        return int(self.positions_m.shape[0])


@dataclass(frozen=True)
class AgentStatusMsg:
    """Periodic agent status for the ground station. Pose x, y is ``sender_pos_m``."""

    sender_sysid: int
    seq: int
    sim_time_s: float
    sender_pos_m: tuple[float, float]     # x east, y north (m)
    z_m: float = 0.0                      # altitude above home (m, up)
    vel_m_s: tuple[float, float] = (0.0, 0.0)  # vx east, vy north (m/s)
    flight_state: FlightState = FlightState.UNKNOWN
    mission_step: int = 0                 # D2OC steps done
    steps_total: int = 0                  # planned steps M (0 = unknown)
    map_size: int = 0                     # samples in the agent's map
    peers_in_range: int = 0               # peers whose sample sets passed the gate recently
    dropped_msgs: int = 0                 # inbound payloads dropped so far
    merges: int = 0                       # sample sets merged so far
    mlp_loss: float = math.nan            # latest MLP training loss; NaN = not available
    estimates: tuple[tuple[str, float], ...] = ()  # optional named figures, e.g. ("w2_team_m", 7.1)

    @property
    def flight_state_name(self) -> str:
        return FlightState(self.flight_state).name

    @property
    def no_readings_s(self) -> float | None:
        """Seconds the agent's gas sensor has been silent, when past its warning time; else None."""
        return next((v for k, v in self.estimates if k == STATUS_NO_READINGS), None)


@dataclass(frozen=True)
class OperatorCommandMsg:
    """An operator command; ``target_sysid`` 0 = every agent. The header sender is the issuer's sysid."""

    sender_sysid: int
    seq: int
    sim_time_s: float
    command: CommandCode
    target_sysid: int = 0
    issuer: str = ""                      # free text naming who issued it (<= 64 bytes UTF-8)
    sender_pos_m: tuple[float, float] = field(default=(0.0, 0.0))


@dataclass(frozen=True, eq=False)
class KernelBlockMsg:
    """One origin's kernel statistics and coverage as its origin quantized them
    (``onboard.core.fusion.Block``): only cells with weight, ascending cell indices."""

    origin: int
    version: int
    t_s: float
    idx: np.ndarray       # (n,) uint16 cell index
    omega: np.ndarray     # (n,) float16 kernel weight sum >= 0
    mean: np.ndarray      # (n,) float16 weighted mean (relative units)
    var: np.ndarray       # (n,) float16 weighted variance >= 0
    cov_idx: np.ndarray   # (m,) uint16 cell index
    cov: np.ndarray       # (m,) float32 consumed coverage mass >= 0
    ll: np.ndarray | None = None   # (n,) float16 local-linear intercept, or None
    fine: bool = False             # a block of the fine layer: cells of the 2nx x 2ny grid, no coverage
    sig: bytes = b""               # field mode: the origin's signature (KERNEL_SIG_BYTES), else empty


@dataclass(frozen=True, eq=False)
class KernelStatsMsg:
    """The kernel estimator's exchange: per-origin blocks on an nx x ny grid over the domain."""

    sender_sysid: int
    seq: int
    sim_time_s: float
    sender_pos_m: tuple[float, float]
    nx: int
    ny: int
    blocks: tuple


Message = Union[SampleSetMsg, AgentStatusMsg, OperatorCommandMsg, KernelStatsMsg]


# ----------------------------------------------------------------------------------------------
# header

def _pack_header(msg_type: MsgType, sender: int, seq: int, t: float, pos, body_len: int) -> bytes:
    if isinstance(sender, bool) or not 0 <= int(sender) <= 0xFFFF:
        raise EncodeError(f"sender_sysid {sender} not in 0..65535")
    if not 0 <= int(seq) <= 0xFFFFFFFF:
        raise EncodeError(f"seq {seq} not in 0..2^32-1")
    px, py = (float(v) for v in pos)
    for name, v in (("sim_time_s", float(t)), ("sender_pos_m.x", px), ("sender_pos_m.y", py)):
        if not math.isfinite(v) or abs(v) > _MAX_ABS:
            raise EncodeError(f"{name} = {v} is not a finite number")
    if float(t) < 0:
        raise EncodeError(f"sim_time_s = {t} is negative")
    return _HEADER.pack(MAGIC, SCHEMA_VERSION, int(msg_type), int(sender), int(seq), float(t), px, py, body_len)


def peek_header(payload: bytes, max_payload_bytes: int | None = None) -> Header:
    """Parse and check the fixed header only (cheap: what range gates and listeners use)."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise DecodeError(DropReason.BAD_LENGTH, f"payload is {type(payload).__name__}, not bytes")
    n = len(payload)
    if max_payload_bytes is not None and n > max_payload_bytes:
        raise DecodeError(DropReason.TOO_LARGE, f"payload of {n} bytes exceeds cap {max_payload_bytes}")
    if n < HEADER_SIZE:
        raise DecodeError(DropReason.TRUNCATED, f"payload of {n} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, ver, mtype, sender, seq, t, px, py, blen = _HEADER.unpack_from(payload, 0)
    if magic != MAGIC:
        raise DecodeError(DropReason.BAD_MAGIC, f"magic {magic!r} != {MAGIC!r}")
    if ver != SCHEMA_VERSION:
        raise DecodeError(DropReason.BAD_VERSION, f"schema version {ver} unknown (this side speaks {SCHEMA_VERSION})")
    if mtype not in _DECODERS:
        raise DecodeError(DropReason.BAD_TYPE, f"message type {mtype} unknown")
    if blen != n - HEADER_SIZE:
        reason = DropReason.TRUNCATED if blen > n - HEADER_SIZE else DropReason.BAD_LENGTH
        raise DecodeError(reason, f"header says body of {blen} bytes, payload carries {n - HEADER_SIZE}")
    if not (math.isfinite(t) and 0 <= t <= _MAX_ABS):
        raise DecodeError(DropReason.NOT_FINITE, f"sim time {t} is not a finite non-negative number")
    if not (math.isfinite(px) and math.isfinite(py) and abs(px) <= _MAX_ABS and abs(py) <= _MAX_ABS):
        raise DecodeError(DropReason.NOT_FINITE, f"sender position ({px}, {py}) is not finite")
    return Header(ver, mtype, sender, seq, t, (px, py), blen)


def _check_sender_pos(h: Header, limits: DecodeLimits) -> None:
    if not limits.contains(np.array([h.sender_pos_m]))[0]:
        raise DecodeError(DropReason.OUT_OF_DOMAIN, f"sender position {h.sender_pos_m} outside the domain")


def _check_agent_sender(h: Header) -> None:
    if h.sender_sysid < 1:
        raise DecodeError(DropReason.BAD_SENDER, "sender sysid 0 is reserved")


# ----------------------------------------------------------------------------------------------
# sample set

_SS_COUNTS = struct.Struct("<II")
# (attribute, dtype, per-sample width); consumed (width A) is handled apart
_SS_F8 = ("positions_m", "mu", "var", "sigma_v", "last_visit_s", "map_weights")


def _ss_body_len(n: int, a: int) -> int:
    return _SS_COUNTS.size + n * (8 * 2 + 8 * 5 + 4 + 2) + 8 * n * a


def _check_sample_values(pos, mu, var, sigma_v, last_visit, weights, consumed) -> None:
    """Value rules shared by encode and decode; raises DecodeError."""
    for name, arr in (("positions_m", pos), ("mu", mu), ("var", var), ("sigma_v", sigma_v),
                      ("last_visit_s", last_visit), ("map_weights", weights), ("consumed", consumed)):
        if not np.isfinite(arr).all():
            raise DecodeError(DropReason.NOT_FINITE, f"{name} holds NaN or inf")
        if arr.size and np.abs(arr).max() > _MAX_ABS:
            raise DecodeError(DropReason.NOT_FINITE, f"{name} holds a value beyond {_MAX_ABS:g}")
    for name, arr in (("var", var), ("sigma_v", sigma_v), ("map_weights", weights), ("consumed", consumed)):
        if arr.size and arr.min() < 0:
            raise DecodeError(DropReason.NEGATIVE, f"{name} holds a negative value ({arr.min():g})")
    if last_visit.size and last_visit.min() < -1.0:
        raise DecodeError(DropReason.NEGATIVE, f"last_visit_s below -1 ({last_visit.min():g})")
    total = float(weights.sum())
    if abs(total - 1.0) > 1e-6:
        raise DecodeError(DropReason.WEIGHTS_SUM, f"map_weights sum to {total:.9g}, not 1")


def _values_ok(pos, mu, var, sigma_v, last_visit, weights, consumed) -> bool:
    """Fast screen of the value rules with min/max reductions (NaN fails every comparison)."""
    for arr in (pos, mu, last_visit):
        if not (arr.min() >= -_MAX_ABS and arr.max() <= _MAX_ABS):
            return False
    for arr in (var, sigma_v, weights, consumed):
        if arr.size and not (arr.min() >= 0 and arr.max() <= _MAX_ABS):
            return False
    return bool(last_visit.min() >= -1.0 and abs(float(weights.sum()) - 1.0) <= 1e-6)


def encode_sample_set(msg: SampleSetMsg, validate: bool = True) -> bytes:
    """Encode; with ``validate`` the value rules of the decoder are checked first (EncodeError)."""
    try:
        pos = np.ascontiguousarray(msg.positions_m, dtype="<f8")
        n = pos.shape[0] if pos.ndim == 2 else -1
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise EncodeError(f"positions_m must be (N, 2), got shape {pos.shape}")
        cols = {}
        for name in ("mu", "var", "sigma_v", "last_visit_s", "map_weights"):
            arr = np.ascontiguousarray(getattr(msg, name), dtype="<f8")
            if arr.shape != (n,):
                raise EncodeError(f"{name} must be ({n},), got shape {arr.shape}")
            cols[name] = arr
        n_obs_in = np.asarray(msg.n_obs)
        prov_in = np.asarray(msg.provenance)
        if n_obs_in.shape != (n,) or prov_in.shape != (n,):
            raise EncodeError(f"n_obs and provenance must be ({n},), got {n_obs_in.shape} and {prov_in.shape}")
        if n_obs_in.size and (n_obs_in.min() < 0 or n_obs_in.max() > 0xFFFFFFFF):
            raise EncodeError("n_obs out of uint32 range")
        if prov_in.size and (prov_in.min() < 0 or prov_in.max() > 0xFFFF):
            raise EncodeError("provenance out of uint16 range")
        n_obs = np.ascontiguousarray(n_obs_in, dtype="<u4")
        prov = np.ascontiguousarray(prov_in, dtype="<u2")
        consumed = np.ascontiguousarray(msg.consumed, dtype="<f8")
        if consumed.ndim != 2 or consumed.shape[0] != n:
            raise EncodeError(f"consumed must be ({n}, A), got shape {consumed.shape}")
    except (TypeError, ValueError) as exc:
        if isinstance(exc, EncodeError):
            raise
        raise EncodeError(f"sample set arrays not convertible: {exc}") from exc
    if n < 1:
        raise EncodeError("a sample set needs at least one sample")
    if validate and not _values_ok(pos, cols["mu"], cols["var"], cols["sigma_v"], cols["last_visit_s"],
                                   cols["map_weights"], consumed):
        try:
            _check_sample_values(pos, cols["mu"], cols["var"], cols["sigma_v"], cols["last_visit_s"],
                                 cols["map_weights"], consumed)
        except DecodeError as exc:
            raise EncodeError(str(exc)) from None
        raise EncodeError("sample-set values out of range")  # pragma: no cover
    a = consumed.shape[1]
    body = b"".join((_SS_COUNTS.pack(n, a), pos.tobytes(), cols["mu"].tobytes(), cols["var"].tobytes(),
                     cols["sigma_v"].tobytes(), cols["last_visit_s"].tobytes(),
                     cols["map_weights"].tobytes(), consumed.tobytes(), n_obs.tobytes(), prov.tobytes()))
    return _pack_header(MsgType.SAMPLE_SET, msg.sender_sysid, msg.seq, msg.sim_time_s,
                        msg.sender_pos_m, len(body)) + body


def _decode_sample_set(payload: bytes, h: Header, limits: DecodeLimits) -> SampleSetMsg:
    _check_agent_sender(h)
    _check_sender_pos(h, limits)
    if h.body_len < _SS_COUNTS.size:
        raise DecodeError(DropReason.TRUNCATED, "sample-set body shorter than its counts")
    n, a = _SS_COUNTS.unpack_from(payload, HEADER_SIZE)
    if n < 1:
        raise DecodeError(DropReason.BAD_LENGTH, "empty sample set")
    if n > limits.max_samples:
        raise DecodeError(DropReason.TOO_MANY_SAMPLES, f"{n} samples > limit {limits.max_samples}")
    if a > limits.max_agents:
        raise DecodeError(DropReason.TOO_MANY_AGENTS, f"{a} ledger slots > limit {limits.max_agents}")
    if h.body_len != _ss_body_len(n, a):
        raise DecodeError(DropReason.BAD_LENGTH,
                          f"body of {h.body_len} bytes does not match N={n}, A={a} ({_ss_body_len(n, a)} expected)")
    off = HEADER_SIZE + _SS_COUNTS.size
    # all float64 fields are one contiguous block: copy it once, check it with a few reductions
    n_f8 = n * (7 + a)
    block = np.frombuffer(payload, dtype="<f8", count=n_f8, offset=off).astype(np.float64, copy=True)
    off += 8 * n_f8
    n_obs = np.frombuffer(payload, dtype="<u4", count=n, offset=off).astype(np.uint32, copy=True)
    prov = np.frombuffer(payload, dtype="<u2", count=n, offset=off + 4 * n).astype(np.uint16, copy=True)
    pos = block[: 2 * n].reshape(n, 2)
    mu, var, sigma_v, last_visit, weights = (block[(2 + i) * n: (3 + i) * n] for i in range(5))
    consumed = block[7 * n:].reshape(n, a)
    nonneg = (block[4 * n: 5 * n].min() >= 0 and block[3 * n: 4 * n].min() >= 0
              and block[6 * n:].min() >= 0)  # var, sigma_v, map_weights + consumed
    fast_ok = (block.min() >= -_MAX_ABS and block.max() <= _MAX_ABS and nonneg  # NaN fails every comparison
               and last_visit.min() >= -1.0 and abs(float(weights.sum()) - 1.0) <= 1e-6)
    if not fast_ok:
        _check_sample_values(pos, mu, var, sigma_v, last_visit, weights, consumed)  # raises with the detail
        raise DecodeError(DropReason.NOT_FINITE, "sample-set values out of range")  # pragma: no cover
    x0, x1, y0, y1 = limits.extent_m
    m = limits.margin_m
    xs, ys = pos[:, 0], pos[:, 1]
    if xs.min() < x0 - m or xs.max() > x1 + m or ys.min() < y0 - m or ys.max() > y1 + m:
        raise DecodeError(DropReason.OUT_OF_DOMAIN, "a sample position lies outside the domain")
    return SampleSetMsg(h.sender_sysid, h.seq, h.sim_time_s, h.sender_pos_m, pos, mu, var, sigma_v,
                        n_obs, last_visit, prov, weights, consumed)


# ----------------------------------------------------------------------------------------------
# status

_ST = struct.Struct("<dddBBHIIIIIdB")  # z, vx, vy, state, flags, peers, step, total, map, dropped, merges, loss, n_est
_FLAG_LOSS = 0x01


def _finite(name: str, v: float) -> float:
    v = float(v)
    if not math.isfinite(v) or abs(v) > _MAX_ABS:
        raise EncodeError(f"{name} = {v} is not a finite number")
    return v


def encode_status(msg: AgentStatusMsg) -> bytes:
    z = _finite("z_m", msg.z_m)
    vx, vy = (_finite("vel_m_s", v) for v in msg.vel_m_s)
    try:
        state = FlightState(int(msg.flight_state))
    except ValueError as exc:
        raise EncodeError(f"flight_state {msg.flight_state!r} unknown") from exc
    loss = float(msg.mlp_loss)
    flags = 0
    if math.isnan(loss):
        loss = 0.0
    else:
        _finite("mlp_loss", loss)
        flags |= _FLAG_LOSS
    ints = (msg.mission_step, msg.steps_total, msg.map_size, msg.dropped_msgs, msg.merges)
    if any(not 0 <= int(v) <= 0xFFFFFFFF for v in ints) or not 0 <= int(msg.peers_in_range) <= 0xFFFF:
        raise EncodeError(f"status counters out of range: {ints}, peers {msg.peers_in_range}")
    if len(msg.estimates) > 32:
        raise EncodeError(f"{len(msg.estimates)} estimates > 32")
    parts = [_ST.pack(z, vx, vy, int(state), flags, int(msg.peers_in_range), *(int(v) for v in ints),
                      loss, len(msg.estimates))]
    for name, value in msg.estimates:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise EncodeError(f"estimate name {name!r} must match {_NAME_RE.pattern}")
        raw = name.encode("ascii")
        parts.append(bytes([len(raw)]) + raw + struct.pack("<d", _finite(name, value)))
    body = b"".join(parts)
    return _pack_header(MsgType.STATUS, msg.sender_sysid, msg.seq, msg.sim_time_s, msg.sender_pos_m,
                        len(body)) + body


def _decode_status(payload: bytes, h: Header, limits: DecodeLimits) -> AgentStatusMsg:
    _check_agent_sender(h)
    _check_sender_pos(h, limits)
    if h.body_len < _ST.size:
        raise DecodeError(DropReason.TRUNCATED, f"status body of {h.body_len} bytes < {_ST.size}")
    z, vx, vy, state, flags, peers, step, total, msize, dropped, merges, loss, n_est = \
        _ST.unpack_from(payload, HEADER_SIZE)
    for name, v in (("z_m", z), ("vx", vx), ("vy", vy), ("mlp_loss", loss)):
        if not math.isfinite(v) or abs(v) > _MAX_ABS:
            raise DecodeError(DropReason.NOT_FINITE, f"status {name} = {v} not finite")
    if state not in FlightState._value2member_map_:
        raise DecodeError(DropReason.BAD_FIELD, f"flight state code {state} unknown")
    if flags & ~_FLAG_LOSS:
        raise DecodeError(DropReason.BAD_FIELD, f"status flags 0x{flags:02x} hold unknown bits")
    if n_est > 32:
        raise DecodeError(DropReason.BAD_LENGTH, f"{n_est} estimates > 32")
    off = HEADER_SIZE + _ST.size
    end = HEADER_SIZE + h.body_len
    estimates = []
    for _ in range(n_est):
        if off >= end:
            raise DecodeError(DropReason.TRUNCATED, "status estimates truncated")
        ln = payload[off]
        if off + 1 + ln + 8 > end:
            raise DecodeError(DropReason.TRUNCATED, "status estimate truncated")
        try:
            name = bytes(payload[off + 1: off + 1 + ln]).decode("ascii")
        except UnicodeDecodeError:
            raise DecodeError(DropReason.BAD_FIELD, "estimate name not ASCII") from None
        if not _NAME_RE.match(name):
            raise DecodeError(DropReason.BAD_FIELD, f"estimate name {name!r} malformed")
        (value,) = struct.unpack_from("<d", payload, off + 1 + ln)
        if not math.isfinite(value) or abs(value) > _MAX_ABS:
            raise DecodeError(DropReason.NOT_FINITE, f"estimate {name} = {value} not finite")
        estimates.append((name, value))
        off += 1 + ln + 8
    if off != end:
        raise DecodeError(DropReason.BAD_LENGTH, f"{end - off} trailing bytes after status")
    return AgentStatusMsg(h.sender_sysid, h.seq, h.sim_time_s, h.sender_pos_m, z, (vx, vy),
                          FlightState(state), step, total, msize, peers, dropped, merges,
                          loss if flags & _FLAG_LOSS else math.nan, tuple(estimates))


# ----------------------------------------------------------------------------------------------
# command

_CMD = struct.Struct("<BHB")


def encode_command(msg: OperatorCommandMsg) -> bytes:
    try:
        code = CommandCode(int(msg.command))
    except ValueError as exc:
        raise EncodeError(f"command code {msg.command!r} unknown") from exc
    if not 0 <= int(msg.target_sysid) <= 0xFFFF:
        raise EncodeError(f"target_sysid {msg.target_sysid} not in 0..65535")
    if not str(msg.issuer).isprintable():
        raise EncodeError(f"issuer {msg.issuer!r} holds control characters")
    raw = str(msg.issuer).encode("utf-8")
    if len(raw) > 64:
        raise EncodeError(f"issuer is {len(raw)} bytes > 64")
    body = _CMD.pack(int(code), int(msg.target_sysid), len(raw)) + raw
    return _pack_header(MsgType.COMMAND, msg.sender_sysid, msg.seq, msg.sim_time_s, msg.sender_pos_m,
                        len(body)) + body


def _decode_command(payload: bytes, h: Header, limits: DecodeLimits) -> OperatorCommandMsg:
    if h.body_len < _CMD.size:
        raise DecodeError(DropReason.TRUNCATED, "command body truncated")
    code, target, ln = _CMD.unpack_from(payload, HEADER_SIZE)
    if code not in CommandCode._value2member_map_:
        raise DecodeError(DropReason.BAD_FIELD, f"command code {code} unknown")
    if ln > 64:
        raise DecodeError(DropReason.BAD_FIELD, f"issuer of {ln} bytes > 64")
    if h.body_len != _CMD.size + ln:
        raise DecodeError(DropReason.BAD_LENGTH, f"command body {h.body_len} bytes, expected {_CMD.size + ln}")
    start = HEADER_SIZE + _CMD.size
    try:
        issuer = bytes(payload[start: start + ln]).decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError(DropReason.BAD_FIELD, "issuer not UTF-8") from None
    if not issuer.isprintable():
        raise DecodeError(DropReason.BAD_FIELD, "issuer holds control characters")
    return OperatorCommandMsg(h.sender_sysid, h.seq, h.sim_time_s, CommandCode(code), target, issuer,
                              h.sender_pos_m)


# ----------------------------------------------------------------------------------------------
# kernel statistics (message type 4)
#
# body: nx u16, ny u16, n_blocks u16; per block: origin u16, version u32, t_s f64, n u32, m u32,
# flags u8 (bit 0 has_ll, bit 1 fine: a block of the fine layer, whose cells index the 2nx x 2ny
# grid and which carries no coverage, m = 0), then idx u16[n], omega f16[n], mean f16[n],
# var f16[n], ll f16[n] (if has_ll), cov_idx u16[m], cov f32[m], and with flags bit 2 (field
# mode) the origin's signature, 64 bytes. An origin appears at most once per layer.
#
# The signature is the origin's ECDSA P-256 (r || s, 32 bytes each) over
# ``kernel_block_signed_bytes``: a domain tag, the swarm, the grid, and the block as it goes on the
# wire without its signature. Relays forward the block's bytes as the origin quantized them, so the
# signature holds through any chain of peers (comms.security.blocksign).

_KS_COUNTS = struct.Struct("<HHH")
_KB_HEAD = struct.Struct("<HIdIIB")
KERNEL_SIG_BYTES = 64
"""Bytes of a kernel block's origin signature (ECDSA P-256, r and s as 32-byte big-endian)."""
_KB_SIGNED = 4
_KB_SIGN_TAG = b"d2oc/kernel-block/v1\0"


def _kernel_block_parts(b) -> list[bytes]:
    """A block's bytes on the wire without its signature (``KernelBlockMsg`` or
    ``onboard.core.fusion.Block``: the same fields); the header's flags carry bit 2 when it is signed."""
    n, m = len(b.idx), len(b.cov_idx)
    has_ll = b.ll is not None
    arrays = [(b.idx, "<u2", n), (b.omega, "<f2", n), (b.mean, "<f2", n), (b.var, "<f2", n)]
    if has_ll:
        arrays.append((b.ll, "<f2", n))
    arrays += [(b.cov_idx, "<u2", m), (b.cov, "<f4", m)]
    if not 1 <= int(b.origin) <= 0xFFFF or not 0 <= int(b.version) <= 0xFFFFFFFF:
        raise EncodeError(f"kernel block origin {b.origin} / version {b.version} out of range")
    if not (math.isfinite(float(b.t_s)) and float(b.t_s) >= 0):
        raise EncodeError(f"kernel block t_s {b.t_s} is not a finite non-negative number")
    fine = bool(getattr(b, "fine", False))
    if fine and m:
        raise EncodeError("a fine-layer kernel block carries no coverage")
    sig = bytes(getattr(b, "sig", b"") or b"")
    if sig and len(sig) != KERNEL_SIG_BYTES:
        raise EncodeError(f"kernel block signature of {len(sig)} bytes, not {KERNEL_SIG_BYTES}")
    parts = [_KB_HEAD.pack(int(b.origin), int(b.version), float(b.t_s), n, m,
                           int(has_ll) | (int(fine) << 1) | (_KB_SIGNED if sig else 0))]
    for arr, dt, k in arrays:
        a = np.ascontiguousarray(arr, dtype=dt)
        if a.shape != (k,):
            raise EncodeError(f"kernel block arrays must be ({k},), got {a.shape}")
        parts.append(a.tobytes())
    return parts


def kernel_block_signed_bytes(swarm: str, nx: int, ny: int, b) -> bytes:
    """What a kernel block's origin signs: a domain tag, the swarm's name, the grid, and the block's
    wire bytes without the signature (its header flagged as signed). Any change to a cell, the
    version, the time, the layer or the grid changes these bytes."""
    sw = str(swarm).encode("utf-8")
    parts = _kernel_block_parts(b)
    head = bytearray(parts[0])
    head[-1] |= _KB_SIGNED  # the same bytes whether ``b`` carries its signature yet or not
    return b"".join([_KB_SIGN_TAG, struct.pack("<H", len(sw)), sw, struct.pack("<HH", int(nx), int(ny)),
                     bytes(head), *parts[1:]])


def encode_kernel_stats(msg: KernelStatsMsg) -> bytes:
    nx, ny = int(msg.nx), int(msg.ny)
    if not (1 <= nx and 1 <= ny and nx * ny <= 0xFFFF):
        raise EncodeError(f"kernel grid {nx}x{ny} must hold 1..65535 cells")
    if len(msg.blocks) > 0xFFFF:
        raise EncodeError("too many kernel blocks")
    parts = [_KS_COUNTS.pack(nx, ny, len(msg.blocks))]
    for b in msg.blocks:
        parts += _kernel_block_parts(b)
        sig = bytes(getattr(b, "sig", b"") or b"")
        if sig:
            parts.append(sig)
    body = b"".join(parts)
    return _pack_header(MsgType.KERNEL_STATS, msg.sender_sysid, msg.seq, msg.sim_time_s,
                        msg.sender_pos_m, len(body)) + body


def _decode_kernel_stats(payload: bytes, h: Header, limits: DecodeLimits) -> KernelStatsMsg:
    _check_agent_sender(h)
    _check_sender_pos(h, limits)
    if h.body_len < _KS_COUNTS.size:
        raise DecodeError(DropReason.TRUNCATED, "kernel-stats body shorter than its counts")
    nx, ny, nb = _KS_COUNTS.unpack_from(payload, HEADER_SIZE)
    g = nx * ny
    if nx < 1 or ny < 1 or g > 0xFFFF:
        raise DecodeError(DropReason.BAD_FIELD, f"kernel grid {nx}x{ny} out of range")
    if nb > 2 * limits.max_agents:
        raise DecodeError(DropReason.TOO_MANY_AGENTS,
                          f"{nb} kernel blocks > limit {2 * limits.max_agents} (two layers of {limits.max_agents} origins)")
    off = HEADER_SIZE + _KS_COUNTS.size
    end = HEADER_SIZE + h.body_len
    blocks, origins = [], set()
    for _ in range(nb):
        if off + _KB_HEAD.size > end:
            raise DecodeError(DropReason.TRUNCATED, "kernel block header past the body")
        origin, version, t_s, n, m, flags = _KB_HEAD.unpack_from(payload, off)
        off += _KB_HEAD.size
        if flags > 7:
            raise DecodeError(DropReason.BAD_FIELD, f"kernel block flags {flags} are not 0..7")
        has_ll, fine, signed = bool(flags & 1), bool(flags & 2), bool(flags & _KB_SIGNED)
        n_sig = KERNEL_SIG_BYTES if signed else 0
        if fine and m:
            raise DecodeError(DropReason.BAD_FIELD, f"fine-layer kernel block from {origin} carries coverage")
        k16 = 4 if has_ll else 3
        if off + (2 + 2 * k16) * n + 6 * m + n_sig > end:
            raise DecodeError(DropReason.BAD_LENGTH, f"kernel block of {n} cells, {m} covered past the body")
        if origin < 1 or (fine, origin) in origins:
            raise DecodeError(DropReason.BAD_SENDER, f"kernel block origin {origin} is 0 or repeated")
        origins.add((fine, origin))
        if not (math.isfinite(t_s) and 0 <= t_s <= _MAX_ABS):
            raise DecodeError(DropReason.NOT_FINITE, f"kernel block time {t_s} is not finite")
        idx = np.frombuffer(payload, "<u2", n, off).astype(np.uint16)
        f16 = np.frombuffer(payload, "<f2", k16 * n, off + 2 * n).astype(np.float16)
        off += (2 + 2 * k16) * n
        cov_idx = np.frombuffer(payload, "<u2", m, off).astype(np.uint16)
        cov = np.frombuffer(payload, "<f4", m, off + 2 * m).astype(np.float32)
        off += 6 * m
        sig = bytes(payload[off: off + n_sig])
        off += n_sig
        omega, mean, var = f16[:n], f16[n:2 * n], f16[2 * n:3 * n]
        ll = f16[3 * n:] if has_ll else None
        for name, ix, top in (("idx", idx, 4 * g if fine else g), ("cov_idx", cov_idx, g)):
            if ix.size and (int(ix.max()) >= top or np.any(np.diff(ix.astype(np.int64)) <= 0)):
                raise DecodeError(DropReason.BAD_FIELD, f"kernel block {name} not ascending within the grid")
        if not (np.isfinite(f16).all() and np.isfinite(cov).all()):
            raise DecodeError(DropReason.NOT_FINITE, "kernel block holds NaN or inf")
        if (n and (omega.min() < 0 or var.min() < 0)) or (m and cov.min() < 0):
            raise DecodeError(DropReason.NEGATIVE, "kernel block holds a negative weight, variance or coverage")
        blocks.append(KernelBlockMsg(int(origin), int(version), float(t_s), idx, omega, mean, var,
                                     cov_idx, cov, ll, fine, sig))
    if off != end:
        raise DecodeError(DropReason.BAD_LENGTH, f"kernel-stats body has {end - off} bytes left over")
    return KernelStatsMsg(h.sender_sysid, h.seq, h.sim_time_s, h.sender_pos_m, int(nx), int(ny),
                          tuple(blocks))


# ----------------------------------------------------------------------------------------------
# dispatch

_DECODERS = {
    MsgType.SAMPLE_SET: _decode_sample_set,
    MsgType.STATUS: _decode_status,
    MsgType.COMMAND: _decode_command,
    MsgType.KERNEL_STATS: _decode_kernel_stats,
}


def encode(msg: Message) -> bytes:
    """Encode any message type."""
    if isinstance(msg, SampleSetMsg):
        return encode_sample_set(msg)
    if isinstance(msg, AgentStatusMsg):
        return encode_status(msg)
    if isinstance(msg, OperatorCommandMsg):
        return encode_command(msg)
    if isinstance(msg, KernelStatsMsg):
        return encode_kernel_stats(msg)
    raise EncodeError(f"cannot encode {type(msg).__name__}")


def decode(payload: bytes, limits: DecodeLimits, expect: MsgType | None = None) -> Message:
    """Decode and validate any message; ``expect`` restricts the type (else BAD_TYPE)."""
    h = peek_header(payload, limits.max_payload_bytes)
    if expect is not None and h.msg_type != expect:
        raise DecodeError(DropReason.BAD_TYPE, f"message type {h.msg_type}, expected {int(expect)}")
    try:
        return _DECODERS[MsgType(h.msg_type)](payload, h, limits)
    except DecodeError:
        raise
    except (struct.error, ValueError, IndexError) as exc:  # belt and braces: never leak a raw error
        raise DecodeError(DropReason.BAD_LENGTH, f"malformed body: {exc}") from exc


def decode_sample_set(payload: bytes, limits: DecodeLimits) -> SampleSetMsg:
    return decode(payload, limits, MsgType.SAMPLE_SET)  # type: ignore[return-value]


def decode_status(payload: bytes, limits: DecodeLimits) -> AgentStatusMsg:
    return decode(payload, limits, MsgType.STATUS)  # type: ignore[return-value]


def decode_command(payload: bytes, limits: DecodeLimits) -> OperatorCommandMsg:
    return decode(payload, limits, MsgType.COMMAND)  # type: ignore[return-value]


def decode_kernel_stats(payload: bytes, limits: DecodeLimits) -> KernelStatsMsg:
    return decode(payload, limits, MsgType.KERNEL_STATS)  # type: ignore[return-value]
