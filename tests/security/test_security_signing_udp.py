"""Signing matrix over real UDP against a keyed sim_vehicle (ports 54540+/54580+/54550/58570+).

Signed command and setpoint accepted; unsigned, wrong-key, replayed and stale-stream frames
rejected; a forged future-timestamp packet does not block the genuine ground station; unsigned
HEARTBEAT and RADIO_STATUS accepted; SETUP_SIGNING rekeys only while disarmed; every rejection is
counted by the vehicle's verifier and logged.
"""

from __future__ import annotations

import logging
import os
import socket
import time

import pytest

from comms.dialect import load_mavlink
from comms.security.link import LinkSigning
from comms.security.mavsign import mavlink_timestamp, sign_frame
from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.runner import ServerThread

pytestmark = pytest.mark.timeout(60)
M = load_mavlink()
KEY = bytes(range(40, 72))
WRONG = bytes(range(41, 73))
API_OUT, API_IN, GCS_OUT, GCS_IN = 54540, 54580, 54550, 58570
PX4_OFFBOARD = 6


class Client:
    """A UDP MAVLink endpoint (GCS or onboard side) with its own signing state."""

    def __init__(self, listen: int, vehicle: int, sysid: int, compid: int, key: bytes | None, link_id: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", listen))
        self.vehicle = ("127.0.0.1", vehicle)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.signing = LinkSigning(key, f"client{sysid}")
        self.signing.attach(self.mav, link_id)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True

    def frame(self, msg) -> bytes:
        return msg.pack(self.mav)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle)

    def send(self, msg) -> bytes:
        f = self.frame(msg)
        self.send_raw(f)
        return f

    def drain(self) -> None:
        self.sock.settimeout(0.001)
        try:
            while True:
                self.sock.recvfrom(65536)
        except (socket.timeout, BlockingIOError):
            pass

    def wait_ack(self, command: int, timeout_s: float = 0.6):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.sock.settimeout(max(0.001, end - time.monotonic()))
            try:
                data, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                break
            for m in self.parser.parse_buffer(self.signing.gate(data)) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == command:
                    return int(m.result)
        return None

    def close(self) -> None:
        self.sock.close()


def _cmd(sysid: int, command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def _setpoint():
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 0.5, 0.0, 0, 0, 0, 0, 0, 0)


@pytest.fixture(scope="module")
def keyfile(tmp_path_factory):
    p = tmp_path_factory.mktemp("sig") / "mavlink.key"
    p.write_bytes(KEY)
    os.chmod(p, 0o600)
    return p


@pytest.fixture(scope="module")
def sim(keyfile):
    if "--signing-key" not in build_parser()._option_string_actions:
        pytest.skip("sim_vehicle has no --signing-key yet")
    args = build_parser().parse_args(["--n", "1", "--api-out-base", str(API_OUT), "--api-in-base", str(API_IN),
                                      "--gcs-out", str(GCS_OUT), "--gcs-in-base", str(GCS_IN), "--tcp-base", "0",
                                      "--signing-key", str(keyfile)])
    cfg, field = config_from_args(args)
    st = ServerThread(cfg, field).start()
    try:
        yield st
    finally:
        st.stop()


@pytest.fixture
def gcs(sim):
    c = Client(GCS_OUT, GCS_IN, 255, 190, KEY, 2)
    try:
        c.drain()
        yield c
    finally:
        c.close()


def _counts(sim) -> dict[str, int]:
    return sim.call(lambda srv: srv.signing[0].counts())


