"""Process bodies for the multi-process Zenoh tests (started with the spawn method)."""

from __future__ import annotations

import time


def agent_peer(sysid: int, seed_port: int, listen_port: int, swarm: str, publish_s: float,
               linger_s: float, out_q) -> None:
    """An agent-like peer: announce presence, publish sample sets + status, record valid peers' sets.

    Reports {"sysid", "heard": {sender: count}, "drops", "last_seq"} on ``out_q`` after
    ``publish_s``, then keeps its session (and its cached latest payloads) for ``linger_s``.
    """
    from comms.inbox import Inbox
    from comms.keys import Keys
    from comms.presence import Presence
    from comms.schema import AgentStatusMsg, DecodeLimits, SampleSetMsg, encode
    from comms.session import ZenohConfig, ZenohTransport
    from comms_helpers import make_sample_set

    keys = Keys(swarm)
    cfg = ZenohConfig(swarm=swarm, listen_endpoints=(f"tcp/127.0.0.1:{listen_port}",),
                      connect_endpoints=(f"tcp/127.0.0.1:{seed_port}",))
    tr = ZenohTransport(cfg, name=f"agent{sysid}")
    inbox = Inbox(DecodeLimits(), keys)
    heard: dict[int, int] = {}

    def on_samples(key: str, payload: bytes) -> None:
        msg = inbox.receive(key, payload)
        if isinstance(msg, SampleSetMsg) and msg.sender_sysid != sysid:
            heard[msg.sender_sysid] = heard.get(msg.sender_sysid, 0) + 1

    tr.subscribe(keys.all_samples(), on_samples)
    pres = Presence(tr, keys)
    pres.announce(sysid)
    base = make_sample_set(n=300, a=5, sender=sysid, seed=sysid)
    seq = 0
    t_end = time.monotonic() + publish_s
    while time.monotonic() < t_end:
        seq += 1
        msg = SampleSetMsg(**{**base.__dict__, "seq": seq, "sim_time_s": 0.1 * seq})
        tr.put(keys.samples(sysid), encode(msg))
        tr.put(keys.status(sysid), encode(AgentStatusMsg(sysid, seq, 0.1 * seq, base.sender_pos_m)))
        time.sleep(0.1)
    tr.flush(2.0)
    out_q.put({"sysid": sysid, "heard": heard, "drops": inbox.drops.as_dict(), "last_seq": seq})
    time.sleep(linger_s)
    tr.close()
