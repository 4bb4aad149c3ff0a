"""Codec round trips (property based) and every validation rule of the decoders."""

from __future__ import annotations

import dataclasses
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comms.errors import DecodeError, DropReason, EncodeError
from comms.schema import (HEADER_SIZE, AgentStatusMsg, CommandCode, DecodeLimits, FlightState,
                          MsgType, OperatorCommandMsg, SampleSetMsg, decode, decode_sample_set,
                          encode, encode_sample_set, peek_header)
from comms_helpers import make_sample_set

LIM = DecodeLimits()
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
nonneg = st.floats(0.0, 1e6, allow_nan=False, allow_infinity=False)


def assert_sets_equal(a: SampleSetMsg, b: SampleSetMsg) -> None:
    assert (a.sender_sysid, a.seq, a.sim_time_s, a.sender_pos_m) == (b.sender_sysid, b.seq, b.sim_time_s, b.sender_pos_m)
    for f in ("positions_m", "mu", "var", "sigma_v", "n_obs", "last_visit_s", "provenance", "map_weights", "consumed"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape, f
        assert np.array_equal(np.asarray(x, dtype=y.dtype), y), f


@st.composite
def sample_sets(draw):
    n = draw(st.integers(1, 40))
    a = draw(st.integers(0, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    raw_w = rng.random(n) + draw(st.floats(1e-9, 1.0))
    return SampleSetMsg(
        sender_sysid=draw(st.integers(1, 65535)), seq=draw(st.integers(0, 2**32 - 1)),
        sim_time_s=draw(nonneg), sender_pos_m=(draw(st.floats(-50, 250)), draw(st.floats(-50, 250))),
        positions_m=rng.uniform(-50, 250, (n, 2)), mu=rng.normal(0, draw(st.floats(0, 1e3)), n),
        var=rng.random(n) * draw(nonneg), sigma_v=rng.random(n), n_obs=rng.integers(0, 2**32, n, dtype=np.uint64),
        last_visit_s=rng.uniform(-1, 1e4, n), provenance=rng.integers(0, 2**16, n),
        map_weights=raw_w / raw_w.sum(), consumed=rng.random((n, a)),
    )


@settings(max_examples=150, deadline=None)
@given(sample_sets())
def test_sample_set_round_trip(msg):
    payload = encode_sample_set(msg)
    assert len(payload) == HEADER_SIZE + peek_header(payload).body_len
    assert_sets_equal(msg, decode_sample_set(payload, LIM))


@settings(max_examples=150, deadline=None)
@given(sender=st.integers(1, 65535), seq=st.integers(0, 2**32 - 1), t=nonneg, x=st.floats(-50, 250),
       y=st.floats(-50, 250), z=finite, vx=finite, vy=finite, state=st.sampled_from(list(FlightState)),
       ints=st.lists(st.integers(0, 2**32 - 1), min_size=5, max_size=5), peers=st.integers(0, 65535),
       loss=st.one_of(st.just(math.nan), nonneg),
       est=st.lists(st.tuples(st.from_regex(r"[a-z][a-z0-9_]{0,31}", fullmatch=True), finite), max_size=5))
def test_status_round_trip(sender, seq, t, x, y, z, vx, vy, state, ints, peers, loss, est):
    msg = AgentStatusMsg(sender, seq, t, (x, y), z, (vx, vy), state, *ints[:3], peers, *ints[3:], loss, tuple(est))
    out = decode(encode(msg), LIM)
    assert isinstance(out, AgentStatusMsg)
    if math.isnan(loss):
        assert math.isnan(out.mlp_loss)
        out = dataclasses.replace(out, mlp_loss=msg.mlp_loss)
        msg = dataclasses.replace(msg, mlp_loss=out.mlp_loss)
        assert math.isnan(out.mlp_loss) and math.isnan(msg.mlp_loss)
        assert dataclasses.astuple(out)[:13] == dataclasses.astuple(msg)[:13] and out.estimates == msg.estimates
    else:
        assert out == msg


@settings(max_examples=100, deadline=None)
@given(sender=st.integers(0, 65535), seq=st.integers(0, 2**32 - 1), t=nonneg,
       code=st.sampled_from(list(CommandCode)), target=st.integers(0, 65535),
       issuer=st.text(st.characters(codec="utf-8", categories=("L", "N", "P", "Zs")), max_size=16).filter(str.isprintable))
def test_command_round_trip(sender, seq, t, code, target, issuer):
    msg = OperatorCommandMsg(sender, seq, t, code, target, issuer)
    assert decode(encode(msg), LIM) == msg


def test_nan_loss_is_a_flag_not_a_nan_on_the_wire():
    payload = encode(AgentStatusMsg(2, 1, 0.0, (0.0, 0.0)))
    body = payload[HEADER_SIZE:]
    assert not any(math.isnan(v) for (v,) in struct.iter_unpack("<d", body[: len(body) // 8 * 8]))


# ---------------------------------------------------------------------------------- drops

def mutate_array(msg: SampleSetMsg, field: str, index, value) -> bytes:
    arr = np.array(getattr(msg, field), copy=True)
    arr[index] = value
    return encode_sample_set(dataclasses.replace(msg, **{field: arr}), validate=False)


@pytest.mark.parametrize("field,index,value,reason", [
    ("mu", 3, np.nan, DropReason.NOT_FINITE),
    ("positions_m", (0, 1), np.inf, DropReason.NOT_FINITE),
    ("var", 5, -1e-3, DropReason.NEGATIVE),
    ("sigma_v", 0, -0.5, DropReason.NEGATIVE),
    ("consumed", (2, 1), -1e-9, DropReason.NEGATIVE),
    ("last_visit_s", 1, -2.0, DropReason.NEGATIVE),
    ("map_weights", 0, -1e-4, DropReason.NEGATIVE),
    ("map_weights", 0, 0.5, DropReason.WEIGHTS_SUM),
    ("positions_m", (4, 0), 260.0, DropReason.OUT_OF_DOMAIN),
    ("positions_m", (4, 1), -50.5, DropReason.OUT_OF_DOMAIN),
])
def test_value_rules_drop(field, index, value, reason):
    payload = mutate_array(make_sample_set(n=20), field, index, value)
    with pytest.raises(DecodeError) as ei:
        decode_sample_set(payload, LIM)
    assert ei.value.reason is reason


def test_weights_tolerance_is_1e_6():
    msg = make_sample_set(n=10)
    ok = msg.map_weights.copy()
    ok[0] += 5e-7
    decode_sample_set(encode_sample_set(dataclasses.replace(msg, map_weights=ok), validate=False), LIM)
    bad = msg.map_weights.copy()
    bad[0] += 2e-6
    with pytest.raises(DecodeError, match="weights_sum"):
        decode_sample_set(encode_sample_set(dataclasses.replace(msg, map_weights=bad), validate=False), LIM)


def test_encode_validates():
    msg = make_sample_set(n=10)
    with pytest.raises(EncodeError):
        encode_sample_set(dataclasses.replace(msg, mu=np.full(10, np.nan)))
    with pytest.raises(EncodeError):
        encode_sample_set(dataclasses.replace(msg, mu=np.zeros(9)))
    with pytest.raises(EncodeError):
        encode_sample_set(dataclasses.replace(msg, positions_m=np.zeros((10, 3))))
    with pytest.raises(EncodeError):
        encode(AgentStatusMsg(1, 1, 0.0, (0.0, 0.0), z_m=math.inf))
    with pytest.raises(EncodeError):
        encode(AgentStatusMsg(1, 1, -1.0, (0.0, 0.0)))
    with pytest.raises(EncodeError):
        encode(OperatorCommandMsg(255, 1, 0.0, 99))  # type: ignore[arg-type]


def header_fields(payload: bytes) -> list:
    return list(struct.unpack_from("<2sBBHIdddI", payload, 0))


def with_header(payload: bytes, **changes) -> bytes:
    names = ["magic", "version", "type", "sender", "seq", "t", "x", "y", "blen"]
    vals = header_fields(payload)
    for k, v in changes.items():
        vals[names.index(k)] = v
    return struct.pack("<2sBBHIdddI", *vals) + payload[HEADER_SIZE:]


@pytest.mark.parametrize("changes,reason", [
    (dict(magic=b"XX"), DropReason.BAD_MAGIC),
    (dict(version=2), DropReason.BAD_VERSION),
    (dict(version=0), DropReason.BAD_VERSION),
    (dict(type=9), DropReason.BAD_TYPE),
    (dict(t=math.nan), DropReason.NOT_FINITE),
    (dict(t=-1.0), DropReason.NOT_FINITE),
    (dict(x=math.inf), DropReason.NOT_FINITE),
    (dict(x=1000.0), DropReason.OUT_OF_DOMAIN),
    (dict(sender=0), DropReason.BAD_SENDER),
    (dict(blen=5), DropReason.BAD_LENGTH),
    (dict(blen=10**8), DropReason.TRUNCATED),
])
def test_header_rules_drop(changes, reason):
    payload = with_header(encode_sample_set(make_sample_set(n=8)), **changes)
    with pytest.raises(DecodeError) as ei:
        decode(payload, LIM)
    assert ei.value.reason is reason


def test_sizes_and_counts():
    payload = encode_sample_set(make_sample_set(n=50, a=5))
    with pytest.raises(DecodeError) as ei:
        decode(payload, DecodeLimits(max_payload_bytes=len(payload) - 1))
    assert ei.value.reason is DropReason.TOO_LARGE
    with pytest.raises(DecodeError) as ei:
        decode(payload, DecodeLimits(max_samples=49))
    assert ei.value.reason is DropReason.TOO_MANY_SAMPLES
    with pytest.raises(DecodeError) as ei:
        decode(payload, DecodeLimits(max_agents=4))
    assert ei.value.reason is DropReason.TOO_MANY_AGENTS
    for cut in (0, 1, HEADER_SIZE - 1, HEADER_SIZE, len(payload) - 1):
        with pytest.raises(DecodeError):
            decode(payload[:cut], LIM)
    with pytest.raises(DecodeError):
        decode(payload + b"\0", LIM)
    # a body whose counts lie about N
    body = bytearray(payload)
    struct.pack_into("<I", body, HEADER_SIZE, 51)
    with pytest.raises(DecodeError) as ei:
        decode(bytes(body), LIM)
    assert ei.value.reason is DropReason.BAD_LENGTH


def test_expected_type_and_non_bytes():
    payload = encode(AgentStatusMsg(1, 1, 0.0, (5.0, 5.0)))
    with pytest.raises(DecodeError) as ei:
        decode_sample_set(payload, LIM)
    assert ei.value.reason is DropReason.BAD_TYPE
    with pytest.raises(DecodeError):
        decode("not bytes", LIM)  # type: ignore[arg-type]
    assert peek_header(payload).msg_type == MsgType.STATUS


def test_status_and_command_field_rules():
    st_payload = bytearray(encode(AgentStatusMsg(1, 1, 0.0, (5.0, 5.0), flight_state=FlightState.HOLD)))
    st_payload[HEADER_SIZE + 24] = 200  # flight state code
    with pytest.raises(DecodeError, match="bad_field"):
        decode(bytes(st_payload), LIM)
    cmd = bytearray(encode(OperatorCommandMsg(255, 1, 0.0, CommandCode.HOLD, 2, "op")))
    cmd[HEADER_SIZE] = 77
    with pytest.raises(DecodeError, match="bad_field"):
        decode(bytes(cmd), LIM)


def test_decoded_arrays_do_not_alias_the_payload():
    payload = bytearray(encode_sample_set(make_sample_set(n=5)))
    msg = decode_sample_set(bytes(payload), LIM)
    assert msg.mu.flags.writeable and not np.shares_memory(msg.mu, np.frombuffer(bytes(payload), np.uint8))
    before = msg.var.copy()
    msg.mu[:] = 7.0  # fields do not overlap each other
    assert np.array_equal(msg.var, before)


# ---------------------------------------------------------------------------------- fuzz

_VALID = encode_sample_set(make_sample_set(n=12, a=3, sender=2, seq=5))


@settings(max_examples=400, deadline=None)
@given(data=st.one_of(
    st.binary(max_size=600),
    st.tuples(st.integers(0, len(_VALID) - 1), st.integers(0, 255)).map(
        lambda t: _VALID[: t[0]] + bytes([_VALID[t[0]] ^ (t[1] or 1)]) + _VALID[t[0] + 1:]),
    st.integers(0, len(_VALID)).map(lambda n: _VALID[:n]),
))
def test_decoder_only_ever_raises_decode_error(data):
    from comms.inbox import Inbox
    from comms.keys import Keys

    try:
        decode(data, LIM)
    except DecodeError as exc:
        assert isinstance(exc.reason, DropReason)
    inbox = Inbox(LIM, Keys("sim"))
    out = inbox.receive(Keys("sim").samples(2), data)
    assert (out is None) == (inbox.drops.total == 1)
