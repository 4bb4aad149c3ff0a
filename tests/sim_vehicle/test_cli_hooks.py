"""The CLI as a real process (help, bad flags, --duration-s) and the test hooks (JSON control
channel out of process; link outage and forced modes in process)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from mavclient import API_IN, API_OUT, GCS_IN, GCS_OUT, MavClient, nan_params, velocity_setpoint
from sim_vehicle.control import control_request

pytestmark = pytest.mark.timeout(60)
OFFSET = 500


def run_cli(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim_vehicle", *args], capture_output=True, text=True,
                          timeout=timeout_s)


def test_help_documents_every_flag_with_units():
    from sim_vehicle.cli import build_parser

    out = build_parser().format_help()
    for flag in ("--n", "--field", "--speedup", "--host", "--api-out-base", "--api-in-base", "--gcs-out",
                 "--gcs-in-base", "--seed", "--start", "--wind-speed-m-s", "--sensor-noise-rel",
                 "--gps-noise-m", "--battery-mah", "--autopilot", "--control-port", "--duration-s"):
        assert flag in out, flag
    for unit in ("m/s", "mAh", "metres", "seconds of sim time", "Hz"):
        assert unit in out, unit


@pytest.mark.parametrize("args, needle", [
    (["--n", "0"], "--n"),
    (["--speedup", "-3"], "--speedup"),
    (["--speedup", "nan"], "--speedup"),
    (["--bogus-flag"], "unrecognized"),
    (["--autopilot", "inav"], "--autopilot"),
    (["--field", "/nonexistent/field.npz"], "--field"),
    (["--api-in-base", "65500", "--n", "100"], "--api-in-base"),
    (["--n", "200", "--start", "line", "--spacing-m", "50"], "outside the field"),
])
def test_bad_flags_one_line_error_nonzero_exit(args, needle, capsys):
    from sim_vehicle.__main__ import main

    try:
        rc = main(args)
    except SystemExit as exc:  # argparse errors exit from inside parse_args
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err


def test_bad_flag_as_a_process():
    r = run_cli("--sense-dt-s", "0")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--sense-dt-s" in r.stderr


def test_cli_process_with_control_channel():
    ctl = GCS_IN + OFFSET + 9  # inside this module's GCS-in block, unused with --n 2
    args = ["--n", "2", "--speedup", "10", "--duration-s", "200", "--control-port", str(ctl),
            "--api-out-base", str(API_OUT + OFFSET), "--api-in-base", str(API_IN + OFFSET),
            "--gcs-out", str(GCS_OUT + OFFSET), "--gcs-in-base", str(GCS_IN + OFFSET), "--log-level", "WARNING"]
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    c = MavClient(API_OUT + OFFSET + 1, API_IN + OFFSET + 1)
    try:
        assert c.match("HEARTBEAT", 15) is not None
        st = None
        for _ in range(20):
            try:
                st = control_request(ctl, {"op": "status"}, timeout_s=1.0)
                break
            except TimeoutError:
                time.sleep(0.2)
        assert st is not None and st["ok"] and [v["sysid"] for v in st["vehicles"]] == [1, 2]
        assert control_request(ctl, {"op": "nope"})["ok"] is False
        assert "missing field" in control_request(ctl, {"op": "drop_link", "sysid": 2})["error"]
        assert control_request(ctl, {"op": "drop_link", "sysid": 9, "duration_s": 1})["ok"] is False
        # drop vehicle 2's API link for 3 s of sim time: silence, then telemetry again
        assert control_request(ctl, {"op": "drop_link", "sysid": 2, "link": "api", "duration_s": 3.0})["ok"]
        c.drain(0.05)
        t0 = time.monotonic()
        assert c.match("HEARTBEAT", 0.15) is None  # 0.15 s wall = 1.5 s sim: nothing
        assert c.match("HEARTBEAT", 5) is not None
        assert time.monotonic() - t0 >= 0.2
        # force a mode from outside
        assert control_request(ctl, {"op": "force_mode", "sysid": 2, "mode": "LAND"})["ok"]
        hb = c.match("HEARTBEAT", 3, cond=lambda m: m.custom_mode == (4 << 16) | (6 << 24))
        assert hb is not None and c.wait_text("Forced by test hook")
        assert control_request(ctl, {"op": "stop"})["ok"]
        assert proc.wait(10) == 0
    finally:
        c.close()
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def test_in_process_hooks_force_out_of_offboard_and_outage(sim_factory):
    st = sim_factory(2, OFFSET + 50, "--speedup", "5")
    c = MavClient(API_OUT + OFFSET + 50, API_IN + OFFSET + 50)
    try:
        assert c.command(1, 400, 1).result == 0
        assert c.command(1, 22, *nan_params()).result == 0
        assert c.match("EXTENDED_SYS_STATE", 10, cond=lambda m: m.landed_state == 2) is not None
        for _ in range(5):
            c.send(velocity_setpoint(1, 0.0, 0.0, 0.0))
            c.drain(0.02)
        assert c.command(1, 176, 1, 6, 0).result == 0
        # "force vehicle out of OFFBOARD" while setpoints still flow: it stays out
        st.call(lambda s: s.force_mode(1, "HOLD"))
        for _ in range(10):
            c.send(velocity_setpoint(1, 1.0, 0.0, 0.0))
            c.drain(0.02)
        assert st.call(lambda s: s.core.vehicles[0].mode.name) == "HOLD"
        # back to OFFBOARD, then an API-link outage longer than COM_OF_LOSS_T -> offboard-loss failsafe
        assert c.command(1, 176, 1, 6, 0).result == 0
        st.call(lambda s: s.drop_link(1, "api", 2.0))
        for _ in range(25):
            c.send(velocity_setpoint(1, 0.0, 0.0, 0.0))
            c.drain(0.02)
        assert st.call(lambda s: s.core.vehicles[0].mode.name) == "HOLD"
        assert st.call(lambda s: s.status()["vehicles"][0]["links"]["api"]["down"]) is False
        assert c.match("HEARTBEAT", 3) is not None
        st.call(lambda s: s.force_failsafe(1, "battery_critical"))
        assert c.match("HEARTBEAT", 3, cond=lambda m: m.custom_mode == (4 << 16) | (5 << 24)) is not None
        with pytest.raises(ValueError):
            st.call(lambda s: s.force_mode(1, "WARP"))
    finally:
        c.close()
