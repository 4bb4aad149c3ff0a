"""The agent loop: MAVLink link + flight sequence + D²OC mission + status/commands over comms.

``Agent.tick(now_s, msgs)`` is the whole loop body and does no I/O (the connection passes the
received messages in and sends what it returns); ``Agent.run(conn, stop)`` drives it against a
real connection. ``tick`` is ``begin_tick`` (feed, sequence, sense + share of a due D²OC step)
then ``end_tick`` (act, setpoint, status, what to send), so an in-memory harness can let every
agent share before any agent acts; in lockstep (``--lockstep``, ``onboard.lockstep``) ``run``
ticks only at the simulator's end-of-period markers, on vehicle time, and ``end_tick`` first
waits (bounded) for the peers' sets of an exchange step. Paced on vehicle time: one D²OC step
per Δt of the vehicle's clock, setpoints at ``setpoint_rate_hz`` of vehicle time, status at
``status_rate_hz``. Nothing in the loop waits on the network (but that bounded exchange wait):
transports' ``put`` only queues, command/sample handlers only append to bounded queues, the run
folder is written once at exit (every exit path).
"""
from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections import deque
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from comms import (AgentStatusMsg, CommandCode, DecodeLimits, Inbox, Keys, LossyTransport,
                   OperatorCommandMsg, Presence, Transport, encode_status)
from comms.schema import STATUS_NO_READINGS
from runfolder import RunSummary, write_run

from .config import AgentConfig
from .core import D2ocConfig, Estimator
from .errors import AgentConfigError
from .fence import fence_polygons
from .flight import FlightConfig, FlightSequence, Phase, flight_state_of, stream_name
from .framing import Framing
from .link import LinkConfig, VehicleLink
from .lockstep import MarkerGate, answer_message
from .mission import Mission
from .policy import D2ocPolicy
from .sensors import SensorFeed, make_adapter
from .setpoint import SetpointLimits, safe_velocity
from .wire import PeerExchange

__all__ = ["Agent", "Connection", "load_prior", "EXIT_ABORTED"]

log = logging.getLogger(__name__)

EXIT_ABORTED = 3
"""Exit code of a run that ended early but cleanly (flight phase ``aborted``)."""


class Connection(Protocol):
    def recv(self, timeout_s: float) -> list[Any]: ...
    def send(self, msgs: list[Any]) -> None: ...
    def close(self) -> None: ...


