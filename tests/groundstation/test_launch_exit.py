"""No silent hangs at the launcher's end: a mission that ends on an error exits with it.

Its reader gone (``groundstation mission ... | head -1``), the launcher's next progress line fails
with a broken pipe: it must stop the processes it started, say so in one line and exit 2. It
used to stop its processes and print the error, then hang for good: the monitor it never
finished kept its Zenoh session open, whose callback threads kept the process alive. Real
processes (the mission's seed, simulator and agent), ports of this package's range."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.timeout(180)


def test_a_mission_whose_stdout_closes_stops_everything_and_exits_2(tmp_path):
    out = tmp_path / "mission"
    argv = [sys.executable, "-m", "groundstation", "mission", "--n", "1", "--steps", "300", "--out", str(out),
            "--port-offset", "30300", "--zenoh-port", "17863", "--http-port", "18097"]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = p.stdout.readline()
        assert first.startswith("[mission] dashboard:"), first
        p.stdout.close()                          # the reader goes away (| head -1)
        t0 = time.monotonic()
        rc = p.wait(timeout=120)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    assert rc == 2, err[-2000:]
    assert "groundstation mission: error: [Errno 32] Broken pipe" in err, err[-2000:]
    assert time.monotonic() - t0 < 120
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps and "127.0.0.1:17863" not in ps, "a mission process outlived the launcher"
