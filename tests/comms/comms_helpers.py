"""Shared builders for the comms tests (imported as a plain module next to the tests)."""

from __future__ import annotations

import numpy as np

from comms.schema import SampleSetMsg


def make_sample_set(n: int = 300, a: int = 5, sender: int = 1, seq: int = 1, t: float = 1.0,
                    pos=(100.0, 100.0), seed: int = 0) -> SampleSetMsg:
    rng = np.random.default_rng(seed)
    w = rng.random(n) + 0.01
    w /= w.sum()
    return SampleSetMsg(
        sender_sysid=sender, seq=seq, sim_time_s=t, sender_pos_m=(float(pos[0]), float(pos[1])),
        positions_m=rng.random((n, 2)) * 200.0,
        mu=rng.normal(1.0, 0.5, n), var=rng.random(n), sigma_v=rng.random(n),
        n_obs=rng.integers(0, 50, n).astype(np.uint32), last_visit_s=rng.random(n) * 100.0 - 1.0,
        provenance=rng.integers(0, 6, n).astype(np.uint16), map_weights=w, consumed=rng.random((n, a)) * 1e-3,
    )
