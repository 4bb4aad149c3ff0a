"""The MAVLink GCS link: one UDP socket on port 14550 for every vehicle (per-sysid state).

A thin adapter: a receive thread parses each datagram with the project's dialect, hands every
message to the ``SwarmState`` and its raw bytes to the ``.tlog`` recorder; commands go out as
COMMAND_LONG to the address each vehicle sends from (its GCS listen port 18570+i), with retries
until a COMMAND_ACK arrives. The GCS sends its own HEARTBEAT (sysid 255, MAV_TYPE_GCS) at 1 Hz.

With ``signing`` (field mode) our verifier gates every datagram, and a message that is not
signed (the unsigned HEARTBEAT / RADIO_STATUS the verifier lets through, as PX4 does) is counted
(``stats["unsigned_ignored"]``, an alert per claimed sysid) and goes nowhere: not to the state,
not to the recorder, and its sender never becomes a vehicle's address; otherwise one forged
heartbeat would add a phantom vehicle, change a vehicle's mode on the dashboard and redirect
land-all to the forger.
"""
from __future__ import annotations

import logging
import math
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable

from comms.dialect import load_mavlink
from comms.mavlink import ArduCopterMode, MavDecoder, Px4AutoSubMode, Px4MainMode
from comms.mavlink.enums import MAV_AUTOPILOT_ARDUPILOTMEGA
from comms.security.mavsign import message_is_signed

from .errors import CommandError
from .state import SwarmState

__all__ = ["GcsLinkConfig", "GcsLink", "ACTIONS", "command_for"]

log = logging.getLogger(__name__)
mavlink = load_mavlink()
ACTIONS = ("hold", "land", "rtl")


@dataclass(frozen=True)
class GcsLinkConfig:
    """Where the GCS link listens and whom it talks to."""

    host: str = "127.0.0.1"
    """Address to bind (and of the vehicles, for ``gcs_in_base`` before a vehicle is heard)."""
    port: int = 14550
    """UDP port every vehicle sends its GCS stream to."""
    gcs_in_base: int = 18570
    """Vehicle i (sysid i+1) listens on gcs_in_base + i (used until its source address is known)."""
    sysid: int = 255
    """Our own MAVLink system id (GCS convention)."""
    compid: int = 190
    """Our component id (MAV_COMP_ID_MISSIONPLANNER, what QGroundControl uses)."""
    heartbeat_period_s: float = 1.0
    """Wall seconds between our HEARTBEATs."""
    command_retry_s: float = 1.0
    """Wall seconds before a command without COMMAND_ACK is sent again."""
    command_retries: int = 3
    """Extra sends of an unacknowledged command."""


def command_for(action: str, autopilot: int) -> tuple[int, list[float]]:
    """COMMAND_LONG id and params for an operator action on a PX4 (12) or ArduPilot (3) vehicle."""
    if action == "land":
        return mavlink.MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan]
    if action == "rtl":
        return mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0] * 7
    if action == "hold":
        custom = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return mavlink.MAV_CMD_DO_SET_MODE, [custom, float(ArduCopterMode.LOITER), 0.0, 0.0, 0.0, 0.0, 0.0]
        return mavlink.MAV_CMD_DO_SET_MODE, [custom, float(Px4MainMode.AUTO), float(Px4AutoSubMode.LOITER),
                                             0.0, 0.0, 0.0, 0.0]  # PX4 AUTO.LOITER (Hold)
    raise CommandError(f"unknown action {action!r}; one of {', '.join(ACTIONS)}")


