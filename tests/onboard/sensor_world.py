"""Drive ``Agent.run`` (exit code, run folder) against the in-memory simulator of memsim.MemWorld.

``MemConnection.recv`` advances the SimCore by one tick and hands the agent what its vehicle
sent; ``send`` packs and parses what the agent sends into the vehicle. The agent's clock is the
core's virtual time. ``refuse_stream`` makes the vehicle answer SET_MESSAGE_INTERVAL for one
message id with a refusal (real ArduPilot and GAS_FOOTPRINT); ``drop_in`` loses vehicle->agent
message types (e.g. LOCAL_POSITION_NED before an EKF origin).
"""
from __future__ import annotations

import threading

from comms.dialect import load_mavlink

mavlink = load_mavlink()


class MemConnection:
    def __init__(self, world, i: int = 0, max_s: float = 300.0, hook=None):
        self.w, self.i = world, i
        self.stop = threading.Event()
        self.end_s = world.core.now_s + max_s
        self.hook = hook
        self.drop_in: set[str] = set()
        self.rewrite: dict = {}
        """vehicle->agent message type -> function editing the parsed message in place."""
        self.received: list = []

    def recv(self, timeout_s: float) -> list:
        w, core = self.w, self.w.core
        core.step()
        for j, out in core.take_outgoing():
            if j == self.i and out.link in (None, "api"):
                for m in w._wire(out.msg, w._venc[j]):
                    if m.get_type() not in self.drop_in:
                        if m.get_type() in self.rewrite:
                            self.rewrite[m.get_type()](m)
                        w.inbox[j].append(m)
        if self.hook is not None:
            self.hook(self)
        if core.now_s >= self.end_s:
            self.stop.set()
        msgs, w.inbox[self.i] = w.inbox[self.i], []
        self.received.extend(m for m in msgs if m.get_type() == "COMMAND_ACK")
        return msgs

    def send(self, msgs: list) -> None:
        w, now = self.w, self.w.core.now_s
        for m in msgs:
            w.sent_by_agent[self.i].append((now, m))
            for parsed in w._wire(m, w._aenc[self.i]):
                w.core.vehicles[self.i].handle(parsed, "api", now)

    def close(self) -> None:
        pass


def run_agent(world, i: int = 0, max_s: float = 300.0, hook=None, drop_in=(),
              rewrite=None) -> tuple[int, MemConnection]:
    conn = MemConnection(world, i, max_s, hook)
    conn.drop_in |= set(drop_in)
    conn.rewrite.update(rewrite or {})
    code = world.agents[i].run(conn, conn.stop, clock=lambda: world.core.now_s)
    return code, conn


def refuse_stream(world, i: int, msg_id: int, result: int = 3) -> None:
    """The vehicle answers SET_MESSAGE_INTERVAL(msg_id) with ``result``; for GAS_FOOTPRINT it has
    no payload at all (as a real ArduCopter), so no frame is ever streamed."""
    v = world.core.vehicles[i]
    if msg_id == 44100:
        v.sensor_fn = None
        world.core.take_outgoing()  # nothing sent yet: drop the frame the core built at start-up
    orig = v.handle

    def handle(msg, link, now_s):
        if msg.get_type() == "COMMAND_LONG" and msg.command == 511 and int(msg.param1) == msg_id:
            # in order with the vehicle's other answers
            v.send(v.enc.command_ack_encode(511, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), link)
            return
        orig(msg, link, now_s)
    v.handle = handle


def stream_requests(world, i: int, msg_id: int) -> list[float]:
    """Times the agent sent SET_MESSAGE_INTERVAL for ``msg_id``."""
    return [t for t, m in world.sent_by_agent[i] if m.get_type() == "COMMAND_LONG"
            and m.command == 511 and int(m.param1) == msg_id]
