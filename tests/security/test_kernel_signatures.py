"""Origin signatures of kernel blocks (field mode, ``comms.security.blocksign``): what an origin
signs, that relays keep it valid, that a block with any field changed or signed by another key does
not verify, the key directory's checks, and an in-process signed mission: it maps as the unsigned
one to the bit, and an agent whose peer relays made-up blocks of another origin joins none of them
while it still joins that origin's genuine relayed block."""
from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from comms.schema import DecodeLimits, KERNEL_SIG_BYTES, decode_kernel_stats
from comms.security import KeyMaterialError
from comms.security.blocksign import BlockSigning
from kernel_payloads import GRID, origin_blocks, payload, readings
from onboard.kernel_policy import block_from_msg
from security_fixtures import keydir, other_ca_keydir  # noqa: F401 (pytest fixtures)
from sim_vehicle.world import load_scenario

pytestmark = pytest.mark.timeout(300)
SWARM = "sigs"


@pytest.fixture(scope="module")
def blocks():
    sc = load_scenario()
    pos, val = readings(sc.field, (0.0, 100.0), seed=1, step=4)
    return origin_blocks(1, 3, 30.0, pos, val, sc.prior)


def _signed(signer: BlockSigning, b, nx=GRID.nx, ny=GRID.ny):
    return dataclasses.replace(b, sig=signer.sign(nx, ny, b))


def _through_the_wire(b, sender: int = 2):
    """The block as a receiver decodes it from ``sender``'s message (a relay when sender != origin)."""
    return block_from_msg(decode_kernel_stats(payload(sender, 1, 40.0, [b]), DecodeLimits()).blocks[0])


def test_a_signed_block_verifies_after_any_chain_of_relays_and_nowhere_else(keydir, blocks):
    a1 = BlockSigning.from_key_dir(keydir, SWARM, "agent1", "1-5")
    gcs = BlockSigning.from_key_dir(keydir, SWARM, "gcs", "1-5")
    for b in blocks:                                   # the coarse and the fine layer
        s = _signed(a1, b)
        assert len(s.sig) == KERNEL_SIG_BYTES and s.nbytes == b.nbytes + KERNEL_SIG_BYTES
        got = _through_the_wire(_through_the_wire(s, 2), 3)   # agent 2 relays, agent 3 relays on
        assert got.same(s) and got.sig == s.sig
        assert gcs.verify(GRID.nx, GRID.ny, got) and a1.verify(GRID.nx, GRID.ny, got)
        assert not gcs.verify(GRID.nx, GRID.ny, b)                                    # unsigned
        assert not gcs.verify(GRID.nx + 1, GRID.ny, got)                              # another grid
        assert not BlockSigning.from_key_dir(keydir, "other", "gcs", "1-5").verify(GRID.nx, GRID.ny, got)
        assert not BlockSigning.from_key_dir(keydir, SWARM, "gcs", "2-5").verify(GRID.nx, GRID.ny, got)


def test_a_changed_field_or_another_agents_key_does_not_verify(keydir, blocks):
    a1 = BlockSigning.from_key_dir(keydir, SWARM, "agent1", "1-5")
    a3 = BlockSigning.from_key_dir(keydir, SWARM, "agent3", "1-5")
    gcs = BlockSigning.from_key_dir(keydir, SWARM, "gcs", "1-5")
    coarse, fine = (_signed(a1, b) for b in blocks)
    om = coarse.omega.copy()
    om[0] = np.float16(float(om[0]) * 2 + 1)
    cov = np.ones(1, np.float32)
    changed = {
        "version": dataclasses.replace(coarse, version=coarse.version + 1, _key=None),
        "time": dataclasses.replace(coarse, t_s=coarse.t_s + 1.0, _key=None),
        "a cell's weight": dataclasses.replace(coarse, omega=om, _key=None),
        "the coverage": dataclasses.replace(coarse, cov_idx=np.zeros(1, np.uint16), cov=cov, _key=None),
        "the intercepts dropped": dataclasses.replace(coarse, ll=None, _key=None),
        "the layer": dataclasses.replace(fine, fine=False, _key=None),
        "a signature bit": dataclasses.replace(coarse, sig=bytes([coarse.sig[0] ^ 1]) + coarse.sig[1:]),
    }
    for what, b in changed.items():
        assert not gcs.verify(GRID.nx, GRID.ny, b), what
    # agent 3 cannot sign for origin 1, and its own signature of the bytes does not pass as origin 1's
    with pytest.raises(KeyMaterialError, match="cannot sign origin 1"):
        a3.sign(GRID.nx, GRID.ny, coarse)
    as3 = _signed(a3, dataclasses.replace(blocks[0], origin=3, _key=None))
    assert gcs.verify(GRID.nx, GRID.ny, as3)
    assert not gcs.verify(GRID.nx, GRID.ny, dataclasses.replace(as3, origin=1, _key=None))