def load_prior(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from .errors import AgentConfigError
    try:
        with np.load(path, allow_pickle=False) as z:
            pts, w = np.array(z["points"], float), np.array(z["weights"], float)
    except FileNotFoundError:
        raise AgentConfigError(f"--prior {path}: no such file") from None
    except KeyError as exc:
        raise AgentConfigError(f"--prior {path}: missing array {exc.args[0]!r} (needs points, weights)") from None
    except Exception as exc:
        raise AgentConfigError(f"--prior {path}: unreadable ({exc})") from exc
    if pts.ndim != 2 or pts.shape[1] != 2 or w.shape != (len(pts),) or len(w) == 0:
        raise AgentConfigError(f"--prior {path}: points {pts.shape} and weights {w.shape} do not match")
    if not (np.isfinite(pts).all() and np.isfinite(w).all()):
        raise AgentConfigError(f"--prior {path}: points or weights hold NaN or inf")
    if (w < 0).any() or not w.sum() > 0:
        raise AgentConfigError(f"--prior {path}: weights must be >= 0 with a positive sum "
                               f"(min {w.min():g}, sum {w.sum():g})")
    return pts, w


KERNEL_METHODS = ("d2oc-kernel", "d2oc-ai-kernel")
"""The methods that fly the kernel map (``onboard.estimators.make_estimator`` names them)."""


def _policy(cfg: AgentConfig, estimator: Estimator, method: str, signing=None):
    """The D²OC policy of ``cfg.estimator``: the paper's sample map driven by ``estimator``, or the
    kernel map (``onboard.kernel_policy``, its defaults as in-process ``d2oc-kernel``), with
    ``estimator`` as its MLP-AdaptiveStd when the method is ``d2oc-ai-kernel``. A method of the
    other map is a one-line AgentConfigError (the config and the method must say the same).
    ``signing``: field mode's origin signatures of kernel blocks (``comms.security.blocksign``)."""
    if (cfg.estimator == "kernel") != (method in KERNEL_METHODS):
        raise AgentConfigError(f"method {method!r} does not fly the {cfg.estimator} map (estimator "
                               f"{cfg.estimator!r}: {'d2oc-kernel or d2oc-ai-kernel' if cfg.estimator == 'kernel' else 'd2oc or d2oc-ai'})")
    if cfg.estimator == "kernel":
        from .kernel_policy import KernelD2ocPolicy
        return KernelD2ocPolicy(virtual=estimator if method == "d2oc-ai-kernel" else None, signing=signing)
    return D2ocPolicy(estimator)


class Agent:
    """One drone's agent. Build it, then ``run`` it (or drive ``tick`` in tests)."""

    def __init__(self, cfg: AgentConfig, estimator: Estimator, method: str,
                 transport: Transport | None = None, signing=None):
        """``signing`` (field mode, kernel map): ``comms.security.blocksign.BlockSigning`` for this
        agent, so its kernel blocks go out signed and only verified blocks of other origins count."""
        self.cfg = cfg
        self.method = method
        self.d2oc = D2ocConfig(domain_m=cfg.domain_m, n_agents=cfg.n_agents, dt_s=cfg.dt_s, n_samples=cfg.n_samples,
                               t_op_s=cfg.steps * cfg.dt_s, max_speed_m_s=cfg.max_speed_m_s)
        self.link = VehicleLink(LinkConfig(sysid=cfg.sysid, link_timeout_s=cfg.link_timeout_s))
        self.framing = Framing(cfg.mission_frame, cfg.sysid, cfg.domain_m, self.link)
        self._pos_m = np.full(3, np.nan)  # mission frame x, y; the vehicle's own z (onboard.framing)
        self._vel_m_s = np.zeros(3)
        self._last_pos_wall = -math.inf
        self.sensor = SensorFeed(make_adapter(cfg.sensor, self.link, cfg.dt_s, cfg.sysid), cfg.sensor, cfg.sysid)
        self.flight = FlightSequence(FlightConfig(
            takeoff_alt_m=cfg.takeoff_alt_m, end_action=cfg.end_action, dry_run=cfg.dry_run,
            dt_s=cfg.dt_s, sensor_streams_hz=tuple(self.sensor.adapter.stream_requests().items()),
            require_sensor=cfg.sensor.require, sensor_wait_s=cfg.sensor.require_wait_s,
            pause_timeout_s=cfg.pause_timeout_s, fence_action=cfg.fence_action,
            **fence_polygons(cfg)), self.link)
        self._sensor_warned_t: float | None = None
        self.limits = SetpointLimits(domain_m=cfg.domain_m, margin_m=cfg.geofence_margin_m,
                                     max_speed_m_s=cfg.max_speed_m_s)
        self.keys = Keys(cfg.swarm)
        self.transport = transport
        self._pos_xy: np.ndarray | None = None
        self.exchange = None
        self._subs: list = []
        self._presence = None
        self._cmd_queue: deque[OperatorCommandMsg] = deque(maxlen=32)
        limits = DecodeLimits(extent_m=cfg.domain_m, max_agents=max(64, cfg.n_agents))
        self._cmd_inbox = Inbox(limits, self.keys)
        if transport is not None:
            ex_tr, lost_fn = transport, None
            if cfg.comm_loss > 0 and cfg.lockstep:  # the same loss whatever the arrival order
                lost_fn = _lockstep_loss(cfg)
            elif cfg.comm_loss > 0:  # receive-side loss emulation, as in the in-process harness
                ex_tr = LossyTransport(transport, cfg.comm_loss, np.random.default_rng([cfg.seed, 3, cfg.sysid]))
            self.exchange = PeerExchange(ex_tr, cfg.sysid, self.d2oc, self.keys,
                                         lambda: self._pos_xy, limits, gate_on_arrival=not cfg.lockstep,
                                         lost_fn=lost_fn)
            for target in (cfg.sysid, 0):
                self._subs.append(transport.subscribe(self.keys.cmd(target), self._on_cmd))
            try:
                self._presence = Presence(transport, self.keys)
                self._presence.announce(cfg.sysid, "agent")
            except (AttributeError, NotImplementedError) as exc:
                log.warning("agent %d: no presence token on this transport (%s)", cfg.sysid, exc)
        pts, w = load_prior(cfg.prior_path)
        self.mission = Mission(self.d2oc, cfg.sysid, pts, w, _policy(cfg, estimator, method, signing), cfg.steps,
                               self.exchange)
        self._next_step_t: float | None = None
        self._rate_ref: tuple[float, float] | None = None
        self._rate = 1.0
        self._last_sp_t = -math.inf
        self._last_status_t = -math.inf
        self._last_status_wall = -math.inf
        self._status_seq = 0
        self._last_pos_t = -1.0
        self._clock_restarts = 0
        self.setpoint_counters = {"sent": 0, "fenced": 0, "speed_limited": 0, "non_finite": 0,
                                  "dry_run": 0}
        self.tick_wall_s: deque[float] = deque(maxlen=20000)
        self.operator_log: list[dict] = []
        self.exit_reason = ""
        self.started_wall = time.monotonic()
        self._saved = False
        self._tick: tuple | None = None  # (now, t, FlightOutput, stepping) from begin_tick to end_tick
        self.lockstep_gate: MarkerGate | None = None
        self._lockstep_silent = ""

    # ------------------------------------------------------------------ comms callbacks
    def _on_cmd(self, key: str, payload: bytes) -> None:  # a zenoh thread: keep it short
        msg = self._cmd_inbox.receive(key, payload)
        if isinstance(msg, OperatorCommandMsg) and msg.target_sysid in (0, self.cfg.sysid):
            self._cmd_queue.append(msg)

    def operator(self, code: CommandCode, issuer: str = "local") -> None:
        """Queue an operator command from inside the process (tests, signal handling)."""
        self._cmd_queue.append(OperatorCommandMsg(0, 0, 0.0, code, self.cfg.sysid, issuer))

    # ------------------------------------------------------------------ the loop body
    def tick(self, now_s: float, msgs: list[Any]) -> list[Any]:
        """Feed ``msgs``, advance the sequence and the mission; return the messages to send."""
        self.begin_tick(now_s, msgs)
        return self.end_tick()

    def begin_tick(self, now_s: float, msgs: list[Any]) -> None:
        """First half of a tick: feed ``msgs``, advance the sequence; when a D²OC step is due,
        sense and share (publish at an exchange step). ``end_tick`` must follow."""
        if self._tick is not None:
            raise RuntimeError("Agent.begin_tick twice without end_tick")
        w0 = time.perf_counter()
        link, st = self.link, self.link.state
        for m in msgs:
            link.feed(m, now_s)
            self.flight.feed(m, now_s)
        self.framing.poll(now_s)
        if st.clock_restarts != self._clock_restarts:
            self._vehicle_clock_restarted()
        if st.last_position_s != self._last_pos_wall:  # every new LOCAL_POSITION_NED (a rebooted
            self._last_pos_wall = st.last_position_s   # vehicle's clock restarts: not by its time)
            self._pos_m = self.framing.position(st.pos_m)
            self._vel_m_s = self.framing.velocity(st.vel_m_s, st.pos_m)
        if st.position_time_s > self._last_pos_t:
            self._last_pos_t = st.position_time_s
            if np.all(np.isfinite(self._pos_m)):
                self.sensor.observe_position(st.position_time_s, self._pos_m)
                if st.position_seen:
                    self._pos_xy = self._pos_m[:2].copy()
        while self._cmd_queue:
            c = self._cmd_queue.popleft()
            self.operator_log.append({"t_s": st.vehicle_time_s, "command": c.command.name,
                                      "issuer": c.issuer, "phase": self.flight.phase.value})
            log.info("agent %d: operator %s from %r", self.cfg.sysid, c.command.name, c.issuer)
            self.flight.operator(c.command)
        sensor_ok = self._watch_sensor(st.vehicle_time_s)
        out = self.flight.update(now_s, self.mission.done, sensor_ok=sensor_ok,
                                 arm_block=self.framing.arm_block())
        t = st.vehicle_time_s
        stepping = False
        if out.run_mission and np.all(np.isfinite(self._pos_m)):
            if self._next_step_t is None:
                self._next_step_t = t
            if t >= self._next_step_t - 1e-9 and not self.mission.done:
                self._mission_begin(t)
                stepping = True
                self._next_step_t = max(self._next_step_t + self.cfg.dt_s, t - self.cfg.dt_s)
        else:
            self._next_step_t = None
        self._tick = (now_s, t, out, stepping)
        self.tick_wall_s.append(time.perf_counter() - w0)

    def end_tick(self, exchange_grace_s: float | None = None) -> list[Any]:
        """Second half: act on a step begun (after waiting up to ``exchange_grace_s`` of wall time
        for the peers' sets at an exchange step; None: no wait), setpoint, status; the messages to
        send."""
        if self._tick is None:
            raise RuntimeError("Agent.end_tick without begin_tick")
        w0 = time.perf_counter()
        now_s, t, out, stepping = self._tick
        self._tick = None
        if stepping:
            if exchange_grace_s is not None:
                self.mission.wait_peers(exchange_grace_s)
            self._mission_end()
        if out.stream_setpoints and t - self._last_sp_t >= 1.0 / self.cfg.setpoint_rate_hz - 1e-6:
            cmd = self.mission.last_cmd_m_s if out.phase == Phase.MISSION else np.zeros(2)
            self._send_setpoint(cmd, t)
        self._publish_status(now_s, t, out.phase)
        self.tick_wall_s[-1] += time.perf_counter() - w0
        return self.link.poll(now_s) + self.flight.poll(now_s)

    def _vehicle_clock_restarted(self) -> None:
        """The vehicle rebooted and its clock began again near 0: the marks stamped in its old
        time would hold back setpoints, status, positions for the sensor and D²OC steps until the
        new clock passed them (after a restart late in a flight: long enough for the vehicle to
        refuse OFFBOARD for want of setpoints)."""
        self._clock_restarts = self.link.state.clock_restarts
        self._last_sp_t = self._last_status_t = -math.inf
        self._last_pos_t = -1.0
        self._next_step_t = None
        if self._sensor_warned_t is not None:   # warn again on the new clock if still silent (and
            self._sensor_warned_t = -math.inf   # say "back" only once a reading arrives)
        self.sensor.clock_restarted()

    def _watch_sensor(self, t: float) -> bool:
        """Drain the sensor; the loud no-readings warning (log, STATUSTEXT, status). True = readings
        arrived within the warning time (False before the first one)."""
        try:
            self.sensor.poll(t)
        except Exception:  # a sensor adapter never stalls or kills the flight loop
            self.sensor.counters["poll_errors"] = self.sensor.counters.get("poll_errors", 0) + 1
            if self.sensor.counters["poll_errors"] == 1:
                log.exception("agent %d: sensor %s failed (counted from now on)", self.cfg.sysid, self.cfg.sensor.url)
        silent = self.sensor.silent_s(t)
        warn_s = self.cfg.sensor.no_readings_warn_s
        if silent < warn_s:
            if self._sensor_warned_t is not None and self.sensor.last_arrival_s is not None:
                log.warning("agent %d: gas readings back from %s", self.cfg.sysid, self.cfg.sensor.url)
                self.link.statustext(5, "D2OC: gas readings back")
                self._sensor_warned_t = None
            return self.sensor.last_arrival_s is not None
        if self._sensor_warned_t is None or t - self._sensor_warned_t >= 60.0:
            self._sensor_warned_t = t
            refused = ", ".join(f"{stream_name(k)} ({v})" for k, v in self.flight.refused_streams.items())
            log.warning("agent %d: NO GAS READINGS for %.0f s from %s (%d so far%s): the map gets no "
                        "new data", self.cfg.sysid, silent, self.cfg.sensor.url,
                        self.sensor.counters["readings"], f"; the vehicle refused {refused}" if refused else "")
            self.link.statustext(4, f"D2OC: NO GAS READINGS {silent:.0f} s")
        return False

    def _mission_begin(self, t: float) -> None:
        pos = self._pos_m  # mission frame (x, y), the vehicle's own z
        readings = self.sensor.take(pos)
        self.mission.sense(t, pos, self._vel_m_s, readings)
        self.mission.share()

    def _mission_end(self) -> None:
        pos = self._pos_m
        cmd = self.mission.act()
        if self.cfg.dry_run:
            self.setpoint_counters["dry_run"] += 1
            chk = safe_velocity(cmd, pos, self.flight.alt_target_m, self.limits)
            if self.mission.k % self.d2oc.merge_period_steps == 1:
                log.info("agent %d: dry run step %d: setpoint east %.2f north %.2f up %.2f m/s",
                         self.cfg.sysid, self.mission.k, *chk.vel_m_s)

    def _send_setpoint(self, cmd_xy: np.ndarray, t: float) -> None:
        st = self.link.state
        pos = self._pos_m if np.all(np.isfinite(self._pos_m)) else st.pos_m  # hover before the frame
        chk = safe_velocity(cmd_xy, pos, self.flight.alt_target_m, self.limits)
        sc = self.setpoint_counters
        sc["fenced"] += chk.fenced
        sc["speed_limited"] += chk.speed_limited
        if chk.non_finite:
            sc["non_finite"] += 1
            log.warning("agent %d: non-finite command replaced by zero", self.cfg.sysid)
        vel_local = self.framing.setpoint(chk.vel_m_s, st.pos_m)
        self.link.setpoint(vel_local, t)
        self.flight.fence_watch.observe(t, st.pos_m, st.vel_m_s, vel_local[:2])  # the vehicle's frame
        sc["sent"] += 1
        self._last_sp_t = t

    def _publish_status(self, now_s: float, t: float, phase: Phase) -> None:
        if self.transport is None:
            return
        period = 1.0 / self.cfg.status_rate_hz
        by_vehicle = t - self._last_status_t >= period - 1e-6
        by_wall = not self.link.link_ok(now_s) and now_s - self._last_status_wall >= period
        if not (by_vehicle or by_wall):
            return
        self._last_status_t, self._last_status_wall = t, now_s
        st = self.link.state
        self._status_seq += 1
        loss = self.mission.mlp_loss[-1][1] if self.mission.mlp_loss else math.nan
        pos = self._pos_m if np.all(np.isfinite(self._pos_m)) else np.zeros(3)
        x0, x1, y0, y1 = self.cfg.domain_m
        m = 45.0  # DecodeLimits margin is 50 m: a status from outside still decodes
        px, py = min(max(pos[0], x0 - m), x1 + m), min(max(pos[1], y0 - m), y1 + m)
        drops = self._cmd_inbox.drops.total + (self.exchange.inbox.drops.total if self.exchange else 0)
        msg = AgentStatusMsg(
            sender_sysid=self.cfg.sysid, seq=self._status_seq, sim_time_s=max(0.0, t),
            sender_pos_m=(float(px), float(py)), z_m=float(pos[2] - self.flight.home_up_m),
            vel_m_s=(float(self._vel_m_s[0]), float(self._vel_m_s[1])),
            flight_state=flight_state_of(phase, st.on_ground), mission_step=self.mission.k,
            steps_total=self.cfg.steps, map_size=self.mission.samples.n,
            peers_in_range=self.mission.peers_in_range(), dropped_msgs=drops,
            merges=self.mission.counters["merged_sets"], mlp_loss=loss,
            estimates=(("phase_code", float(list(Phase).index(phase))),
                       ("step_errors", float(self.mission.step_errors))) + self._sensor_estimates(t)
                      + self.framing.status_estimates() + self.flight.fence_estimates())
        try:
            self.transport.put(self.keys.status(self.cfg.sysid), encode_status(msg))
        except Exception as exc:  # comms trouble never stalls or kills the flight loop
            log.warning("agent %d: status publish failed: %s", self.cfg.sysid, exc)

    def _sensor_estimates(self, t: float) -> tuple[tuple[str, float], ...]:
        silent = self.sensor.silent_s(t)
        if silent < self.cfg.sensor.no_readings_warn_s:
            return ()
        return ((STATUS_NO_READINGS, float(min(silent, 1e6))),)

    # ------------------------------------------------------------------ driving a connection
    def run(self, conn: Connection, stop: threading.Event, clock=time.monotonic,
            poll_s: float = 0.02) -> int:
        """Loop until the sequence finishes or ``stop`` is set; save the run folder; exit code.

        ``poll_s``: longest wait for a datagram before a tick anyway (wall timers). In real time on
        the wall clock, ticks are also spaced by at least ``1 / (loop_rate_hz x r)`` of wall time,
        r the vehicle clock's rate over the wall clock (``_vehicle_rate``), so datagrams gather
        into one tick (a test's own ``clock`` is not rate limited)."""
        code = 1
        try:
            if self.cfg.lockstep:
                self._run_lockstep(conn, stop, clock, poll_s)
            else:
                limited = clock is time.monotonic
                conn.send(self.tick(clock(), []))
                last = clock()
                while not stop.is_set():
                    if limited:
                        wait = last + 1.0 / (self.cfg.loop_rate_hz * self._vehicle_rate(last)) - clock()
                        if wait > 0:
                            stop.wait(wait)
                    msgs = conn.recv(poll_s)
                    last = clock()
                    conn.send(self.tick(last, msgs))
                    if self.flight.finished:
                        break
            if self._lockstep_silent:
                code, self.exit_reason = EXIT_ABORTED, f"aborted: {self._lockstep_silent}"
                self._stop_commanding(conn, self.link.state.vehicle_time_s)
            elif self.outcome() is not None:
                code, self.exit_reason = self.outcome()
            else:
                code = 128 + int(getattr(stop, "signum", 0) or signal.SIGTERM)
                self.exit_reason = f"stopped ({getattr(stop, 'reason', 'signal')}) in {self.flight.phase.value}"
                self._stop_commanding(conn, self._link_now(clock))
        except Exception as exc:
            self.exit_reason = f"error: {exc.__class__.__name__}: {exc}"
            log.exception("agent %d: loop failed", self.cfg.sysid)
            try:
                self._stop_commanding(conn, self._link_now(clock))
            except Exception:
                log.exception("agent %d: could not send hold on the way out", self.cfg.sysid)
            code = 1
        finally:
            self.save(code)
        return code

    def _vehicle_rate(self, wall_s: float) -> float:
        """The vehicle clock's rate over the wall clock, over the last second or more (1 until
        known; clamped to 1..100)."""
        vt = self.link.state.vehicle_time_s
        ref = self._rate_ref
        if ref is None or vt < ref[1]:
            self._rate_ref = (wall_s, vt)
            return self._rate
        if wall_s - ref[0] >= 1.0:
            self._rate = min(max((vt - ref[1]) / (wall_s - ref[0]), 1.0), 100.0)
            self._rate_ref = (wall_s, vt)
        return self._rate

    def outcome(self) -> tuple[int, str] | None:
        """(exit code, reason) once the flight sequence has finished; None while it runs."""
        phase, reason = self.flight.phase, self.flight.reason
        if phase == Phase.DONE:
            return 0, f"done: {reason}"
        if phase == Phase.FAILED:
            return 1, f"failed: {reason}"
        if phase == Phase.ABORTED:
            return EXIT_ABORTED, f"aborted: {reason}"
        return None

    def _run_lockstep(self, conn: Connection, stop: threading.Event, clock, poll_s: float) -> None:
        """The lockstep loop (``onboard.lockstep``): tick at each new end-of-period marker on its
        vehicle time, send, answer; answer a repeated marker again; the wall-clock watchdog ends
        the run when no marker comes for ``lockstep_watchdog_s``."""
        cfg = self.cfg
        gate = self.lockstep_gate = MarkerGate(cfg.sysid, cfg.lockstep_period_ms)
        last_marker_wall = clock()
        log.info("agent %d: lockstep: waiting for the simulator's end-of-period markers (%d ms)",
                 cfg.sysid, cfg.lockstep_period_ms)
        while not stop.is_set():
            ticks, repeats = gate.push(conn.recv(poll_s))
            if ticks or repeats:
                last_marker_wall = clock()
            if repeats:  # the attaching marker and re-sent ones: answered again, no tick
                conn.send([answer_message(ms) for ms in repeats])
            for tk in ticks:
                self.begin_tick(tk.t_s, tk.msgs)
                conn.send(self.end_tick(cfg.exchange_grace_s) + [answer_message(tk.ms)])
                if self.flight.finished:
                    return
            silent = clock() - last_marker_wall
            if silent >= cfg.lockstep_watchdog_s:
                t = self.link.state.vehicle_time_s
                self._lockstep_silent = (f"lockstep: no end-of-period marker from the simulator for {silent:.0f} s "
                                         f"of wall time (vehicle time {t:.1f} s, phase {self.flight.phase.value}): "
                                         "is sim_vehicle running with --lockstep, and still alive?")
                log.error("agent %d: %s; ending the run", cfg.sysid, self._lockstep_silent)
                return

    def _link_now(self, clock) -> float:
        """The link's clock: vehicle time in lockstep, the wall clock otherwise."""
        return self.link.state.vehicle_time_s if self.cfg.lockstep else clock()

    def _stop_commanding(self, conn: Connection, now_s: float) -> None:
        """Leaving mid-flight: no more setpoints; ask the vehicle to hold where it is."""
        st = self.link.state
        if self.flight.phase in (Phase.PRESTREAM, Phase.ENTER_OFFBOARD, Phase.MISSION) and st.stack:
            self.link.command(176, st.stack.do_set_mode_params(st.stack.hold_mode), now_s)
            self.link.statustext(4, "D2OC agent exiting: hold")
            conn.send(self.link.poll(now_s))

    # ------------------------------------------------------------------ records
    def summary(self, code: int) -> RunSummary:
        m, st = self.mission, self.link.state
        steps_ms = np.array(m.step_wall_s) * 1e3
        ticks_ms = np.array(self.tick_wall_s) * 1e3

        def stats(a):
            if len(a) == 0:
                return None
            return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
                    "max": float(a.max()), "n": int(len(a))}
        cfg = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self.cfg).items()}
        return RunSummary(**{
            "harness": "onboard", "sysid": self.cfg.sysid, "method": self.method,
            "seed": self.cfg.seed, "parameters": {"agent": cfg, "d2oc": asdict(self.d2oc)},
            "flight_stack": st.stack.name if st.stack else None,
            "exit": {"code": code, "reason": self.exit_reason, "phase": self.flight.phase.value},
            "steps_done": m.k, "steps_total": self.cfg.steps,
            "transitions": [asdict(t) for t in self.flight.transitions],
            "operator_commands": self.operator_log,
            "merges": m.merges,
            "trajectory_times_s": m.times_s,
            "counters": {"mission": dict(m.counters), "policy": m.policy.counters(),
                         "setpoints": dict(self.setpoint_counters),
                         **self._lockstep_counters(),
                         "link": dict(self.link.counters),
                         "peer_gated_out": self.exchange.gate.gated_out if self.exchange else 0,
                         "peer_drops": self.exchange.inbox.drops.as_dict() if self.exchange else {},
                         "command_drops": self._cmd_inbox.drops.as_dict(),
                         "fence": {"verified": self.flight.fence_verified,
                                   "events": list(self.flight.fence_watch.events)}},
            "extras": {"mission_frame": self.framing.summary()},
            "sensor": dict(self.sensor.summary(), refused_streams={str(k): v for k, v in
                                                                   self.flight.refused_streams.items()}),
            "timings": {"step_ms": stats(steps_ms), "tick_ms": stats(ticks_ms),
                        "wall_s": time.monotonic() - self.started_wall,
                        "vehicle_time_s": st.vehicle_time_s},
            "mlp_loss": m.mlp_loss,
            "w2_map_final": None,
            "note": "the agent never sees the ground truth; W2 is computed by the ground station",
        })

    def _lockstep_counters(self) -> dict:
        if not self.cfg.lockstep:
            return {}
        gate, ex = self.lockstep_gate, self.exchange
        return {"lockstep": dict(gate.counters if gate else {}),
                "exchange_waits": dict(ex.waits, lost=ex.lost) if ex else {}}

    def save(self, code: int) -> Path | None:
        """Write the run folder (idempotent: once per process)."""
        if self.cfg.out_dir is None or self._saved:
            return None
        self._saved = True
        pts, w = self.mission.map()
        traj = np.array(self.mission.trajectory, float).reshape(-1, 2)
        try:
            path = write_run(self.cfg.out_dir, self.summary(code), {self.cfg.sysid: (pts, w)},
                             {self.cfg.sysid: traj})
            log.info("agent %d: run folder saved to %s", self.cfg.sysid, path)
            return path
        except Exception:
            log.exception("agent %d: could not write the run folder %s", self.cfg.sysid, self.cfg.out_dir)
            return None

    def close(self) -> None:
        self.sensor.close()
        for s in self._subs:
            try:
                s.close()
            except Exception:
                pass
        if self.exchange is not None:
            self.exchange.close()
        if self._presence is not None:
            self._presence.close()


def _lockstep_loss(cfg: AgentConfig):
    """Emulated loss in lockstep: drawn per (receiver, sender, vehicle time), so the same sets are
    lost whatever order they arrive in (the real-time agent draws in arrival order)."""
    p, seed, own = cfg.comm_loss, cfg.seed, cfg.sysid

    def lost(sender: int, t_s: float) -> bool:
        return bool(np.random.default_rng([seed, 3, own, int(sender), int(round(t_s * 1000))]).random() < p)
    return lost