class GcsLink:
    """``start()`` / ``close()``; ``send_action(action, sysid)`` (0 = every known vehicle)."""

    def __init__(self, cfg: GcsLinkConfig, state: SwarmState,
                 on_raw: Callable[[bytes, float], None] | None = None,
                 clock: Callable[[], float] = time.time, signing=None) -> None:
        self.cfg = cfg
        self.state = state
        self.on_raw = on_raw
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind((cfg.host, cfg.port))
        self.sock.settimeout(0.2)
        self.addr: dict[int, tuple[str, int]] = {}
        self.decoder = MavDecoder(mavlink)
        self.tx = mavlink.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.signing = signing  # comms.security.LinkSigning: sign commands, verify what vehicles send
        if signing is not None:
            signing.attach(self.tx, link_id=2)
        self.tx_lock = threading.Lock()
        self.stop_evt = threading.Event()
        self.stats = {"datagrams": 0, "messages": 0, "bad": 0, "sent": 0, "unsigned_ignored": 0}
        self._unsigned_alerted: set[int] = set()
        self._retry: dict[tuple[int, int], list] = {}
        self._threads: list[threading.Thread] = []

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> "GcsLink":
        for target, name in ((self._rx_loop, "gcs-rx"), (self._tx_loop, "gcs-tx")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info("GCS link on udp %s:%d", self.cfg.host, self.cfg.port)
        return self

    def close(self) -> None:
        self.stop_evt.set()
        for t in self._threads:
            t.join(2.0)
        self.sock.close()

    # ---------------------------------------------------------------- receive
    def _rx_loop(self) -> None:
        while not self.stop_evt.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                if self.stop_evt.is_set():
                    return
                continue
            self.handle_datagram(data, addr, self.clock())

    def handle_datagram(self, data: bytes, addr, now_s: float) -> None:
        """Parse one datagram; every message goes to the recorder and the state. Never raises."""
        self.stats["datagrams"] += 1
        if self.signing is not None:
            data = self.signing.gate(data)  # our verifier: unsigned / forged / replayed frames dropped
        dst = self.decoder.stats
        bad_before = dst.bad_data + dst.errors
        msgs = self.decoder.decode(data)
        self.stats["bad"] += dst.bad_data + dst.errors - bad_before
        for m in msgs:
            if self.signing is not None and self.signing.enabled and not message_is_signed(m):
                self._ignore_unsigned(m, addr, now_s)
                continue
            self.stats["messages"] += 1
            if self.on_raw is not None:
                self.on_raw(bytes(m.get_msgbuf()), now_s)
            sysid = m.get_srcSystem()
            if m.get_srcComponent() == 1:
                self.addr[sysid] = addr
            if m.get_type() == "COMMAND_ACK":
                self._retry.pop((sysid, int(m.command)), None)
            try:
                self.state.on_mavlink(m, now_s)
            except Exception:  # a state bug must not kill ingest
                log.exception("state update failed for %s", m.get_type())

    def _ignore_unsigned(self, m, addr, now_s: float) -> None:
        self.stats["unsigned_ignored"] += 1
        sysid = m.get_srcSystem()
        if sysid not in self._unsigned_alerted and len(self._unsigned_alerted) < 256:
            self._unsigned_alerted.add(sysid)
            self.state.alert(now_s, "warning", f"vehicle {sysid}",
                             f"unsigned {m.get_type()} from {addr[0]}:{addr[1]} ignored (field mode)")
            log.warning("unsigned %s claiming sysid %d from %s ignored", m.get_type(), sysid, addr)

    # ---------------------------------------------------------------- send
    def _send(self, msg, addr) -> None:
        with self.tx_lock:
            buf = msg.pack(self.tx)
        try:
            self.sock.sendto(buf, addr)
        except OSError as exc:
            log.warning("GCS send to %s failed: %s", addr, exc)
            return
        self.stats["sent"] += 1
        if self.on_raw is not None:
            self.on_raw(buf, self.clock())

    def _vehicle_addr(self, sysid: int) -> tuple[str, int]:
        return self.addr.get(sysid) or (self.cfg.host, self.cfg.gcs_in_base + sysid - 1)

    def known_sysids(self) -> list[int]:
        with self.state.lock:
            return sorted(self.state.vehicles)

    def send_action(self, action: str, sysid: int = 0) -> list[int]:
        """Send ``action`` (hold | land | rtl) to vehicle ``sysid`` or to all (0); returns targets."""
        if action not in ACTIONS:
            raise CommandError(f"unknown action {action!r}; one of {', '.join(ACTIONS)}")
        targets = self.known_sysids() if sysid == 0 else [int(sysid)]
        if sysid and sysid not in self.state.vehicles:
            raise CommandError(f"no vehicle with sysid {sysid} seen on the GCS link")
        now = self.clock()
        for s in targets:
            autopilot = self.state.vehicles[s].autopilot
            cmd, params = command_for(action, autopilot)
            self.state.on_command_sent(action, s, cmd, now)
            self._retry[(s, cmd)] = [action, params, now, 0]
            self._send_command(s, cmd, params, 0)
        self.state.alert(now, "info", "operator",
                         f"{action.upper()} sent to {'all vehicles' if sysid == 0 else f'vehicle {sysid}'}")
        return targets

    def _send_command(self, sysid: int, cmd: int, params: list[float], confirmation: int) -> None:
        msg = mavlink.MAVLink_command_long_message(sysid, 1, cmd, confirmation, *params)
        self._send(msg, self._vehicle_addr(sysid))

    def _tx_loop(self) -> None:
        next_hb = 0.0
        while not self.stop_evt.wait(0.1):
            now = self.clock()
            if now >= next_hb:
                next_hb = now + self.cfg.heartbeat_period_s
                hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                       0, 0, mavlink.MAV_STATE_ACTIVE, 3)
                for s in list(self.addr):
                    self._send(hb, self.addr[s])
            for key, rec in list(self._retry.items()):
                action, params, t_sent, n = rec
                if now - t_sent < self.cfg.command_retry_s:
                    continue
                if n >= self.cfg.command_retries:
                    self._retry.pop(key, None)
                    self.state.alert(now, "warning", f"vehicle {key[0]}", f"{action} not acknowledged")
                    continue
                rec[2], rec[3] = now, n + 1
                self._send_command(key[0], key[1], params, n + 1)
