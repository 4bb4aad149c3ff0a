"""MAVLink receive-side verifier: unit cases and a >= 40k-frame fuzz (Hypothesis + seeded random).

The fuzz interleaves genuine signed frames (from pymavlink's signer with our key) with forged ones:
random bytes, bit flips and truncations of genuine frames, replays, unsigned copies, re-signed with
the wrong key, unknown message ids with a valid CRC, and forged future timestamps. It asserts no
exception escapes, no forged frame is accepted, and every genuine frame is (so a forged future
timestamp never blocks the genuine sender).
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comms.dialect import load_mavlink
from comms.security.mavsign import (MAVLINK_EPOCH_UNIX_S, Reason, SignatureVerifier, TimestampStore,
                                    mavlink_timestamp, setup_signing, sign_frame)

pytestmark = pytest.mark.timeout(80)
M = load_mavlink()
KEY = bytes(range(32))
WRONG = bytes(range(1, 33))
NOW = MAVLINK_EPOCH_UNIX_S + 12 * 365 * 86400.0


def _gcs(link_id: int = 1, key: bytes = KEY, now: float = NOW):
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    setup_signing(mav, key, link_id, now)
    return mav


def _cmd(mav, i: int = 0) -> bytes:
    return M.MAVLink_command_long_message(1, 1, 21, 0, float(i), 0, 0, 0, 0, 0, 0).pack(mav)


def _setpoint(mav) -> bytes:
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1.0, 2.0, 0, 0, 0, 0, 0, 0).pack(mav)


def _unsigned(msg) -> bytes:
    return msg.pack(M.MAVLink(None, srcSystem=255, srcComponent=190))


def test_signed_command_and_setpoint_accepted_replay_rejected():
    v = SignatureVerifier(KEY)
    mav = _gcs()
    c, s = _cmd(mav), _setpoint(mav)
    assert v.verify(c, NOW).reason == Reason.SIGNED_OK
    assert v.verify(s, NOW).reason == Reason.SIGNED_OK
    assert v.verify(c, NOW).reason == Reason.REPLAY
    assert v.counts == {"signed_ok": 2, "replay": 1}


def test_unsigned_wrong_key_stale_and_allowlist():
    v = SignatureVerifier(KEY)
    assert v.verify(_unsigned(M.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)), NOW).reason == Reason.UNSIGNED
    assert v.verify(_cmd(_gcs(key=WRONG)), NOW).reason == Reason.BAD_SIGNATURE
    assert v.verify(_cmd(_gcs(now=NOW - 120)), NOW).reason == Reason.STALE_STREAM
    assert v.verify(_cmd(_gcs(now=NOW - 30)), NOW).reason == Reason.SIGNED_OK  # within the 1-minute window
    hb = _unsigned(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    radio = _unsigned(M.MAVLink_radio_status_message(200, 190, 100, 90, 80, 0, 0))
    assert v.verify(hb, NOW).reason == Reason.UNSIGNED_ALLOWED
    assert v.verify(radio, NOW).reason == Reason.UNSIGNED_ALLOWED
    bad_crc = bytearray(hb)
    bad_crc[-1] ^= 0xFF
    assert v.verify(bytes(bad_crc), NOW).reason == Reason.BAD_CRC


def test_forged_future_timestamp_does_not_block_the_genuine_sender():
    v = SignatureVerifier(KEY)
    mav = _gcs(link_id=2)
    assert v.verify(_cmd(mav, 1), NOW).accepted
    far = mavlink_timestamp(NOW) + 10 ** 9
    forged = sign_frame(_unsigned(M.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)), WRONG, 2, far)
    assert v.verify(forged, NOW).reason == Reason.BAD_SIGNATURE
    assert v.verify(_cmd(mav, 3), NOW).accepted, "the genuine stream must continue after a forgery"


def test_pymavlink_has_the_weaknesses_we_guard_against():
    """The reason this verifier exists: pymavlink's own check, fed the same frames, is fooled."""
    rx = M.MAVLink(None)
    rx.signing.secret_key = KEY
    mav = _gcs(link_id=2)
    assert [m.get_type() for m in rx.parse_buffer(_cmd(mav, 1)) or []] == ["COMMAND_LONG"]
    far = mavlink_timestamp(NOW) + 10 ** 9
    forged = sign_frame(_unsigned(M.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)), WRONG, 2, far)
    with pytest.raises(M.MAVError):
        rx.parse_buffer(forged)
    with pytest.raises(M.MAVError):  # the genuine next frame now looks like a replay to pymavlink
        rx.parse_buffer(_cmd(mav, 3))
    # an unknown message id with a garbage signature: pymavlink hands it up, ours drops it
    unknown = bytearray(_cmd(mav, 4))
    unknown[7:10] = (60000).to_bytes(3, "little")
    msgs = M.MAVLink(None).parse_buffer(bytes(unknown)) or []
    assert msgs and msgs[0].get_type().startswith("UNKNOWN")
    assert SignatureVerifier(KEY).verify(bytes(unknown), NOW).reason == Reason.UNKNOWN_MSGID


def test_verifier_rejections_are_logged(caplog):
    v = SignatureVerifier(KEY, name="vehicle1")
    with caplog.at_level(logging.WARNING, logger="comms.security.mavsign"):
        v.verify(_cmd(_gcs(key=WRONG)), NOW)
    assert "vehicle1" in caplog.text and "bad_signature" in caplog.text


def test_datagram_gate_keeps_only_accepted_frames():
    v = SignatureVerifier(KEY)
    mav = _gcs()
    good = _cmd(mav)
    bad = _cmd(_gcs(key=WRONG))
    out = v.gate_datagram(bad + good + b"\x00junk", NOW)
    assert out == good
    assert v.counts["bad_signature"] == 1 and v.counts["bad_magic"] == 1


