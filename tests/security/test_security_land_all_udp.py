"""One land-all race over the real network, in field mode end to end.

A keyed sim_vehicle (2 vehicles, speedup 4), two ``python -m onboard`` processes with
``--signing-key --field``, a TLS seed, and the ground station's own pieces (``GcsLink`` with the
key, ``ZenohMonitor`` on a field-profile session as CN gcs). While the agents stream setpoints in
OFFBOARD, "land all" goes out as the monitor sends it (Zenoh first, then MAVLink). Pass: each
vehicle is in LAND within 1 s of sim time and the last setpoint it received is at most one
control step (+ 0.1 s of network slack) after the command. (The 20-run statistics are in
test_security_land_all.py, in virtual time.)

Ports: MAVLink 54543-54544 / 54583-54584 / 54553 / 58573-58574; Zenoh 17770-17773.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from comms import DecodeLimits, Keys
from comms.security import FieldSecurity, LinkSigning, field_config
from comms.session import ZenohConfig, ZenohTransport, open_seed
from groundstation.gcs_link import GcsLink, GcsLinkConfig
from groundstation.state import SwarmState
from groundstation.zenoh_link import ZenohIngest, ZenohMonitor
from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.modes import FlightMode
from sim_vehicle.runner import ServerThread
from polling import wait_for
from security_fixtures import keydir  # noqa: F401 (pytest fixtures)

pytestmark = pytest.mark.timeout(90)
ROOT = Path(__file__).resolve().parents[2]
N = 2
API_OUT, API_IN, GCS_OUT, GCS_IN, SEED = 54543, 54583, 54553, 58573, 17770
DT_S = 0.2




def test_land_all_over_the_network_in_field_mode(keydir, tmp_path):
    key_file = keydir / "mavlink.key"
    args = build_parser().parse_args(["--n", str(N), "--api-out-base", str(API_OUT), "--api-in-base", str(API_IN),
                                      "--gcs-out", str(GCS_OUT), "--gcs-in-base", str(GCS_IN), "--tcp-base", "0",
                                      "--speedup", "4", "--signing-key", str(key_file)])
    cfg, field = config_from_args(args)
    procs: list[subprocess.Popen] = []
    seed = open_seed(f"tcp/127.0.0.1:{SEED}", security=FieldSecurity.from_key_dir(keydir, "sim", f"1-{N}"))
    st = ServerThread(cfg, field).start()
    net = gcs = None
    try:
        for i in range(1, N + 1):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "onboard", "--sysid", str(i), "--connect", f"udpin://127.0.0.1:{API_OUT + i - 1}",
                 "--zenoh-connect", f"tcp/127.0.0.1:{SEED}", "--zenoh-listen", f"tcp/127.0.0.1:{SEED + i}",
                 "--field", "--keys-dir", str(keydir), "--field-agents", f"1-{N}", "--signing-key", str(key_file),
                 "--no-ai", "--estimator", "samples", "--agents", str(N), "--steps", "2000", "--takeoff-alt", "3",
                 "--out", str(tmp_path / f"agent{i}"), "--log-level", "WARNING"],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        state = SwarmState()
        gcs = GcsLink(GcsLinkConfig(port=GCS_OUT, gcs_in_base=GCS_IN), state,
                      signing=LinkSigning(key_file.read_bytes(), "gcs")).start()
        zc = field_config(ZenohConfig(listen_endpoints=(f"tcp/127.0.0.1:{SEED + N + 1}",),
                                      connect_endpoints=(f"tcp/127.0.0.1:{SEED}",), history=False),
                          FieldSecurity.from_key_dir(keydir, "gcs", f"1-{N}"))
        net = ZenohTransport(zc, "gcs")
        zmon = ZenohMonitor(net, ZenohIngest(state, Keys("sim"), DecodeLimits()))

        def offboard_streaming() -> bool:
            return st.call(lambda s: all(v.mode == FlightMode.OFFBOARD and s.core.now_s - v.mode_since_s > 2.0
                                         for v in s.core.vehicles))
        assert wait_for(offboard_streaming, 60.0), [p.poll() for p in procs]
        assert wait_for(lambda: len(state.vehicles) == N and len(state.agents) == N, 5.0), \
            "the gcs must see every vehicle (signed MAVLink) and every agent (mTLS Zenoh)"
        t_cmd = st.call(lambda s: s.core.now_s)
        zmon.send_command("land", 0)       # first: agents stop commanding
        gcs.send_action("land", 0)         # then the vehicles
        assert wait_for(lambda: st.call(lambda s: s.core.now_s) > t_cmd + 1.5, 10.0)
        res = st.call(lambda s: [(v.mode, v.mode_since_s, v.setpoint_time_s) for v in s.core.vehicles])
        for sysid, (mode, since, last_sp) in enumerate(res, start=1):
            assert mode == FlightMode.LAND and since - t_cmd <= 1.0, (sysid, mode, since - t_cmd)
            assert last_sp - t_cmd <= DT_S + 0.1, f"vehicle {sysid} got a setpoint {last_sp - t_cmd:.2f} s after land all"
        rejected = st.call(lambda s: [sg.rejected for sg in s.signing])
        assert rejected == [0] * N, rejected  # every genuine flow was signed
    finally:
        if gcs is not None:
            gcs.close()
        if net is not None:
            net.close()
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        st.stop()
        seed.close()
