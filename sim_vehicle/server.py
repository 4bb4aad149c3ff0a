"""The multi-vehicle server: one process, N vehicles, two UDP links each, the sim clock.

Tasks (supervised in one asyncio loop): the clock task steps the SimCore at its fixed physics
rate, paced to ``speedup`` x wall time; one task per vehicle drains that vehicle's bounded inbox
of decoded messages; each link is a datagram endpoint whose receive callback decodes and enqueues
(never blocking; a full inbox drops the oldest message, counted and logged) and whose sends are
non-blocking ``sendto`` calls (dropped and counted when the socket buffer is full). The control
loop never waits on the network. Test hooks (``drop_link``, ``force_mode``, ``force_failsafe``,
``set_prearm_failure``) act on the running simulation; ``control.py`` exposes them over UDP.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from comms.mavlink import MavDecoder
from comms.security.link import LinkSigning

from .config import PortConfig, VehicleConfig, check_speedup
from .control import start_control_channel
from .endpoint import VehicleEndpoint, mavlink
from .errors import ConfigError
from .lockstep import LockstepConfig
from .lockstep_task import LockstepTask
from .modes import FlightMode
from .simcore import SimConfig, SimCore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServerConfig:
    """Root configuration of one simulator process."""

    sim: SimConfig
    """World and physics settings."""
    vehicles: tuple[VehicleConfig, ...]
    """One entry per vehicle (index i has sysid i + 1)."""
    ports: PortConfig = PortConfig()
    """UDP ports and host."""
    speedup: float = 1.0
    """Sim time runs this many times faster than wall time."""
    duration_s: float = 0.0
    """Stop after this much sim time (0 = run until stopped)."""
    stats_period_s: float = 10.0
    """Wall seconds between sim/wall ratio log lines."""
    inbox_size: int = 512
    """Bounded inbox per vehicle (messages); the oldest is dropped when full."""
    max_send_buffer_bytes: int = 1 << 20
    """Per-link socket backlog above which outgoing messages are dropped."""
    control_port: int = 0
    """UDP port of the JSON control channel on ``ports.host`` (0 = off)."""
    signing_key: bytes | None = field(default=None, repr=False)
    """32-byte MAVLink 2 signing key: every vehicle signs what it sends and drops unsigned frames
    except HEARTBEAT / RADIO_STATUS (comms.security; None = signing off, SETUP_SIGNING may set one)."""
    max_datagram_bytes: int = 1400
    """Messages of one tick are packed into datagrams up to this size (PX4 batches likewise)."""
    min_sleep_s: float = 0.002
    """Shortest sleep of the clock task (wall s); ticks that fall due meanwhile run in one batch."""
    lockstep: LockstepConfig | None = None
    """Lockstep clock settings (docs/SIM_VEHICLE.md, "Lockstep"); None = the real-time clock."""

    def __post_init__(self) -> None:
        check_speedup(self.speedup)
        if self.lockstep is not None:
            if not isinstance(self.lockstep, LockstepConfig):
                raise ConfigError(f"lockstep must be a LockstepConfig or None, got {self.lockstep!r}")
            self.lockstep.period_ticks(1.0 / self.sim.physics_rate_hz)


class Link(asyncio.DatagramProtocol):
    """One MAVLink UDP link of one vehicle (PX4 style: fixed remote port until a peer talks)."""

    def __init__(self, server: "SimServer", index: int, name: str, listen: tuple[str, int],
                 remote: tuple[str, int]):
        self.server = server
        self.index = index
        self.name = name
        self.listen = listen
        self.remote = remote
        self.peer_locked = False
        self.transport: asyncio.DatagramTransport | None = None
        self.tx = mavlink.MAVLink(None, srcSystem=server.cfg.vehicles[index].sysid, srcComponent=1)
        server.signing[index].attach(self.tx, link_id=0 if name == "api" else 1)
        self.decoder = MavDecoder(mavlink)
        self.down_until_s = -math.inf
        self.sent = 0
        self.dropped_tx = 0
        self.dropped_rx_outage = 0
        self._pending: list[bytes] = []
        self._pending_len = 0

    def connection_made(self, transport) -> None:
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            try:  # absorb bursts (a GCS parameter download, a packet storm) without kernel drops
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            except OSError:
                pass

    def is_down(self) -> bool:
        return self.server.core.now_s < self.down_until_s

    def datagram_received(self, data: bytes, addr) -> None:
        if self.is_down():
            self.dropped_rx_outage += 1
            return
        signing = self.server.signing[self.index]
        data = signing.gate(data)  # unchanged when signing is off
        if not data:
            return
        msgs = self.decoder.decode(data)
        if not msgs:
            return
        if signing.sender_verified(data):
            # signed mode: only a partner whose datagram held a verified signed frame may
            # become the remote address (unsigned mode: every accepted datagram qualifies)
            self.learn_remote(addr)
        self.server.enqueue(self.index, self.name, msgs)

    def learn_remote(self, addr) -> None:
        """PX4 SITL: the first partner that sends a valid message to the link becomes its remote
        address (called after the signing gate and the decoder accepted the datagram)."""
        if self.peer_locked:
            return
        self.peer_locked = True
        if tuple(addr[:2]) != self.remote:
            log.info("vehicle %d %s link: remote is now %s:%d", self.index, self.name, *addr[:2])
            self.remote = (addr[0], addr[1])

    def error_received(self, exc) -> None:  # ICMP port unreachable etc.: expected on loopback
        log.debug("vehicle %d %s link: %s", self.index, self.name, exc)

    def send(self, msg) -> None:
        if self.transport is None or self.is_down():
            self.dropped_tx += 1
            return
        if self.transport.get_write_buffer_size() > self.server.cfg.max_send_buffer_bytes:
            self.dropped_tx += 1
            if self.dropped_tx % 1000 == 1:
                log.warning("vehicle %d %s link: send buffer full, dropped %d", self.index,
                            self.name, self.dropped_tx)
            return
        buf = msg.pack(self.tx)
        if self._pending_len + len(buf) > self.server.cfg.max_datagram_bytes:
            self.flush()
        self._pending.append(buf)
        self._pending_len += len(buf)
        self.sent += 1

    def flush(self) -> None:
        """Send what this tick produced, several messages per datagram (as PX4 does)."""
        if self._pending:
            data = b"".join(self._pending) if len(self._pending) > 1 else self._pending[0]
            self._pending.clear()
            self._pending_len = 0
            if self.transport is not None:
                self.transport.sendto(data, self.remote)


class TcpLink:
    """ArduPilot-style TCP link (one client at a time; a second client is refused)."""

    def __init__(self, server: "SimServer", index: int, port: int):
        self.server = server
        self.index = index
        self.name = "tcp"
        self.port = port
        self.tx = mavlink.MAVLink(None, srcSystem=server.cfg.vehicles[index].sysid, srcComponent=1)
        self.decoder = MavDecoder(mavlink, stream=True)
        self.writer: asyncio.StreamWriter | None = None
        self.tcp_server: asyncio.AbstractServer | None = None
        self.down_until_s = -math.inf
        self.sent = 0
        self.dropped_tx = 0
        self.transport = None

    def is_down(self) -> bool:
        return self.server.core.now_s < self.down_until_s

    async def handle_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.writer is not None:
            log.warning("vehicle %d tcp link: refusing a second client", self.index)
            writer.close()
            return
        self.writer = writer
        log.info("vehicle %d tcp link: client %s", self.index, writer.get_extra_info("peername"))
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                if self.is_down():
                    continue
                good = self.decoder.decode(data)
                if good:
                    self.server.enqueue(self.index, "tcp", good)
        except (ConnectionError, asyncio.IncompleteReadError) as exc:
            log.warning("vehicle %d tcp link: %s", self.index, exc)
        finally:
            self.writer = None
            self.decoder.reset()  # the next client starts a new stream
            writer.close()

    def send(self, msg) -> None:
        w = self.writer
        if w is None or self.is_down() or w.is_closing():
            self.dropped_tx += 1
            return
        if w.transport.get_write_buffer_size() > self.server.cfg.max_send_buffer_bytes:
            self.dropped_tx += 1
            return
        w.write(msg.pack(self.tx))
        self.sent += 1

    def flush(self) -> None:
        pass


class SimServer:
    """N simulated vehicles on real UDP links, paced on the wall clock x speedup."""

    def __init__(self, cfg: ServerConfig, field):
        self.cfg = cfg
        self.core = SimCore(cfg.sim, field, list(cfg.vehicles))
        # one signing state per vehicle (its verifier's counters are the per-vehicle rejection log)
        self.signing = [LinkSigning(cfg.signing_key, f"vehicle{v.sysid}", own_sysid=v.sysid,
                                    may_rekey=lambda i=i: not self.core.vehicles[i].armed)
                        for i, v in enumerate(cfg.vehicles)]
        if cfg.signing_key is not None and cfg.ports.tcp_base and cfg.sim.autopilot == "ardupilot":
            raise ConfigError("MAVLink signing is not supported on the ArduPilot TCP link: use --tcp-base 0")
        self.links: list[dict[str, Link]] = []
        self.inboxes: list[deque] = [deque(maxlen=cfg.inbox_size) for _ in cfg.vehicles]
        self.inbox_events: list[asyncio.Event] = []
        self.inbox_dropped = [0] * len(cfg.vehicles)
        self._tasks: list[asyncio.Task] = []
        self._stop = None  # asyncio.Event, made in start()
        self.started_wall = 0.0
        self.started_cpu = 0.0
        self.ratio_log: list[tuple[float, float]] = []
        self._control = None
        self.lockstep = LockstepTask(self, cfg.lockstep) if cfg.lockstep is not None else None
        """The lockstep clock driver (None in real-time mode)."""

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        p = self.cfg.ports
        for i, _ in enumerate(self.cfg.vehicles):
            pair = {}
            for name, listen_port, remote_port in (("api", p.api_in(i), p.api_out(i)),
                                                   ("gcs", p.gcs_in(i), p.gcs_out)):
                link = Link(self, i, name, (p.host, listen_port), (p.host, remote_port))
                try:
                    await loop.create_datagram_endpoint(lambda l=link: l, local_addr=(p.host, listen_port))
                except OSError as exc:
                    await self.close()
                    raise ConfigError(f"vehicle {i} {name} link: cannot bind {p.host}:{listen_port} ({exc.strerror})") from exc
                pair[name] = link
            if p.tcp_base and self.cfg.sim.autopilot == "ardupilot":
                tcp = TcpLink(self, i, p.tcp(i))
                try:
                    tcp.tcp_server = await asyncio.start_server(tcp.handle_client, p.host, tcp.port)
                except OSError as exc:
                    await self.close()
                    raise ConfigError(f"vehicle {i} tcp link: cannot listen on {p.host}:{tcp.port} ({exc.strerror})") from exc
                pair["tcp"] = tcp
            self.links.append(pair)
            self.inbox_events.append(asyncio.Event())
        if self.cfg.control_port:
            self._control = await start_control_channel(self, p.host, self.cfg.control_port)
        self.started_wall = time.monotonic()
        self.started_cpu = time.process_time()
        if self.lockstep is None:
            self._tasks = [asyncio.create_task(self._clock(), name="sim-clock")]
            self._tasks += [asyncio.create_task(self._vehicle_task(i), name=f"vehicle-{i}")
                            for i in range(len(self.cfg.vehicles))]
        else:  # the lockstep task handles the inboxes itself, at the period ends
            self._tasks = [asyncio.create_task(self.lockstep.run(), name="sim-lockstep-clock")]
        self._tasks.append(asyncio.create_task(self._stats_task(), name="sim-stats"))
        for t in self._tasks:
            t.add_done_callback(self._task_done)
        ls = self.cfg.lockstep
        clock = (f"lockstep period {ls.period_s:g} s, grace {ls.grace_s:g} s" if ls is not None
                 else f"speedup {self.cfg.speedup:.1f}x")
        log.info("sim_vehicle: %d %s vehicles, %s, physics %.0f Hz, API %s:%d+ / %d+, GCS %d / %d+",
                 len(self.cfg.vehicles), self.cfg.sim.autopilot, clock,
                 self.cfg.sim.physics_rate_hz, p.host, p.api_out_base, p.api_in_base, p.gcs_out, p.gcs_in_base)

    def _task_done(self, task: asyncio.Task) -> None:
        if task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            log.error("task %s failed", task.get_name(), exc_info=exc)
            if self._stop is not None:
                self._stop.set()

    async def wait(self) -> None:
        await self._stop.wait()

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        self._tasks = []
        for pair in self.links:
            for link in pair.values():
                if link.transport is not None:
                    link.transport.close()
                if isinstance(link, TcpLink):
                    if link.writer is not None:
                        link.writer.close()
                    if link.tcp_server is not None:
                        link.tcp_server.close()
        if self._control is not None:
            self._control.close()
            self._control = None

    async def run(self) -> None:
        await self.start()
        try:
            await self.wait()
        finally:
            await self.close()

    # ------------------------------------------------------------------ tasks
    def enqueue(self, index: int, link: str, msgs: list) -> None:
        box = self.inboxes[index]
        own = self.cfg.vehicles[index].sysid
        ls = self.lockstep
        for m in msgs:
            if m.get_srcSystem() == own and m.get_srcComponent() == 1:
                continue  # our own echo
            if ls is not None:
                ls.on_message(index, link, m)
            if len(box) == box.maxlen:
                self.inbox_dropped[index] += 1
                if self.inbox_dropped[index] % 100 == 1:
                    log.warning("vehicle %d: inbox full, dropped %d messages so far", index,
                                self.inbox_dropped[index])
            box.append((link, m))
        self.inbox_events[index].set()
        if ls is not None:
            ls.kick()

    async def _vehicle_task(self, index: int) -> None:
        box, ev = self.inboxes[index], self.inbox_events[index]
        vehicle = self.core.vehicles[index]
        while True:
            await ev.wait()
            ev.clear()
            n = 0
            while box:
                link, msg = box.popleft()
                try:
                    vehicle.handle(msg, link, self.core.now_s)
                except Exception:  # a bug on one message must not kill the vehicle
                    log.exception("vehicle %d: error handling %s", index, msg.get_type())
                n += 1
                if n % 64 == 0:
                    self._flush_vehicle(index)
                    await asyncio.sleep(0)
            self._flush_vehicle(index)

    def _flush_vehicle(self, index: int) -> None:
        pair = self.links[index]
        outs = self.core.vehicles[index].take()
        if not outs:
            return
        for out in outs:
            if out.link is None:
                for link in pair.values():
                    link.send(out.msg)
            else:
                pair[out.link].send(out.msg)
        for link in pair.values():
            link.flush()

    def _flush_all(self) -> None:
        for i in range(len(self.core.vehicles)):
            self._flush_vehicle(i)

    async def _clock(self) -> None:
        core, speedup = self.core, self.cfg.speedup
        dt = core.dt_s
        wall0, sim0 = time.monotonic(), core.now_s
        # at most 0.1 s of SIM time per batch between reads of the links: a longer batch makes
        # fresh setpoints look stale to the vehicle (COM_OF_LOSS_T is 1 s of sim time) and lets
        # it fly on old commands; when the machine cannot keep up the sim runs slower instead
        max_batch = max(1, int(round(0.1 / dt)))
        while True:
            target = sim0 + (time.monotonic() - wall0) * speedup
            n = 0
            end_s = self.cfg.duration_s or math.inf
            while core.now_s + dt <= target + 1e-12 and n < max_batch and core.now_s < end_s - 1e-9:
                core.step()
                self._flush_all()
                n += 1
            if core.now_s >= end_s - 1e-9:
                log.info("sim_vehicle: reached %.1f s of sim time", core.now_s)
                self.stop()
                return
            if target - core.now_s > 1.0 * speedup:  # more than 1 s of wall behind: hold the rate
                log.warning("sim_vehicle: falling behind (%.2f s sim), re-anchoring the clock",
                            target - core.now_s)
                wall0, sim0 = time.monotonic(), core.now_s
            # wake at most every min_sleep_s of wall time (ticks due meanwhile run as one batch):
            # fewer wake-ups at high speedup, at most min_sleep_s x speedup of extra latency
            next_wall = wall0 + (core.now_s + dt - sim0) / speedup
            now = time.monotonic()
            delay = next_wall - now
            if delay > 0:
                delay = max(delay, self.cfg.min_sleep_s)
            await asyncio.sleep(max(0.0, delay))

    async def _stats_task(self) -> None:
        last_wall, last_sim = time.monotonic(), self.core.now_s
        while True:
            await asyncio.sleep(self.cfg.stats_period_s)
            wall, sim = time.monotonic(), self.core.now_s
            ratio = (sim - last_sim) / max(1e-9, wall - last_wall)
            self.ratio_log.append((sim, ratio))
            if self.lockstep is None:
                log.info("sim_vehicle: sim %.1f s, sim/wall %.2fx over the last %.1f s (target %.1fx)",
                         sim, ratio, wall - last_wall, self.cfg.speedup)
            else:
                ls = self.lockstep.status()
                log.info("sim_vehicle: sim %.1f s, sim/wall %.2fx over the last %.1f s (lockstep: "
                         "attached %s, detaches %d, waits %d)", sim, ratio, wall - last_wall,
                         ls["attached"], ls["detaches"], ls["waits"])
            last_wall, last_sim = wall, sim

    # ------------------------------------------------------------------ test hooks
    def _vehicle(self, sysid: int) -> VehicleEndpoint:
        for v in self.core.vehicles:
            if v.sysid == sysid:
                return v
        raise ValueError(f"no vehicle with sysid {sysid}")

    def drop_link(self, sysid: int, link: str, duration_s: float) -> None:
        """Drop every packet in both directions on ``link`` ('api', 'gcs' or 'all') of vehicle
        ``sysid`` for ``duration_s`` of sim time."""
        if link not in ("api", "gcs", "tcp", "all"):
            raise ValueError(f"link must be api, gcs, tcp or all, got {link!r}")
        if not (duration_s >= 0 and math.isfinite(duration_s)):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
        idx = self.core.vehicles.index(self._vehicle(sysid))
        names = tuple(self.links[idx]) if link == "all" else (link,)
        for name in names:
            if name in self.links[idx]:
                self.links[idx][name].down_until_s = self.core.now_s + duration_s
        log.warning("test hook: vehicle %d %s link down for %.1f s sim", sysid, link, duration_s)

    def force_mode(self, sysid: int, mode: str) -> None:
        """Force a flight mode (FlightMode name, e.g. 'HOLD', 'LAND', 'RTL') as a failsafe would."""
        try:
            fm = FlightMode[mode.upper()]
        except KeyError:
            raise ValueError(f"unknown mode {mode!r}; one of {[m.name for m in FlightMode]}") from None
        v = self._vehicle(sysid)
        v.force_mode(fm)
        self._flush_vehicle(self.core.vehicles.index(v))

    def force_failsafe(self, sysid: int, kind: str) -> None:
        """Trigger a failsafe: 'offboard_loss', 'battery_low', 'battery_critical', 'battery_emergency'."""
        v = self._vehicle(sysid)
        if kind == "offboard_loss":
            v.setpoint_time_s = -math.inf
        elif kind.startswith("battery_"):
            names = {"battery_low": "low", "battery_critical": "crit", "battery_emergency": "emerg"}
            if kind not in names:
                raise ValueError(f"unknown failsafe {kind!r}")
            frac = {"low": 0.14, "crit": 0.065, "emerg": 0.045}[names[kind]]  # remaining fraction
            v.battery.used_mah = max(v.battery.used_mah, (1.0 - frac) * v.battery.capacity_mah)
        else:
            raise ValueError(f"unknown failsafe {kind!r}")

    def set_prearm_failure(self, sysid: int, reason: str | None) -> None:
        """Make pre-arm checks fail with ``reason`` (None clears it)."""
        self._vehicle(sysid).prearm_fail_reason = reason or None

    def status(self) -> dict[str, Any]:
        """A JSON-friendly snapshot: sim time, ratio, per-vehicle state and counters."""
        vs = []
        for i, v in enumerate(self.core.vehicles):
            lk = self.links[i] if i < len(self.links) else {}
            vs.append({
                "sysid": v.sysid, "mode": v.mode.name, "mode_since_s": v.mode_since_s,
                "custom_mode": v.custom_mode(), "armed": v.armed, "landed": v.landed,
                "pos_m": [round(float(x), 3) for x in v.truth_pos],
                "battery": round(v.battery.remaining, 4), "counters": dict(v.counters),
                "inbox_dropped": self.inbox_dropped[i],
                "links": {n: {"sent": l.sent, "dropped_tx": l.dropped_tx,
                              "rx_datagrams": l.decoder.stats.datagrams,
                              "rx_messages": l.decoder.stats.messages,
                              "bad_data": l.decoder.stats.bad_data,
                              "truncated": l.decoder.stats.truncated,
                              "decoder_errors": l.decoder.stats.errors,
                              "down": l.is_down()} for n, l in lk.items()},
            })
        wall = time.monotonic() - self.started_wall if self.started_wall else 0.0
        cpu = time.process_time() - self.started_cpu if self.started_wall else 0.0
        return {"sim_time_s": self.core.now_s, "wall_s": wall, "cpu_s": cpu,
                "ratio": self.core.now_s / wall if wall > 0 else 0.0, "vehicles": vs,
                "lockstep": self.lockstep.status() if self.lockstep is not None else {"on": False}}
