"""A signing proxy for MAVLink applications that cannot sign (MAVSDK 4.x, older GCS software).

    python -m comms sign-proxy --key keys/mavlink.key --vehicle-listen 127.0.0.1:14540 \
        --vehicle 127.0.0.1:14580 --app 127.0.0.1:14640 [--link-id 7]

Run it on the companion computer next to the app. The vehicle's stream arrives on
``--vehicle-listen`` (where PX4 sends its API link), is checked by our verifier and forwarded to
the app at ``--app`` (e.g. MAVSDK ``udpin://127.0.0.1:14640``); what the app sends back is signed
with the key (own link id, monotonic timestamps) and forwarded to the vehicle at ``--vehicle``.
MAVLink 1 frames from the app cannot be signed and are dropped (counted). The unsigned hop
never leaves the host: bind the app side to 127.0.0.1.

The proxy signs only for its app: a datagram on the app side from any other address than
``--app`` (another local process, a forged source) is dropped and counted (``app_foreign``),
never signed. Towards the app it forwards only what verified: signed frames and unsigned
RADIO_STATUS (a radio's link report); an unsigned HEARTBEAT is dropped, since the app would take
its mode and armed flag as the vehicle's.

``ProxyCore`` is the pure part (bytes in, bytes out, time passed in).
"""

from __future__ import annotations

import argparse
import logging
import select
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

from .keygen import load_signing_key
from .mavsign import MSG_RADIO_STATUS, SignatureVerifier, VerifierConfig, mavlink_timestamp, sign_frame

__all__ = ["ProxyCore", "SigningProxy", "main"]

log = logging.getLogger(__name__)


@dataclass
class ProxyCore:
    """Verify vehicle -> app, sign app -> vehicle."""

    key: bytes
    link_id: int = 7  # link id of the signed stream the proxy produces
    verify_vehicle: bool = True  # drop vehicle frames our verifier rejects (unsigned telemetry too)
    # towards the app: unsigned RADIO_STATUS only (an unsigned HEARTBEAT would be the app's vehicle state)
    config: VerifierConfig = field(default_factory=lambda: VerifierConfig(
        unsigned_allow_msgids=frozenset({MSG_RADIO_STATUS})))
    stats: dict[str, int] = field(default_factory=lambda: {"to_app": 0, "to_vehicle": 0, "app_dropped": 0,
                                                           "app_foreign": 0})
    _ts: int = 0

    def __post_init__(self) -> None:
        self.verifier = SignatureVerifier(self.key, self.config, name="sign-proxy")

    def from_vehicle(self, data: bytes, now_s: float) -> bytes:
        out = self.verifier.gate_datagram(data, now_s) if self.verify_vehicle else data
        if out:
            self.stats["to_app"] += 1
        return out

    def from_app(self, data: bytes, now_s: float) -> bytes:
        out = []
        pos = 0
        data = bytes(data)
        while pos < len(data):
            b = data[pos]
            if b == 0xFD and pos + 12 <= len(data):
                plen, flags = data[pos + 1], data[pos + 2]
                end = pos + 10 + plen + 2 + (13 if flags & 1 else 0)
                if end > len(data):
                    break
                frame = data[pos:end]
                self._ts = max(self._ts + 1, mavlink_timestamp(now_s))
                try:
                    out.append(sign_frame(frame, self.key, self.link_id, self._ts))
                except (KeyError, ValueError):  # unknown message id: not ours to sign
                    self.stats["app_dropped"] += 1
                pos = end
            elif b == 0xFE and pos + 8 <= len(data):
                self.stats["app_dropped"] += 1  # MAVLink 1 cannot be signed
                pos += 6 + data[pos + 1] + 2
            else:
                self.stats["app_dropped"] += 1
                break
        if out:
            self.stats["to_vehicle"] += 1
        return b"".join(out)


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"bad address {text!r}: expected HOST:PORT")
    return host, int(port)


class SigningProxy:
    """Two UDP sockets and one thread around a ProxyCore; ``start()`` / ``close()``."""

    def __init__(self, core: ProxyCore, vehicle_listen: tuple[str, int], vehicle: tuple[str, int],
                 app: tuple[str, int], app_bind: tuple[str, int] = ("127.0.0.1", 0)) -> None:
        self.core = core
        self.vehicle = vehicle
        self.app = (socket.gethostbyname(app[0]), int(app[1]))  # numeric: compared with each sender
        self.vsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vsock.bind(vehicle_listen)
        self.asock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.asock.bind(app_bind)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sign-proxy", daemon=True)

    def start(self) -> "SigningProxy":
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.vsock, self.asock], [], [], 0.2)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                now = time.time()
                try:
                    if s is self.vsock:
                        out = self.core.from_vehicle(data, now)
                        if out:
                            self.asock.sendto(out, self.app)
                    elif tuple(addr[:2]) != self.app:
                        self.core.stats["app_foreign"] += 1  # signs for its app only
                        n = self.core.stats["app_foreign"]
                        if n <= 5 or n % 100 == 0:
                            log.warning("sign-proxy: datagram from %s:%d on the app side dropped "
                                        "(not the app %s:%d); %d so far", *addr[:2], *self.app, n)
                    else:
                        out = self.core.from_app(data, now)
                        if out:
                            self.vsock.sendto(out, self.vehicle)
                except OSError as exc:
                    log.debug("sign-proxy send failed: %s", exc)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vsock.close()
        self.asock.close()


def add_proxy_parser(sub) -> None:
    p = sub.add_parser("sign-proxy", help="sign for a MAVLink app that cannot (MAVSDK 4.x); see docs/SECURITY.md")
    p.add_argument("--key", required=True, help="32-byte signing key file (mode 600)")
    p.add_argument("--vehicle-listen", default="127.0.0.1:14540", help="where the vehicle sends (default 127.0.0.1:14540)")
    p.add_argument("--vehicle", default="127.0.0.1:14580", help="where the vehicle listens (default 127.0.0.1:14580)")
    p.add_argument("--app", default="127.0.0.1:14640", help="where the app listens (default 127.0.0.1:14640)")
    p.add_argument("--link-id", type=int, default=7, help="link id of the proxy's signed stream (default 7)")
    p.add_argument("--no-verify", action="store_true", help="forward the vehicle's frames unchecked")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds")


def run_proxy(args) -> int:
    if not 0 <= args.link_id <= 255:
        raise ValueError(f"--link-id {args.link_id} not in 0..255")
    core = ProxyCore(load_signing_key(args.key), args.link_id, verify_vehicle=not args.no_verify)
    proxy = SigningProxy(core, _addr(args.vehicle_listen), _addr(args.vehicle), _addr(args.app)).start()
    print(f"sign-proxy: vehicle {args.vehicle_listen} <-> app {args.app}; Ctrl-C to stop", flush=True)
    try:
        end = None if args.duration_s is None else time.monotonic() + args.duration_s
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        proxy.close()
    print(f"sign-proxy: {core.stats} verifier {core.verifier.counts}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m comms")
    add_proxy_parser(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    try:
        return run_proxy(args)
    except (ValueError, OSError) as exc:
        print(f"python -m comms sign-proxy: error: {exc}", file=sys.stderr)
        return 2
