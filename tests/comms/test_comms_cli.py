"""``python -m comms seed`` and ``python -m comms listen`` as real processes (ports 17470-17479)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from comms.presence import Presence
from comms.schema import AgentStatusMsg, CommandCode, OperatorCommandMsg, encode
from comms.session import ZenohConfig, ZenohTransport
from comms_helpers import make_sample_set
from comms_netutil import free_port

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
pytestmark = pytest.mark.timeout(60)


def run_comms(*args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "comms", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout_s)


def test_bad_arguments_give_one_line_errors():
    r = run_comms("listen", "--connect", "bogus")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["python -m comms listen: error: bad zenoh endpoint 'bogus': "
                                             "expected e.g. tcp/127.0.0.1:7447"]
    r = run_comms("listen", "--swarm", "a/b")
    assert r.returncode == 2 and "bad swarm name" in r.stderr and "Traceback" not in r.stderr


def test_seed_and_listen_show_traffic_drops_and_presence():
    port = free_port(17470, 17479)
    ep = f"tcp/127.0.0.1:{port}"
    seed = subprocess.Popen([sys.executable, "-m", "comms", "seed", "--listen", ep, "--duration-s", "30"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    listener = None
    tr = None
    try:
        assert "seed listening on" in seed.stdout.readline()
        # a second seed on the same port fails with a one-line error
        dup = run_comms("seed", "--listen", ep, "--duration-s", "1")
        assert dup.returncode == 2 and "Address already in use" in dup.stderr
        assert len(dup.stderr.strip().splitlines()) == 1 and ".rs:" not in dup.stderr
        listener = subprocess.Popen(
            [sys.executable, "-m", "comms", "listen", "--connect", ep, "--swarm", "cli", "--summary-s", "1",
             "--duration-s", "30"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert "listening on d2oc/cli/**" in listener.stdout.readline()
        tr = ZenohTransport(ZenohConfig(swarm="cli", connect_endpoints=(ep,),
                                        listen_endpoints=(f"tcp/127.0.0.1:{free_port(17470, 17479)}",)))
        Presence(tr, tr.keys).announce(3)
        time.sleep(1.0)  # the listener's subscription reaches us
        tr.put(tr.keys.samples(3), encode(make_sample_set(sender=3, seq=9)))
        tr.put(tr.keys.status(3), encode(AgentStatusMsg(3, 9, 4.0, (10.0, 20.0))))
        tr.put(tr.keys.status(3), b"junk")
        tr.put(tr.keys.cmd(0), encode(OperatorCommandMsg(255, 1, 0.0, CommandCode.HOLD, 0, "op")))
        tr.flush()
        time.sleep(2.5)
        tr.close()
        tr = None
        time.sleep(1.0)
        listener.terminate()
        out, err = listener.communicate(timeout=15)
    finally:
        for p in (listener, seed):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        if tr is not None:
            tr.close()
    assert listener.returncode == 0, err
    lines = out.splitlines()
    assert any("d2oc/cli/agent/3/samples sender=3 seq=9 size=30646 sim_t=1.00 ok samples n=300" in l for l in lines), out
    assert any("d2oc/cli/agent/3/status sender=3 seq=9" in l and " ok status" in l for l in lines), out
    assert any("d2oc/cli/agent/3/status" in l and "DROP truncated" in l for l in lines), out
    assert any("agent/0/cmd" in l and "command HOLD target=all" in l for l in lines), out
    assert any("presence agent 3 joined" in l for l in lines), out
    assert any("presence agent 3 left" in l for l in lines), out
    assert any("-- summary:" in l and "alive agents=[3]" in l and re.search(r"samples=[\d.]+/s \(3:[\d.]+\)", l)
               for l in lines), out
    assert "Traceback" not in err
