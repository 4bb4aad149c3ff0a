"""Recorder: a MAVLink ``.tlog`` and a Zenoh log, written record by record.

``.tlog`` (the format MAVProxy / QGroundControl write and pymavlink's ``mavutil`` reads): each
record is an 8-byte big-endian timestamp in microseconds since the Unix epoch followed by the raw
bytes of one MAVLink message. pymavlink writes nothing on UDP links, so we write it ourselves.

Zenoh log (``zenoh.log``, our own): a 8-byte magic ``D2ZLOG01`` then records
``>Q`` µs timestamp, ``>H`` key length, key (UTF-8), ``>I`` payload length, payload.
"""
from __future__ import annotations

import logging
import struct
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

from .errors import RecordingError

__all__ = ["TlogWriter", "ZenohLogWriter", "read_zenoh_log", "read_tlog", "ZenohRecord",
           "ZLOG_MAGIC"]

log = logging.getLogger(__name__)
ZLOG_MAGIC = b"D2ZLOG01"
_TS = struct.Struct(">Q")
_ZHEAD = struct.Struct(">QH")
_ZLEN = struct.Struct(">I")
MAX_ZENOH_PAYLOAD = 1 << 24


class _Writer:
    """Thread-safe appending writer with periodic flush."""

    def __init__(self, path: str | Path, header: bytes = b"") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO | None = open(self.path, "wb")
        self._lock = threading.Lock()
        self.records = 0
        self.bytes = 0
        if header:
            self._f.write(header)

    def _write(self, data: bytes) -> None:
        with self._lock:
            if self._f is None:
                return
            self._f.write(data)
            self.records += 1
            self.bytes += len(data)
            if self.records % 500 == 0:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.flush()
                self._f.close()
                self._f = None


class TlogWriter(_Writer):
    """``write(raw_msg_bytes, t_wall_s)`` appends one record."""

    def write(self, raw: bytes, t_wall_s: float) -> None:
        self._write(_TS.pack(int(t_wall_s * 1e6)) + bytes(raw))


class ZenohLogWriter(_Writer):
    def __init__(self, path: str | Path) -> None:
        super().__init__(path, ZLOG_MAGIC)

    def write(self, key: str, payload: bytes, t_wall_s: float) -> None:
        k = key.encode("utf-8")
        self._write(_ZHEAD.pack(int(t_wall_s * 1e6), len(k)) + k + _ZLEN.pack(len(payload))
                    + bytes(payload))


@dataclass(frozen=True)
class ZenohRecord:
    t_wall_s: float
    key: str
    payload: bytes


def read_zenoh_log(path: str | Path) -> Iterator[ZenohRecord]:
    """Yield the records of a Zenoh log; a truncated last record (crash) is ignored."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot read zenoh log {p}: {exc}") from exc
    if data[:8] != ZLOG_MAGIC:
        raise RecordingError(f"{p} is not a zenoh log (bad magic)")
    off = 8
    n = len(data)
    while off + _ZHEAD.size <= n:
        ts, klen = _ZHEAD.unpack_from(data, off)
        o = off + _ZHEAD.size
        if o + klen + 4 > n:
            break
        key = data[o:o + klen].decode("utf-8", "replace")
        (plen,) = _ZLEN.unpack_from(data, o + klen)
        o += klen + 4
        if plen > MAX_ZENOH_PAYLOAD or o + plen > n:
            break
        yield ZenohRecord(ts / 1e6, key, data[o:o + plen])
        off = o + plen


def read_tlog(path: str | Path, dialect_module=None):
    """Yield ``(t_wall_s, msg)`` from a .tlog with pymavlink's own reader (``mavutil``)."""
    from pymavlink import mavutil
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"no tlog at {p}")
    _use_dialect()
    mlog = mavutil.mavlink_connection(str(p), dialect="d2oc_mavlink", robust_parsing=True)
    try:
        while True:
            m = mlog.recv_match()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            yield float(getattr(m, "_timestamp", 0.0)), m
    finally:
        mlog.close()


def _use_dialect() -> None:
    """Make pymavlink's ``dialect=`` lookup find our generated module."""
    import sys

    import pymavlink.dialects.v10 as v10
    import pymavlink.dialects.v20 as v20
    from comms.dialect import DIALECT_NAME, load_mavlink
    mod = load_mavlink()
    for pkg in (v10, v20):
        sys.modules.setdefault(f"{pkg.__name__}.{DIALECT_NAME}", mod)
        setattr(pkg, DIALECT_NAME, mod)