def test_signed_command_accepted_and_forgeries_rejected(sim, gcs, caplog):
    before = _counts(sim)
    req = lambda: _cmd(1, 512, 242)  # REQUEST_MESSAGE HOME_POSITION: always ACKed when accepted
    with caplog.at_level(logging.WARNING, logger="comms.security.mavsign"):
        genuine = gcs.send(req())
        assert gcs.wait_ack(512) == 0, "signed command must be accepted"
        gcs.send_raw(M.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0).pack(
            M.MAVLink(None, srcSystem=255, srcComponent=190)))
        assert gcs.wait_ack(512) is None, "unsigned command must be rejected"
        wrong_mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        LinkSigning(WRONG, "wrong").attach(wrong_mav, 2)
        gcs.send_raw(req().pack(wrong_mav))
        assert gcs.wait_ack(512) is None, "wrong-key command must be rejected"
        gcs.send_raw(genuine)
        assert gcs.wait_ack(512) is None, "replayed command must be rejected"
        stale_mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        LinkSigning(KEY, "stale", clock=lambda: time.time() - 120.0).attach(stale_mav, 9)
        gcs.send_raw(req().pack(stale_mav))
        assert gcs.wait_ack(512) is None, "stale new stream must be rejected"
        # a forged frame claiming the genuine stream with a far-future timestamp...
        unsigned = req().pack(M.MAVLink(None, srcSystem=255, srcComponent=190))
        gcs.send_raw(sign_frame(unsigned, WRONG, 2, mavlink_timestamp(time.time()) + 10 ** 10))
        assert gcs.wait_ack(512) is None
        # ...does not block the genuine ground station
        gcs.send(req())
        assert gcs.wait_ack(512) == 0, "the genuine GCS must still get through after a forged future timestamp"
        # unsigned HEARTBEAT and RADIO_STATUS pass (as PX4 lets them)
        plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs.send_raw(M.MAVLink_radio_status_message(200, 190, 100, 90, 80, 0, 0).pack(plain))
        gcs.send_raw(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(plain))
        time.sleep(0.3)
    after = _counts(sim)
    delta = {k: after.get(k, 0) - before.get(k, 0) for k in after}
    assert delta.get("unsigned", 0) >= 1 and delta.get("bad_signature", 0) >= 2
    assert delta.get("replay", 0) >= 1 and delta.get("stale_stream", 0) >= 1
    assert delta.get("unsigned_allowed", 0) >= 2 and delta.get("signed_ok", 0) >= 2
    for reason in ("unsigned", "bad_signature", "replay", "stale_stream"):
        assert f"({reason})" in caplog.text, f"rejection {reason} not logged"


def test_signed_setpoints_count_unsigned_ones_do_not(sim, keyfile):
    """OFFBOARD is accepted only with fresh setpoints: unsigned ones must not count as fresh."""
    api = Client(API_OUT, API_IN, 1, 191, KEY, 1)
    try:
        api.drain()
        plain = M.MAVLink(None, srcSystem=1, srcComponent=191)
        for _ in range(10):
            api.send_raw(_setpoint().pack(plain))
            time.sleep(0.03)
        api.send(_cmd(1, 176, 1, PX4_OFFBOARD))
        assert api.wait_ack(176) == 1, "unsigned setpoints must not make OFFBOARD possible"  # TEMPORARILY_REJECTED
        for _ in range(10):
            api.send(_setpoint())
            time.sleep(0.03)
        api.send(_cmd(1, 176, 1, PX4_OFFBOARD))
        assert api.wait_ack(176) == 0, "signed setpoints must be accepted"
        api.send(_cmd(1, 176, 1, 4, 3))  # back to Hold for the next test
        assert api.wait_ack(176) == 0
    finally:
        api.close()


def test_setup_signing_rekeys_only_while_disarmed(sim, gcs):
    new = bytes(range(90, 122))
    gcs.send(_cmd(1, 400, 1, 21196))  # (force) arm
    assert gcs.wait_ack(400, 2.0) == 0
    try:
        gcs.send(M.MAVLink_setup_signing_message(1, 1, new, 0))
        time.sleep(0.3)
        gcs.send(_cmd(1, 512, 242))
        assert gcs.wait_ack(512) == 0, "SETUP_SIGNING while armed must be refused (old key still valid)"
    finally:
        gcs.send(_cmd(1, 400, 0, 21196))  # force disarm
        assert gcs.wait_ack(400, 2.0) == 0
    gcs.send(M.MAVLink_setup_signing_message(1, 1, new, 0))
    time.sleep(0.3)
    gcs.send(_cmd(1, 512, 242))
    assert gcs.wait_ack(512) is None, "old key must be refused after a rekey"
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    LinkSigning(new, "new").attach(mav, 3)
    gcs.send_raw(_cmd(1, 512, 242).pack(mav))
    # the vehicle now signs with the new key too: read its ACK with a new-key gate
    gcs.signing.set_key(new)
    assert gcs.wait_ack(512) == 0
    gcs.signing.set_key(KEY)
    gcs.send_raw(M.MAVLink_setup_signing_message(1, 1, KEY, 0).pack(mav))  # restore for other tests
    time.sleep(0.3)