def test_the_key_directory_is_checked_with_one_line_errors(keydir, other_ca_keydir, tmp_path):
    d = tmp_path / "k"
    shutil.copytree(keydir, d)
    (d / "agent4.pem").unlink()
    with pytest.raises(KeyMaterialError, match="agent4.pem: no such file.*roster's certificates"):
        BlockSigning.from_key_dir(d, SWARM, "gcs", "1-5")
    shutil.copy(other_ca_keydir / "agent2.pem", d / "agent4.pem")
    with pytest.raises(KeyMaterialError, match="agent4.pem: not issued by the swarm CA"):
        BlockSigning.from_key_dir(d, SWARM, "gcs", "1-5")
    shutil.copy(keydir / "agent3.pem", d / "agent4.pem")
    with pytest.raises(KeyMaterialError, match="agent4.pem: CN \\['agent3'\\] is not 'agent4'"):
        BlockSigning.from_key_dir(d, SWARM, "gcs", "1-5")
    shutil.copy(keydir / "agent4.pem", d / "agent4.pem")
    shutil.copy(keydir / "agent2.key", d / "agent1.key")
    with pytest.raises(KeyMaterialError, match="agent1.key does not belong to .*agent1.pem"):
        BlockSigning.from_key_dir(d, SWARM, "agent1", "1-5")
    with pytest.raises(KeyMaterialError, match="agent6 is not on the roster"):
        BlockSigning.from_key_dir(keydir, SWARM, "agent6", "1-5")
    assert BlockSigning.from_key_dir(keydir, SWARM, "gcs", "1-5").own_sysid is None


def test_a_signed_in_process_mission_maps_as_the_unsigned_one_and_joins_no_forgery(keydir):
    from experiments.fields import build_field
    from experiments.harness import MissionConfig, run_mission
    bf = build_field("compact")
    results, teams = {}, {}
    for name, opts in (("plain", {}), ("signed", {"kernel_keys_dir": str(keydir)})):
        mc = MissionConfig(method="d2oc-kernel", n_agents=3, steps=100, seed=3, eval_every_steps=0,
                           final_cell_m=4.0, options=opts)
        results[name] = run_mission(mc, bf.scenario,
                                    observer=lambda k, frames, team, name=name: teams.setdefault(name, team))
    plain, signed = results["plain"], results["signed"]
    assert signed.step_errors == 0 and signed.w2_map_final == plain.w2_map_final
    assert signed.extras["kernel_blocks_unverified"] == [0, 0, 0]
    # every signed message carries one 64-byte signature per block more than its unsigned twin
    assert all(s > p for s, p in zip(signed.extras["kernel_bytes_sent"], plain.extras["kernel_bytes_sent"]))
    pols = teams["signed"].plan.policies
    assert all(b.sig for p in pols for b in p.known.values())
    # agent 2, after the mission: agent 3 relays made-up blocks of origin 1 with a higher version
    p2 = pols[1]
    genuine = p2.known[1]
    a1 = BlockSigning.from_key_dir(keydir, "sim", "agent1", "1-3")
    a3 = BlockSigning.from_key_dir(keydir, "sim", "agent3", "1-3")
    om = genuine.omega.astype(np.float32) * 4 + 1
    newer = dataclasses.replace(genuine, version=genuine.version + 5, omega=om.astype(np.float16), sig=b"", _key=None)
    forged = [newer,                                                      # unsigned
              dataclasses.replace(newer, sig=genuine.sig),                # the old signature copied
              dataclasses.replace(newer, sig=a3.sign(GRID.nx, GRID.ny,    # signed by agent 3's key
                                                     dataclasses.replace(newer, origin=3, _key=None)))]
    here = (100.0, 100.0)
    before = p2.blocks_unverified
    for k, f in enumerate(forged):
        p2._keep(decode_kernel_stats(payload(3, 900 + k, 999.0, [f], pos_m=here), DecodeLimits()))
        p2._take(np.array(here))
        assert p2.known[1].same(genuine), k
    assert p2.blocks_unverified - before == 3
    ok = _signed(a1, dataclasses.replace(newer, sig=b""))                  # origin 1's own, relayed by 3
    p2._keep(decode_kernel_stats(payload(3, 910, 999.0, [ok], pos_m=here), DecodeLimits()))
    p2._take(np.array(here))
    assert p2.known[1].same(ok) and p2.blocks_unverified - before == 3
