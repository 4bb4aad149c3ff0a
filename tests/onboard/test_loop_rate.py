"""The real-time loop ticks per burst, not per datagram (``AgentConfig.loop_rate_hz``): against a
link that always has a datagram waiting, the agent ticks at most ``loop_rate_hz`` times per
second of a 1x vehicle clock, and every datagram still reaches a tick. An upper bound only: a
loaded machine can only tick less. (Before the limit this loop ticked once per datagram: many
thousands of ticks in the same half second.)"""
from __future__ import annotations

import threading
from pathlib import Path

import pytest

from comms.dialect import load_mavlink
from comms.mavlink import MavDecoder
from onboard.agent import Agent
from onboard.config import AgentConfig
from onboard.core import EmpiricalEstimator
from onboard.errors import AgentConfigError

mavlink = load_mavlink()
PRIOR = Path(__file__).resolve().parents[2] / "sim_vehicle" / "world" / "data" / "landfill_prior.npz"
_ENC = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


class Flood:
    """A link with a vehicle HEARTBEAT waiting at every read."""

    def __init__(self):
        self.delivered = 0

    def recv(self, timeout_s: float) -> list:
        self.delivered += 1
        return MavDecoder(mavlink).decode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(_ENC))

    def send(self, msgs: list) -> None:
        pass

    def close(self) -> None:
        pass


@pytest.mark.parametrize("rate_hz", [50.0, 200.0])
def test_ticks_at_most_loop_rate_per_vehicle_second_and_loses_no_datagram(rate_hz):
    cfg = AgentConfig(sysid=1, connect_url="udpin://127.0.0.1:1", prior_path=PRIOR, n_agents=1,
                      loop_rate_hz=rate_hz, estimator="samples")
    agent = Agent(cfg, EmpiricalEstimator(), "d2oc", None)
    link, stop = Flood(), threading.Event()
    seen = []
    tick = agent.tick
    agent.tick = lambda now, msgs: (seen.append(len(msgs)), tick(now, msgs))[1]
    threading.Timer(0.5, stop.set).start()
    agent.run(link, stop)
    ticks = len(seen) - 1                      # the first tick is the loop's start, with no datagram
    assert 1 <= ticks <= 0.5 * rate_hz * 1.5 + 2, ticks
    assert sum(seen) == link.delivered         # every datagram read went into a tick


def test_loop_rate_is_validated():
    for bad in (5.0, 5000.0, float("nan")):
        with pytest.raises(AgentConfigError, match="loop-rate-hz"):
            AgentConfig(sysid=1, connect_url="udpin://127.0.0.1:1", prior_path=PRIOR, loop_rate_hz=bad)
