"""Recorder: a MAVLink ``.tlog`` and a Zenoh log, written record by record.

``.tlog`` (the format MAVProxy / QGroundControl write and pymavlink's ``mavutil`` reads): each
record is an 8-byte big-endian timestamp in microseconds since the Unix epoch followed by the raw
bytes of one MAVLink message. pymavlink writes nothing on UDP links, so we write it ourselves.

Zenoh log (``zenoh.log``, our own): a 8-byte magic ``D2ZLOG01`` then records
``>Q`` µs timestamp, ``>H`` key length, key (UTF-8), ``>I`` payload length, payload.

Segments: a ground station restarted on the same run folder never reopens a recording. The first
process writes ``mavlink.tlog`` / ``zenoh.log``; each later one the next free ``mavlink.<k>.tlog`` /
``zenoh.<k>.log`` (k = 1, 2, ...). ``segment_paths`` lists them in order, ``read_tlog_segments`` and
``read_zenoh_segments`` join them in time order. Records reach the file whole: the writer collects
complete records and hands them to one ``os.write`` at a time (every 0.25 s or 64 KiB), so a crash
(SIGKILL) loses at most the last quarter second and never leaves half a record.
"""
from __future__ import annotations

import heapq
import logging
import os
import re
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

from .errors import RecordingError

__all__ = ["TlogWriter", "ZenohLogWriter", "read_zenoh_log", "read_tlog", "ZenohRecord",
           "ZLOG_MAGIC", "segment_paths", "next_segment_path", "read_tlog_segments",
           "read_zenoh_segments"]

log = logging.getLogger(__name__)
ZLOG_MAGIC = b"D2ZLOG01"
_TS = struct.Struct(">Q")
_ZHEAD = struct.Struct(">QH")
_ZLEN = struct.Struct(">I")
MAX_ZENOH_PAYLOAD = 1 << 24


class _Writer:
    """Thread-safe appending writer: whole records, flushed by one ``os.write`` per batch."""

    FLUSH_EVERY_S = 0.25
    FLUSH_BYTES = 64 * 1024

    def __init__(self, path: str | Path, header: bytes = b"") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:        # O_EXCL: a recording is never reopened (a restart writes the next segment)
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.path}: {exc}") from exc
        self._lock = threading.Lock()
        self._buf = bytearray(header)
        self._last_flush = time.monotonic()
        self.records = 0
        self.bytes = 0
        self._flush_locked()

    def _write(self, data: bytes) -> None:
        with self._lock:
            if self._fd is None:
                return
            self._buf += data
            self.records += 1
            self.bytes += len(data)
            if len(self._buf) >= self.FLUSH_BYTES or time.monotonic() - self._last_flush >= self.FLUSH_EVERY_S:
                self._flush_locked()

    def _flush_locked(self) -> None:
        view = memoryview(self._buf)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        view.release()
        self._buf.clear()
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        with self._lock:
            if self._fd is not None:
                self._flush_locked()

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                try:
                    self._flush_locked()
                finally:
                    os.close(self._fd)
                    self._fd = None


_SEG = re.compile(r"^(?P<stem>.+?)(?:\.(?P<k>[1-9][0-9]*))?(?P<suf>\.[^.]+)$")


def segment_paths(run_dir: str | Path, name: str) -> list[Path]:
    """The segments of recording ``name`` (``mavlink.tlog``) in ``run_dir``, in writing order:
    ``name`` itself, then ``<stem>.1<suffix>``, ``<stem>.2<suffix>``, ..."""
    d, base = Path(run_dir), Path(name)
    found: list[tuple[int, Path]] = []
    if not d.is_dir():
        return []
    for p in d.iterdir():
        m = _SEG.match(p.name)
        if m and p.is_file() and m["stem"] == base.stem and m["suf"] == base.suffix:
            found.append((int(m["k"] or 0), p))
    return [p for _, p in sorted(found)]


def next_segment_path(run_dir: str | Path, name: str) -> Path:
    """Where a new recording ``name`` goes: ``name`` if there is none yet, else the next segment."""
    d, base = Path(run_dir), Path(name)
    have = segment_paths(d, name)
    if not have:
        return d / name
    m = _SEG.match(have[-1].name)
    return d / f"{base.stem}.{int(m['k'] or 0) + 1}{base.suffix}"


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


def read_tlog_segments(run_dir: str | Path, name: str = "mavlink.tlog"):
    """Yield ``(t_wall_s, msg)`` from every segment of ``name`` in ``run_dir``, joined in time order."""
    segs = segment_paths(run_dir, name)
    if not segs:
        raise RecordingError(f"no {name} segment in {run_dir}")
    yield from heapq.merge(*(read_tlog(p) for p in segs), key=lambda r: r[0])


def read_zenoh_segments(run_dir: str | Path, name: str = "zenoh.log") -> Iterator[ZenohRecord]:
    """The records of every segment of ``name`` in ``run_dir``, joined in time order."""
    segs = segment_paths(run_dir, name)
    if not segs:
        raise RecordingError(f"no {name} segment in {run_dir}")
    yield from heapq.merge(*(read_zenoh_log(p) for p in segs), key=lambda r: r.t_wall_s)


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
