"""Field mode through the real programs: signed ground station and agent against a keyed sim_vehicle.

Ports: MAVLink 54541 (API out), 54581 (API in), 54551 (GCS out), 58571 (GCS in); Zenoh 17740-17749.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from comms.security import LinkSigning
from groundstation.gcs_link import GcsLink, GcsLinkConfig
from groundstation.state import SwarmState
from polling import wait_for
from security_fixtures import keydir, start_keyed_sim  # noqa: F401 (keydir: a pytest fixture)

pytestmark = pytest.mark.timeout(80)
ROOT = Path(__file__).resolve().parents[2]
API_OUT, API_IN, GCS_OUT, GCS_IN = 54541, 54581, 54551, 58571




@pytest.fixture(scope="module")
def keyed_sim(keydir):
    st = start_keyed_sim(keydir, API_OUT, API_IN, GCS_OUT, GCS_IN, 10)
    try:
        yield st
    finally:
        st.stop()


def _counts(st) -> dict[str, int]:
    return st.call(lambda srv: srv.signing[0].counts())


def test_groundstation_signs_commands_and_an_unkeyed_one_is_refused(keyed_sim, keydir):
    key = (keydir / "mavlink.key").read_bytes()
    for signing, expect_ack in ((None, False), (LinkSigning(key, "gcs"), True)):
        state = SwarmState()
        link = GcsLink(GcsLinkConfig(port=GCS_OUT, gcs_in_base=GCS_IN, command_retry_s=5.0), state,
                       signing=signing).start()
        try:
            assert wait_for(lambda: 1 in state.vehicles, 5.0), "the GCS must see the vehicle's signed telemetry"
            before = _counts(keyed_sim)
            link.send_action("hold", 1)
            acked = wait_for(lambda: (1, 176) not in link._retry, 1.5)
            assert acked == expect_ack
            after = _counts(keyed_sim)
            if not expect_ack:
                assert after.get("unsigned", 0) > before.get("unsigned", 0)
        finally:
            link.close()


def test_signed_agent_flies_a_short_mission_on_the_keyed_vehicle(keyed_sim, keydir, tmp_path):
    """onboard --signing-key --field: signed MAVLink to the vehicle, status over mTLS Zenoh to the
    gcs, and (the kernel map, the default) its kernel blocks signed by its key
    (comms.security.blocksign). One flight: the keyed vehicle is not re-armed after it landed."""
    from comms import DecodeLimits, Keys, decode_status
    from comms.schema import decode_kernel_stats
    from comms.security import FieldSecurity, field_config
    from comms.security.blocksign import BlockSigning
    from comms.session import ZenohConfig, ZenohTransport
    from onboard.kernel_policy import block_from_msg

    out = tmp_path / "agent1"
    gcs_cfg = field_config(ZenohConfig(listen_endpoints=("tcp/127.0.0.1:17741",), connect_endpoints=(),
                                       history=False), FieldSecurity.from_key_dir(keydir, "gcs", "1"))
    gcs = ZenohTransport(gcs_cfg, "gcs")
    statuses, kernel = [], []
    gcs.subscribe(Keys("sim").status(1), lambda k, p: statuses.append(decode_status(p, DecodeLimits())), history=False)
    gcs.subscribe(Keys("sim").kernel(1), lambda k, p: kernel.append(decode_kernel_stats(p, DecodeLimits())),
                  history=False)
    cmd = [sys.executable, "-m", "onboard", "--sysid", "1", "--connect", f"udpin://127.0.0.1:{API_OUT}",
           "--zenoh-connect", "tcp/127.0.0.1:17741", "--zenoh-listen", "tcp/127.0.0.1:17742",
           "--field", "--keys-dir", str(keydir), "--field-agents", "1",
           "--no-ai", "--agents", "1", "--steps", "15", "--takeoff-alt", "3",
           "--signing-key", str(keydir / "mavlink.key"), "--out", str(out), "--log-level", "INFO"]
    before = _counts(keyed_sim)
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired as exc:
        raise AssertionError((exc.stderr or b"")[-3000:].decode(errors="replace")) from None
    finally:
        gcs.close()
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    # the whole mission flew and ended on the ground (end action land), not a signal or an error
    assert summary["exit"]["code"] == 0 and summary["exit"]["phase"] == "done", summary["exit"]
    assert summary["steps_done"] == summary["steps_total"] == 15, (summary["steps_done"], summary["steps_total"])
    phases = [t["new"] for t in summary["transitions"]]
    assert "mission" in phases and phases.index("mission") < phases.index("landing") < phases.index("done"), phases
    assert summary["exit"]["reason"] in ("done: disarmed", "done: on the ground, disarmed"), summary["exit"]
    after = _counts(keyed_sim)
    assert after.get("signed_ok", 0) - before.get("signed_ok", 0) > 50  # its setpoints and commands
    assert after.get("unsigned", 0) == before.get("unsigned", 0)  # the agent sent nothing unsigned
    assert statuses and statuses[-1].sender_sysid == 1, "agent status must reach the gcs over mTLS"
    verify = BlockSigning.from_key_dir(keydir, "sim", "gcs", "1").verify
    blocks = [block_from_msg(b) for m in kernel for b in m.blocks]
    assert blocks and all(b.origin == 1 and verify(m.nx, m.ny, b) for m in kernel for b in map(block_from_msg, m.blocks))


@pytest.mark.parametrize("prog, argv, words", [
    ("onboard", ["--sysid", "1", "--field", "--no-ai"], "--keys-dir"),
    ("groundstation", ["--field-profile", "--no-zenoh", "--mavlink-port", "54559"], "--keys-dir"),
    ("groundstation", ["--signing-key", "/nonexistent/mavlink.key", "--mavlink-port", "54559"], "signing key"),
])
def test_cli_refuses_bad_security_settings_in_one_line(prog, argv, words, capsys):
    import importlib
    import signal

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = importlib.import_module(f"{prog}.cli").main(argv)
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    err = capsys.readouterr().err
    assert rc == 2, (rc, err[-800:])
    assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err[-800:]


def test_mission_launcher_secure_flags_reach_every_process(keydir, tmp_path):
    from groundstation.errors import GroundStationError
    from groundstation.mission import MissionConfig, _security_args

    zen, sig, mon = _security_args(MissionConfig(n=3, secure_dir=keydir))
    assert zen == ["--field", "--keys-dir", str(keydir), "--field-agents", "1-3"]
    assert sig == ["--signing-key", str(keydir / "mavlink.key")]
    assert mon["signing_key"] == (keydir / "mavlink.key").read_bytes()
    assert mon["zenoh_security"].cert_path.endswith("gcs.pem") and mon["zenoh_security"].agent_sysids == (1, 2, 3)
    assert _security_args(MissionConfig(n=3)) == ([], [], {})
    with pytest.raises(GroundStationError, match="--secure"):
        _security_args(MissionConfig(n=3, secure_dir=tmp_path))
