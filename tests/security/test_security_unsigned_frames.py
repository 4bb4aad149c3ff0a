"""Signed mode: unsigned frames change no state and teach no address; the proxy signs for its app only;
``keys init --force`` never lets the new secret into a world-readable file.

Ports: agent link 55560 (+ sender sockets on free ports); ground station 55562; keyed sim
55543 / 55583 / 55553 / 59573; proxy 55545 (vehicle side) / 55585 (vehicle) / 55546 (app).
"""

from __future__ import annotations

import os
import socket
import stat
import time

import pytest

from comms.dialect import load_mavlink
from comms.security import LinkSigning, gate_mavutil
from comms.security.mavsign import SignatureVerifier
from groundstation.gcs_link import GcsLink, GcsLinkConfig
from groundstation.state import SwarmState
from onboard.link import LinkConfig, VehicleLink
from polling import wait_for
from security_fixtures import keydir, start_keyed_sim  # noqa: F401 (keydir: a pytest fixture)

pytestmark = pytest.mark.timeout(60)
M = load_mavlink()
KEY = bytes(range(40, 72))
PX4 = 12
OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)


def _hb(custom_mode: int, armed: bool, mav_type: int = 2, autopilot: int = PX4):
    return M.MAVLink_heartbeat_message(mav_type, autopilot, 1 | (128 if armed else 0), custom_mode, 4, 3)


def _packer(sysid: int, compid: int, key: bytes | None = None, link_id: int = 0):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        LinkSigning(key, f"packer{sysid}").attach(mav, link_id)
    return mav


def _decode(frame: bytes):
    (msg,) = M.MAVLink(None).parse_buffer(frame)
    return msg


def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.05)
    return s


def _drain(sock: socket.socket, wait_s: float = 0.3) -> list[bytes]:
    out, end = [], time.monotonic() + wait_s
    while time.monotonic() < end:
        try:
            out.append(sock.recvfrom(65536)[0])
        except (socket.timeout, BlockingIOError):
            pass
    return out


# ---------------------------------------------------------------------------------------- agent
def test_agent_link_takes_vehicle_state_only_from_signed_frames():
    link = VehicleLink(LinkConfig(sysid=1, signed_state_only=True))
    vehicle = _packer(1, 1, KEY)
    link.feed(_decode(_hb(OFFBOARD, True).pack(vehicle)), 10.0)
    st = link.state
    assert st.heartbeat_seen and st.custom_mode == OFFBOARD and st.armed and st.last_heartbeat_s == 10.0
    forged = _decode(_hb(HOLD, False).pack(_packer(1, 1)))
    for t in (10.5, 11.0, 11.5):
        link.feed(forged, t)
    assert st.custom_mode == OFFBOARD and st.armed and st.system_status == 4
    assert st.last_heartbeat_s == 10.0, "an unsigned HEARTBEAT must not even count as liveness"
    assert link.counters["unsigned_ignored"] == 3
    # without a key (sim, bench) the same heartbeat is the vehicle's word, as before
    plain = VehicleLink(LinkConfig(sysid=1))
    plain.feed(forged, 1.0)
    assert plain.state.custom_mode == HOLD and not plain.state.armed


def test_agent_link_learns_its_peer_only_from_verified_datagrams():
    from onboard.mavconn import MavConnection

    conn = MavConnection("udpin://127.0.0.1:55560", 1)
    vehicle, rogue = _udp(), _udp()
    try:
        gate_mavutil(conn.conn, LinkSigning(KEY, "agent1"))
        for _ in range(5):
            rogue.sendto(_hb(HOLD, False).pack(_packer(1, 1)), ("127.0.0.1", 55560))
        time.sleep(0.05)
        conn.recv(0.1)  # the unsigned HEARTBEATs pass the verifier (as in PX4) ...
        assert conn.conn.clients == set(), "... but must not make their sender the agent's peer"
        vehicle.sendto(_hb(OFFBOARD, True).pack(_packer(1, 1, KEY)), ("127.0.0.1", 55560))
        assert wait_for(lambda: any(m.get_type() == "HEARTBEAT" for m in conn.recv(0.05)), 2.0)
        for _ in range(3):
            rogue.sendto(_hb(HOLD, False).pack(_packer(1, 1)), ("127.0.0.1", 55560))
        time.sleep(0.05)
        conn.recv(0.1)
        assert conn.conn.clients == {vehicle.getsockname()}, conn.conn.clients
        conn.send([M.MAVLink_command_long_message(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)])
        assert _drain(vehicle), "the agent must still talk to its vehicle"
        assert _drain(rogue, 0.2) == [], "the agent must not talk to a sender of unsigned frames"
    finally:
        conn.close()
        vehicle.close()
        rogue.close()


# -------------------------------------------------------------------------------- ground station
def test_ground_station_learns_addresses_and_state_only_from_signed_frames():
    state = SwarmState()
    gcs = GcsLink(GcsLinkConfig(port=55562, gcs_in_base=59900), state, signing=LinkSigning(KEY, "gcs"))
    vehicle, rogue = _udp(), _udp()
    try:
        v_addr, r_addr = vehicle.getsockname(), rogue.getsockname()
        now = time.time()
        gcs.handle_datagram(_hb(OFFBOARD, True).pack(_packer(1, 1, KEY)), v_addr, now)
        v = state.vehicles[1]
        assert gcs.addr[1] == v_addr and v.armed and v.custom_mode == OFFBOARD
        seen = v.last_hb_wall_s
        for i in range(5):
            gcs.handle_datagram(_hb(HOLD, False).pack(_packer(1, 1)), r_addr, now + 0.1 * (i + 1))
            gcs.handle_datagram(_hb(HOLD, False).pack(_packer(7, 1)), r_addr, now + 0.1 * (i + 1))
        assert gcs.addr == {1: v_addr}, "an unsigned HEARTBEAT must not move a vehicle's address"
        assert v.custom_mode == OFFBOARD and v.armed and v.last_hb_wall_s == seen
        assert sorted(state.vehicles) == [1], "an unsigned HEARTBEAT must not add a phantom vehicle"
        assert gcs.stats["unsigned_ignored"] == 10
        assert any("unsigned" in a.text for a in state.alerts), "the operator is told about forged heartbeats"
        assert gcs.send_action("land", 0) == [1]
        got = _drain(vehicle)
        assert got and SignatureVerifier(KEY).verify(got[0], time.time()).accepted, "land-all reaches the vehicle signed"
        assert _drain(rogue, 0.2) == [], "land-all must not go to the forger"
    finally:
        gcs.sock.close()
        vehicle.close()
        rogue.close()


