"""CLIs: report on a run folder (figures + report.md with events), bad input gives one clear line
and exit 2 (never a traceback), the mission's fault options parse or are refused clearly,
the monitor serves its page and API, and replay serves a recording."""
from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from gs_helpers import wait_for

pytestmark = pytest.mark.timeout(90)


def _run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "groundstation", *args], capture_output=True, text=True,
                          timeout=timeout)


def _write_run(tmp_path):
    from runfolder import RunSummary, write_run
    from sim_vehicle.world import default_scenario_path, load_scenario, prior_path_for
    sc = load_scenario()
    rng = np.random.default_rng(1)
    maps = {i: (sc.prior.points_m + rng.normal(0, 1, sc.prior.points_m.shape), sc.prior.weights) for i in (1, 2)}
    traj = {i: np.cumsum(rng.normal(0, 1, (50, 2)), axis=0) + 100 for i in (1, 2)}
    summary = {"harness": "networked", "method": "d2oc", "seed": 3, "field": str(default_scenario_path()),
               "prior": str(prior_path_for(default_scenario_path())), "w2_map_final": 20.0,
               "w2_coverage_final": 30.0, "w2_prior": 35.0, "w2_floor": 2.4,
               "w2_agents_final": {"agent1": 21.0, "agent2": 22.0},
               "series": {"t_s": [0, 30, 60], "w2_map": [35, 28, 20], "w2_coverage": [60, 45, 30]},
               "faults": {"kill_agent 2": "at mission time 300 s"},
               "extras": {"mlp_loss": {"agent1": [[10, 1.0], [20, 0.5]]},
                          "w2_agents_series": {"agent1": [[0, 36], [60, 21]]}},
               "events": [{"sim_time_s": 300.0, "level": "warning", "source": "launcher",
                           "text": "fault: agent 2 killed (SIGKILL)"}]}
    return write_run(tmp_path / "run", RunSummary(**summary), maps, traj)