def test_timestamp_store_survives_restart(tmp_path):
    store = TimestampStore(tmp_path / "ts")
    mav = _gcs()
    for _ in range(3):
        _cmd(mav)
    store.save(mav.signing.timestamp + 10 ** 8)  # a clock that was ahead last time
    mav2 = M.MAVLink(None, srcSystem=255, srcComponent=190)
    setup_signing(mav2, KEY, 1, NOW, store)
    assert mav2.signing.timestamp == mav.signing.timestamp + 10 ** 8 + 1


# -- fuzz ----------------------------------------------------------------------------------------

@pytest.fixture(autouse=True)
def _quiet_verifier():
    """The fuzz produces ~100k rejections: keep their log lines out of the test output."""
    lg = logging.getLogger("comms.security.mavsign")
    old = lg.level
    lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lg.setLevel(old)


def _forgeries(genuine: list[bytes], rng: np.random.Generator, ts_now: int) -> list[bytes]:
    out: list[bytes] = []
    g = genuine[int(rng.integers(len(genuine)))]
    out.append(bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)))
    flip = bytearray(g)
    for _ in range(int(rng.integers(1, 4))):
        i = int(rng.integers(len(flip)))
        flip[i] ^= 1 << int(rng.integers(8))
    out.append(bytes(flip))
    out.append(g[: int(rng.integers(0, len(g)))])
    out.append(g)  # replay of an already accepted frame
    unsigned = bytearray(g[:-13])
    unsigned[2] = 0
    out.append(bytes(unsigned))
    out.append(sign_frame(g, WRONG, g[-13], int(g[-12:-6][::-1].hex(), 16) + 1))
    out.append(sign_frame(g, WRONG, g[-13], ts_now + int(rng.integers(1, 10 ** 12))))  # forged future
    unk = bytearray(g[:-13])
    unk[2] = 0
    unk[7:10] = int(rng.integers(12000, 2 ** 24)).to_bytes(3, "little")
    out.append(bytes(unk))
    # the same frame with the flag cleared but the tail left: length/CRC mismatch
    tail = bytearray(g)
    tail[2] = 0
    out.append(bytes(tail))
    return out


def _run_fuzz(seed: int, rounds: int) -> int:
    rng = np.random.default_rng(seed)
    v = SignatureVerifier(KEY, name="fuzz")
    mav = _gcs(link_id=int(rng.integers(256)))
    genuine: list[bytes] = []
    n = 0
    for r in range(rounds):
        frame = _cmd(mav, r) if r % 2 else _setpoint(mav)
        verdict = v.verify(frame, NOW)
        assert verdict.accepted, f"genuine frame rejected: {verdict}"
        genuine.append(frame)
        n += 1
        for f in _forgeries(genuine, rng, mavlink_timestamp(NOW)):
            verdict = v.verify(f, NOW)
            n += 1
            assert not verdict.accepted, f"forged frame accepted: {verdict} {f.hex()}"
            for vd, _ in v.verify_datagram(f + f, NOW):
                assert not vd.accepted
                n += 1
    return n


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_fuzz_structured_forgeries(seed):
    assert _run_fuzz(seed, 25) > 25 * 9


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(min_size=0, max_size=300), prefix=st.sampled_from([b"", b"\xfd", b"\xfe", b"\xfd\x09\x01"]))
def test_fuzz_arbitrary_bytes_never_raise_or_pass(data, prefix):
    v = SignatureVerifier(KEY)
    for buf in (prefix + data,):
        verdict = v.verify(buf, NOW)
        # random bytes can form a valid unsigned HEARTBEAT/RADIO_STATUS only with a 1/65536 CRC hit
        assert not verdict.accepted or verdict.reason == Reason.UNSIGNED_ALLOWED


def test_fuzz_seeded_run_of_at_least_40k_frames():
    n = _run_fuzz(12345, 3000)
    assert n >= 40_000, n


def test_a_slow_sender_never_falls_behind_its_clock():
    """pymavlink adds 1 (10 us) per frame sent: a sender of a few hundred frames a second drifted
    985 s behind the wall clock in 16 min (found on a signed simulator), and a receiver started
    later rejected it as stale. With a clock, each frame gets max(last + 1, now)."""
    t = [NOW]
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    setup_signing(mav, KEY, 0, NOW, clock=lambda: t[0])
    stamps = []
    for _ in range(5):
        t[0] += 10.0  # ten seconds between frames: far more than 1 tick per frame
        stamps.append(mav.signing.timestamp)
        mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    assert stamps == [mavlink_timestamp(NOW + 10.0 * (i + 1)) for i in range(5)]
    # a burst within one clock tick still counts up by one per frame (no replayed timestamp)
    before = mav.signing.timestamp
    for _ in range(3):
        mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    assert mav.signing.timestamp == before + 3
    # and a receiver that starts now accepts the stream (not stale)
    assert SignatureVerifier(KEY).verify(_cmd(mav), t[0]).reason == Reason.SIGNED_OK
    # without a clock (the old behaviour) the same sender is 50 s behind and stale 10 s later
    old = M.MAVLink(None, srcSystem=1, srcComponent=1)
    setup_signing(old, KEY, 0, NOW)
    for _ in range(5):
        old.heartbeat_encode(6, 8, 0, 0, 0).pack(old)
    assert SignatureVerifier(KEY).verify(_cmd(old), NOW + 70.0).reason == Reason.STALE_STREAM