# ------------------------------------------------------------------------------------ simulator
def test_signed_sim_learns_its_peer_only_from_verified_frames(keydir):
    key = (keydir / "mavlink.key").read_bytes()
    st = start_keyed_sim(keydir, 55543, 55583, 55553, 59573, 4)
    rogue, gcs = _udp(), _udp()
    try:
        assert wait_for(lambda: st.call(lambda s: bool(s.links)), 5.0)
        before = st.call(lambda s: s.signing[0].counts())
        plain = _packer(255, 190)
        for _ in range(20):
            rogue.sendto(_hb(0, False, 6, 8).pack(plain), ("127.0.0.1", 59573))
            rogue.sendto(_hb(0, False, 6, 8).pack(plain), ("127.0.0.1", 55583))
            rogue.sendto(M.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(plain),
                         ("127.0.0.1", 59573))
            rogue.sendto(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0).pack(plain),
                         ("127.0.0.1", 55583))
        assert wait_for(lambda: st.call(lambda s: s.signing[0].counts().get("unsigned_allowed", 0)
                                        - before.get("unsigned_allowed", 0) >= 40), 3.0)
        links = st.call(lambda s: {n: (l.remote, l.peer_locked) for n, l in s.links[0].items()})
        assert links["gcs"] == (("127.0.0.1", 55553), False), links
        assert links["api"] == (("127.0.0.1", 55543), False), links
        after = st.call(lambda s: s.signing[0].counts())
        assert after.get("unsigned", 0) - before.get("unsigned", 0) >= 40, "unsigned commands are refused"
        assert st.call(lambda s: s.core.vehicles[0].mode.name) != "LAND"
        gcs.sendto(_hb(0, False, 6, 8).pack(_packer(255, 190, key, 2)), ("127.0.0.1", 59573))
        assert wait_for(lambda: st.call(lambda s: s.links[0]["gcs"].remote) == gcs.getsockname(), 3.0)
        assert st.call(lambda s: s.links[0]["gcs"].peer_locked)
    finally:
        rogue.close()
        gcs.close()
        st.stop()


# -------------------------------------------------------------------------------- signing proxy
def test_signing_proxy_signs_only_for_its_app():
    from comms.security.proxy import ProxyCore, SigningProxy

    vehicle, app, other = _udp(55585), _udp(55546), _udp()
    core = ProxyCore(KEY, link_id=7)
    proxy = SigningProxy(core, ("127.0.0.1", 55545), ("127.0.0.1", 55585), ("127.0.0.1", 55546)).start()
    try:
        proxy_app_side = proxy.asock.getsockname()
        cmd = M.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(_packer(255, 190))
        other.sendto(cmd, proxy_app_side)
        assert _drain(vehicle, 0.4) == [], "a frame from another local port must not be signed or forwarded"
        assert core.stats["app_foreign"] == 1
        app.sendto(cmd, proxy_app_side)
        got = _drain(vehicle, 0.5)
        assert len(got) == 1 and SignatureVerifier(KEY).verify(got[0], time.time()).accepted
        # vehicle -> app: only verified frames; an unsigned HEARTBEAT would be the app's vehicle state
        vside = ("127.0.0.1", 55545)
        other.sendto(_hb(HOLD, False).pack(_packer(1, 1)), vside)
        assert _drain(app, 0.4) == [], "an unsigned HEARTBEAT must not reach the app as the vehicle's"
        vehicle.sendto(_hb(OFFBOARD, True).pack(_packer(1, 1, KEY)), vside)
        assert len(_drain(app, 0.5)) == 1
    finally:
        proxy.close()
        for s in (vehicle, app, other):
            s.close()


# ------------------------------------------------------------------------------- key file modes
def test_keys_init_force_never_writes_the_new_secret_into_the_old_file(tmp_path):
    from comms.security.cli import main

    out = tmp_path / "keys"
    assert main(["keys", "init", "--out", str(out), "--agents", "1"]) == 0
    key_file = out / "mavlink.key"
    old_secret = key_file.read_bytes()
    os.chmod(key_file, 0o644)  # someone loosened it (or restored it from a careless backup)
    held = os.open(key_file, os.O_RDONLY)  # an unprivileged reader opened it while it was readable
    try:
        assert main(["keys", "init", "--out", str(out), "--agents", "1", "--force"]) == 0
        new_secret = key_file.read_bytes()
        assert new_secret != old_secret and len(new_secret) == 32
        assert stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
        os.lseek(held, 0, os.SEEK_SET)
        assert os.read(held, 64) == old_secret, "the new secret was written into the world-readable file"
        for f in out.iterdir():
            if f.suffix == ".key":
                assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
        assert not [f for f in out.iterdir() if f.name.startswith(".")], "no temporary file left behind"
    finally:
        os.close(held)
