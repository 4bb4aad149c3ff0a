"""Per-origin kernel statistics as a state-based CRDT (onboard.core.fusion) and their wire codec."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from comms import DecodeLimits
from comms.errors import DecodeError, EncodeError
from comms.schema import (KernelBlockMsg, KernelStatsMsg, decode, decode_kernel_stats,
                          encode_kernel_stats)
from onboard.core import D2ocConfig
from onboard.core.fusion import (Block, admit, block_coverage, block_stats, fold_blocks, join, make_block,
                                 pack)
from onboard.core.kernel import (KernelConfig, empty_stats, estimate, fine_children, fine_config, fine_grid,
                                 fold, grid_for, ll_intercept)

CFG = D2ocConfig()
KC = KernelConfig()
G = grid_for(CFG.domain_m, KC.cell_m)


def _block(origin: int, version: int, seed: int, n_read: int = 40) -> Block:
    rng = np.random.default_rng([origin, version, seed])
    s = empty_stats(G)
    fold(s, G, KC, rng.uniform(0, 200, (n_read, 2)), rng.normal(1.0, 0.5, n_read))
    cov = np.zeros(G.n_cells)
    cov[rng.choice(G.n_cells, 5, replace=False)] = rng.uniform(0, 1e-3, 5)
    # origins 1-3 on the local-linear estimator (their blocks carry intercepts), 4 on the local constant
    return make_block(origin, version, 0.2 * version, s, cov, ll_intercept(s, KC) if origin < 4 else None)


blocks = st.builds(_block, st.integers(1, 4), st.integers(0, 3), st.integers(0, 2))
states = st.lists(blocks, max_size=5).map(fold_blocks)


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(a[o].same(b[o]) for o in a)


@settings(max_examples=40, deadline=None)
@given(states, states)
def test_join_is_commutative(a, b):
    assert _same(join(a, b), join(b, a))


@settings(max_examples=40, deadline=None)
@given(states, states, states)
def test_join_is_associative(a, b, c):
    assert _same(join(join(a, b), c), join(a, join(b, c)))


@settings(max_examples=40, deadline=None)
@given(states, states)
def test_join_is_idempotent_and_keeps_the_newest(a, b):
    ab = join(a, b)
    assert _same(join(ab, b), ab) and _same(join(ab, ab), ab)
    for o, blk in ab.items():
        assert blk.version == max(x[o].version for x in (a, b) if o in x)


def test_block_stands_for_its_statistics():
    rng = np.random.default_rng(3)
    s = empty_stats(G)
    fold(s, G, KC, rng.uniform(0, 200, (500, 2)), rng.normal(2.0, 0.3, 500))
    b = make_block(2, 7, 1.4, s, np.zeros(G.n_cells))
    back = block_stats(b, G)
    read = s.omega > 0
    np.testing.assert_array_equal(read, back.omega > 0)
    np.testing.assert_allclose(back.omega[read], s.omega[read], rtol=1e-3)  # float16
    np.testing.assert_allclose(back.s1[read] / back.omega[read], s.s1[read] / s.omega[read], rtol=2e-3)
    assert b.ll is None and back.sl is None and b.nbytes == 23 + 8 * int(read.sum())
    # with the local-linear estimator the block also carries the origin's intercepts (float16)
    bl = make_block(2, 7, 1.4, s, np.zeros(G.n_cells), ll_intercept(s, KC))
    assert bl.nbytes == 23 + 10 * int(read.sum())
    back = block_stats(bl, G)
    np.testing.assert_allclose(back.sl[read] / back.omega[read], ll_intercept(s, KC)[read], rtol=2e-3, atol=2e-3)
    # and the map of the block equals the map of the exact statistics to float16
    np.testing.assert_allclose(estimate(back, np.zeros(G.n_cells), KC).raw_mean,
                               estimate(s, np.zeros(G.n_cells), KC).raw_mean, rtol=2e-3, atol=2e-3)


def test_codec_round_trip_and_rejects_a_bad_body():
    bl = [_block(1, 3, 0), _block(4, 1, 1)]
    msg = KernelStatsMsg(2, 9, 12.0, (50.0, 60.0), G.nx, G.ny,
                         tuple(KernelBlockMsg(b.origin, b.version, b.t_s, b.idx, b.omega, b.mean,
                                              b.var, b.cov_idx, b.cov, b.ll) for b in bl))
    payload = encode_kernel_stats(msg)
    assert len(payload) == 38 + 6 + sum(b.nbytes for b in bl)
    lim = DecodeLimits()
    back = decode_kernel_stats(payload, lim)
    assert back.sender_sysid == 2 and (back.nx, back.ny) == (G.nx, G.ny)
    assert bl[0].ll is not None and bl[1].ll is None   # one block with intercepts, one without
    for b, m in zip(bl, back.blocks):
        assert Block(m.origin, m.version, m.t_s, m.idx, m.omega, m.mean, m.var, m.cov_idx, m.cov, m.ll).same(b)
    assert isinstance(decode(payload, lim), KernelStatsMsg)
    with pytest.raises(DecodeError):
        decode_kernel_stats(payload[:-3] + b"\x00\x00\x00\x00", lim)  # body length disagrees
    bad = bytearray(payload)
    bad[38 + 6 + 23: 38 + 6 + 25] = (65535).to_bytes(2, "little")  # a cell index off the grid
    with pytest.raises(DecodeError):
        decode_kernel_stats(bytes(bad), lim)
    for flags in (8, 2):   # flags are 0..7, and a fine-layer block (bit 1) carries no coverage
        bad = bytearray(payload)
        bad[38 + 6 + 22] = flags
        with pytest.raises(DecodeError, match="flags|coverage"):
            decode_kernel_stats(bytes(bad), lim)
    bad = bytearray(payload)
    bad[38 + 6 + 22] |= 4  # signed (bit 2), but no signature follows
    with pytest.raises(DecodeError, match="past the body|left over"):
        decode_kernel_stats(bytes(bad), lim)
    # with the origin's signature (field mode): 64 bytes more per block, back as they went
    sig = bytes(range(64))
    signed = KernelStatsMsg(2, 9, 12.0, (50.0, 60.0), G.nx, G.ny,
                            tuple(dataclasses.replace(m, sig=sig) for m in msg.blocks))
    sp = encode_kernel_stats(signed)
    assert len(sp) == len(payload) + 64 * len(bl)
    assert [m.sig for m in decode_kernel_stats(sp, lim).blocks] == [sig] * len(bl)
    assert [m.sig for m in back.blocks] == [b""] * len(bl)
    with pytest.raises(EncodeError, match="signature of 10 bytes"):
        encode_kernel_stats(dataclasses.replace(signed, blocks=(dataclasses.replace(msg.blocks[0], sig=b"x" * 10),)))


def _fine_block(origin: int, version: int, region: np.ndarray) -> Block:
    fg, fc = fine_grid(G), fine_config(KC)
    rng = np.random.default_rng([origin, version])
    s = empty_stats(fg)
    fold(s, fg, fc, rng.uniform(0, 200, (4000, 2)), rng.normal(1.0, 0.5, 4000))
    kids = fine_children(G, region)
    return make_block(origin, version, 0.2 * version, s, None, ll_intercept(s, fc), cells=kids, fine=True)


def test_fine_layer_blocks_round_trip_apart_from_the_coarse_ones():
    region = np.array([0, 5, 100, G.n_cells - 1])
    fb = _fine_block(1, 3, region)
    kids = fine_children(G, region)
    assert fb.fine and fb.cov_idx.size == 0 and set(fb.idx.tolist()) <= set(kids.tolist())
    assert int(fb.idx.max()) >= G.n_cells  # indices of the fine grid, beyond the coarse one's
    assert not fb.same(make_block(1, 3, fb.t_s, block_stats(fb, fine_grid(G)), None, None,
                                  cells=kids))  # a coarse block of the same cells is another block
    bl = [_block(1, 3, 0), fb]  # one origin in both layers
    msg = KernelStatsMsg(2, 9, 12.0, (50.0, 60.0), G.nx, G.ny,
                         tuple(KernelBlockMsg(b.origin, b.version, b.t_s, b.idx, b.omega, b.mean, b.var,
                                              b.cov_idx, b.cov, b.ll, b.fine) for b in bl))
    payload = encode_kernel_stats(msg)
    assert len(payload) == 38 + 6 + sum(b.nbytes for b in bl)
    back = decode_kernel_stats(payload, DecodeLimits())
    assert [m.fine for m in back.blocks] == [False, True]
    for b, m in zip(bl, back.blocks):
        assert Block(m.origin, m.version, m.t_s, m.idx, m.omega, m.mean, m.var, m.cov_idx, m.cov, m.ll,
                     m.fine).same(b)
    # a fine index must lie on the fine grid (4x the coarse cells), and a fine block in a message
    # of a coarse grid a quarter the size is off it
    small = KernelStatsMsg(2, 9, 12.0, (50.0, 60.0), G.nx, G.ny // 4, msg.blocks[1:])
    with pytest.raises(DecodeError, match="not ascending within the grid"):
        decode_kernel_stats(encode_kernel_stats(small), DecodeLimits())
    # the same origin twice in one layer is refused, as before
    twice = KernelStatsMsg(2, 9, 12.0, (50.0, 60.0), G.nx, G.ny, msg.blocks[1:] * 2)
    with pytest.raises(DecodeError, match="repeated"):
        decode_kernel_stats(encode_kernel_stats(twice), DecodeLimits())
    with pytest.raises(EncodeError, match="no coverage"):
        encode_kernel_stats(KernelStatsMsg(2, 9, 12.0, (50.0, 60.0), G.nx, G.ny, (
            KernelBlockMsg(1, 1, 0.0, fb.idx[:0], fb.omega[:0], fb.mean[:0], fb.var[:0],
                           np.array([3], np.uint16), np.array([1.0], np.float32), None, True),)))


def test_pack_respects_the_budget_and_rotates_relays():
    own = _block(1, 5, 0)
    known = {o: _block(o, 2, 0) for o in (2, 3, 4, 5)}
    size = own.nbytes + 2 * max(b.nbytes for b in known.values()) + 44
    sent: dict[int, int] = {}
    seen = set()
    for k in range(1, 5):
        out = pack(own, known, sent, size, 44)
        assert out[0] is own and 44 + sum(b.nbytes for b in out) <= size
        assert len(out) >= 3  # two relays always fit
        for b in out:
            sent[b.origin] = k
        seen |= {b.origin for b in out[1:]}
    assert seen == {2, 3, 4, 5}  # every origin gets relayed within a few messages
    assert pack(own, known, {}, 44, 44) == [own]  # own always goes, even over budget


def test_relay_through_a_chain_of_peers_counts_every_origin_once():
    """Agents 1-2-3-4-5 in a line, each in range of its neighbours only. After enough exchange
    rounds every agent's team statistics are the exact sum of the five origins' blocks, however
    many times a block passed by."""
    own = {a: _block(a, 1, 9, n_read=30) for a in range(1, 6)}
    state = {a: {a: own[a]} for a in own}
    for _ in range(6):
        msgs = {a: dict(state[a]) for a in state}  # everyone sends what it knows (no budget here)
        for a in state:
            for nb in (a - 1, a + 1):
                if nb in msgs:
                    state[a] = join(state[a], msgs[nb])
    want_om = sum(block_stats(b, G).omega for b in own.values())
    want_cov = sum(block_coverage(b, G) for b in own.values())
    for a, s in state.items():
        assert set(s) == {1, 2, 3, 4, 5}
        got = sum(block_stats(b, G).omega for b in s.values())
        np.testing.assert_array_equal(got, want_om)
        np.testing.assert_array_equal(sum(block_coverage(b, G) for b in s.values()), want_cov)
    # a newer block of origin 1 replaces the old one everywhere, not on top of it
    newer = _block(1, 2, 9, n_read=30)
    state[1] = join(state[1], {1: newer})
    for _ in range(6):
        msgs = {a: dict(state[a]) for a in state}
        for a in state:
            for nb in (a - 1, a + 1):
                if nb in msgs:
                    state[a] = join(state[a], msgs[nb])
    assert all(s[1].same(newer) for s in state.values())


def test_admit_checks_only_the_blocks_that_would_advance_the_state_and_counts_the_refused():
    old, new, other = _block(1, 2, 0), _block(1, 5, 0), _block(3, 1, 1)
    state = {1: old}
    checked = []

    def check(b):
        checked.append((b.origin, b.version))
        return b.origin != 3
    got, refused = admit([_block(1, 1, 0), old, new, other], (state,), check)
    assert checked == [(1, 5), (3, 1)]           # older and repeated blocks of origin 1 unchecked
    assert set(got) == {1} and got[1] is new and refused == 1
    assert admit([new, other], (state, {1: new}))[0] == {3: other}   # advancing over every state
    # without a check, the admitted blocks joined give what joining every block gives
    everything = [_block(1, 1, 0), old, new, other]
    assert all(join(state, admit(everything, (state,))[0])[o].same(join(state, fold_blocks(everything))[o])
               for o in (1, 3))