def test_report_cli_writes_figures_and_says_what_happened(tmp_path):
    d = _write_run(tmp_path)
    r = _run("report", str(d))
    assert r.returncode == 0, r.stderr
    assert "report:" in r.stdout
    md = (d / "report.md").read_text()
    assert "20.00 m" in md and "35.00 m" in md and "What happened" in md
    assert "agent 2: [launcher] fault: agent killed" in md
    assert "Fault injection" in md
    for name in ("panels.png", "w2.png", "mlp_loss.png"):
        png = (d / "figures" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    r = _run("report", str(tmp_path / "nope"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "not a run folder" in r.stderr
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.json").write_text("{not json")
    r = _run("report", str(tmp_path / "bad"))
    assert r.returncode == 2 and "not valid JSON" in r.stderr and "Traceback" not in r.stderr
    r = _run("replay", str(tmp_path / "bad"), "--http-port", "18095", "--exit-at-end")
    assert r.returncode == 2 and "no mavlink.tlog" in r.stderr
    r = _run("mission", "--kill-agent", "three@10")
    assert r.returncode == 2 and "expected K@T" in r.stderr and "Traceback" not in r.stderr
    r = _run("mission", "--link-outage", "2@10")
    assert r.returncode == 2 and "expected I@T+D" in r.stderr
    r = _run("mission", "--n", "2", "--kill-agent", "5@10")
    assert r.returncode == 2 and "only 1..2 exist" in r.stderr
    r = _run("mission", "--field", str(tmp_path / "missing.npz"))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_fault_parsers():
    from groundstation.launch import Fault, parse_kill, parse_outage
    assert parse_kill("3@300") == Fault("kill_agent", 3, 300.0)
    assert parse_outage("2@200.5+15") == Fault("link_outage", 2, 200.5, 15.0)


def test_monitor_cli_serves_page_and_state_then_writes_run_folder(tmp_path):
    out = tmp_path / "mon"
    p = subprocess.Popen([sys.executable, "-m", "groundstation", "--no-zenoh", "--mavlink-port", "44560",
                          "--http-port", "18092", "--out", str(out), "--duration-s", "6", "--log-level", "WARNING"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = p.stdout.readline()      # "dashboard: http://127.0.0.1:18092/?token=...  recording to ..."
        assert first.startswith("dashboard: http://127.0.0.1:18092/?token="), first
        token = first.split("?token=")[1].split()[0]

        def page():
            try:
                return urllib.request.urlopen("http://127.0.0.1:18092/", timeout=2).read().decode()
            except OSError:
                return None
        html = wait_for(page, 20, 0.3)
        assert html and "/static/app.js" in html and "cdn" not in html.lower() and "http" not in html.split("<body>")[1]
        js = urllib.request.urlopen("http://127.0.0.1:18092/static/app.js", timeout=2).read().decode()
        assert "WebSocket" in js and "http" not in js.replace("https:", "")
        st = json.loads(urllib.request.urlopen("http://127.0.0.1:18092/api/state", timeout=2).read())
        assert st["vehicles"] == [] and st["commands_enabled"] is True
        for headers, code, text in (({}, 403, "X-D2OC-Token"), ({"X-D2OC-Token": token}, 400, "unknown action")):
            req = urllib.request.Request("http://127.0.0.1:18092/api/command", data=b'{"action": "explode"}',
                                        headers={"Content-Type": "application/json", **headers})
            with pytest.raises(urllib.error.HTTPError) as exc:
                urllib.request.urlopen(req, timeout=5)
            assert exc.value.code == code and text in exc.value.read().decode()
        stdout, stderr = p.communicate(timeout=40)
        stdout = first + stdout
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
    assert p.returncode == 0, stderr
    assert "dashboard: http://127.0.0.1:18092/" in stdout
    assert (out / "summary.json").is_file() and (out / "mavlink.tlog").is_file() and (out / "zenoh.log").is_file()


def test_replay_cli_serves_a_recording(tmp_path):
    from comms.dialect import load_mavlink
    from groundstation.recorder import TlogWriter
    mav = load_mavlink()
    enc = mav.MAVLink(None, srcSystem=9, srcComponent=1)
    w = TlogWriter(tmp_path / "mavlink.tlog")
    t0 = time.time()
    for k in range(40):
        w.write(mav.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(enc), t0 + 0.1 * k)
    w.close()
    p = subprocess.Popen([sys.executable, "-m", "groundstation", "replay", str(tmp_path), "--http-port", "18093",
                          "--speed", "1", "--exit-at-end", "--log-level", "WARNING"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        def vehicles():
            try:
                s = json.loads(urllib.request.urlopen("http://127.0.0.1:18093/api/state", timeout=2).read())
                return s if s["vehicles"] else None
            except OSError:
                return None
        s = wait_for(vehicles, 20, 0.2)
        assert s and s["vehicles"][0]["sysid"] == 9 and s["vehicles"][0]["mode"] == "OFFBOARD"
        assert s["commands_enabled"] is False
        out, err = p.communicate(timeout=30)      # --exit-at-end: exits when the recording ends
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
    assert p.returncode == 0 and "replayed 40 MAVLink messages" in out, err


def test_monitor_with_its_http_port_taken_exits_2_at_once(tmp_path):
    """The dashboard's port is taken after the MAVLink and Zenoh links opened: one line naming the
    port, exit 2, right away. It used to print that line and then hang for good (the open Zenoh
    session's callback threads, and the --duration-s timer, kept the process alive; SIGTERM only
    set an event nobody waited on)."""
    import socket
    with socket.socket() as taken:
        taken.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        taken.bind(("127.0.0.1", 18098))
        taken.listen()
        t0 = time.monotonic()
        r = _run("monitor", "--http-port", "18098", "--mavlink-port", "44998", "--zenoh-connect",
                 "tcp/127.0.0.1:17698", "--out", str(tmp_path / "mon"), "--duration-s", "60", timeout=45)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "cannot open the monitor's sockets" in r.stderr and "18098" in r.stderr and "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 45
