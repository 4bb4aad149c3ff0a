"""Exact, double-count-free fusion of kernel maps: per-origin sufficient statistics in a
state-based CRDT.

Every agent keeps, per *origin* (the agent that took the readings), that origin's kernel statistics
and its coverage (the mass it consumed per cell), as a :class:`Block` stamped with the origin's
version (a counter only the origin advances). The team map is the sum over origins, each counted
once, however often and by whatever path its block arrived. :func:`join` keeps, per origin, the
block with the larger (version, content) key: a join-semilattice, so merging is commutative,
associative and idempotent, and a block relays through a chain of peers unchanged.

Blocks are quantized once, by their origin (:func:`make_block`): only cells with weight, a uint16
cell index, Ω, the mean and the variance as float16 (Ω saturates at 65 000; the blend's confidence
is 1 there long before), coverage as float32, and, with the local-linear estimator, the origin's
local-linear intercept per cell as float16 (``ll``): the team's measured mean is the Ω-weighted
mean of the origins' intercepts (an origin's position moments never leave it). Relays never
re-quantize. The bytes go through
``comms.schema.KernelStatsMsg``; :func:`pack` picks the blocks of one message under a byte budget.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping

import numpy as np

from .kernel import KernelGrid, KernelStats

__all__ = ["Block", "make_block", "block_stats", "block_coverage", "join", "admit", "pack", "block_bytes",
           "CELL_BYTES", "LL_BYTES", "COV_BYTES", "BLOCK_HEADER_BYTES"]

_F16_MAX = 65000.0
CELL_BYTES = 2 + 2 + 2 + 2
"""Bytes per read cell on the wire: index u16, Ω f16, mean f16, variance f16."""
LL_BYTES = 2
"""And with the local-linear intercept: f16."""
COV_BYTES = 2 + 4
"""Bytes per covered cell: index u16, consumed f32."""
BLOCK_HEADER_BYTES = 2 + 4 + 8 + 4 + 4 + 1
"""origin u16, version u32, t_s f64, cell count u32, coverage count u32, flags u8 (bit 0: the
intercepts follow, bit 1: a fine-layer block, bit 2: the origin's signature follows)."""


@dataclass(frozen=True, eq=False)
class Block:
    """One origin's state as quantized by the origin."""

    origin: int
    version: int
    t_s: float
    idx: np.ndarray
    """(n,) uint16 cell indices, ascending."""
    omega: np.ndarray
    """(n,) float16 Ω."""
    mean: np.ndarray
    """(n,) float16 weighted mean r (relative units, may be negative)."""
    var: np.ndarray
    """(n,) float16 weighted variance v ≥ 0."""
    cov_idx: np.ndarray
    """(m,) uint16 cell indices with coverage, ascending."""
    cov: np.ndarray
    """(m,) float32 coverage mass the origin consumed in the cell."""
    ll: np.ndarray | None = None
    """(n,) float16 the origin's local-linear intercept per cell, or None (local constant)."""
    fine: bool = False
    """A block of the fine layer (``kernel.fine_grid``; no coverage), kept apart from the coarse
    blocks: each layer is its own CRDT state."""
    sig: bytes = b""
    """Field mode: the origin's signature of the block (``comms.security.blocksign``), carried
    unchanged by every relay; empty otherwise. Not part of the block's identity."""
    _key: bytes | None = field(default=None, repr=False, compare=False)

    @property
    def nbytes(self) -> int:
        return block_bytes(len(self.idx), len(self.cov_idx), self.ll is not None) + len(self.sig)

    def content(self) -> bytes:
        """The block's bytes (its identity beyond (origin, version))."""
        k = self._key
        if k is None:
            k = b"".join(a.tobytes() for a in (self.idx, self.omega, self.mean, self.var,
                                                self.cov_idx, self.cov)) + np.float64(self.t_s).tobytes()
            if self.ll is not None:
                k += b"L" + self.ll.tobytes()
            if self.fine:
                k += b"F"
            object.__setattr__(self, "_key", k)
        return k

    def order_key(self) -> tuple[int, bytes]:
        return (int(self.version), self.content())

    def same(self, other: "Block") -> bool:
        return self.origin == other.origin and self.order_key() == other.order_key()


def block_bytes(n_cells: int, n_cov: int, has_ll: bool = False) -> int:
    return BLOCK_HEADER_BYTES + (CELL_BYTES + (LL_BYTES if has_ll else 0)) * n_cells + COV_BYTES * n_cov


def make_block(origin: int, version: int, t_s: float, st: KernelStats, coverage: np.ndarray | None,
               ll: np.ndarray | None = None, cells: np.ndarray | None = None, fine: bool = False) -> Block:
    """Quantize an origin's exact statistics and coverage (G,) into its block; with ``ll`` (G,),
    the origin's local-linear intercepts (``kernel.ll_intercept``), the block carries them. With
    ``cells`` (ascending indices) only those of the read cells go; ``fine``: a fine-layer block
    (``coverage`` None)."""
    read = np.flatnonzero(st.omega > 0)
    if cells is not None:
        read = np.intersect1d(read, np.asarray(cells, np.intp), assume_unique=True)
    if coverage is None:
        coverage = np.zeros(0)
    om = st.omega[read]
    r = st.s1[read] / om
    v = np.maximum(st.s2[read] / om - r * r, 0.0)
    cov_idx = np.flatnonzero(coverage > 0)
    if ll is not None:
        ll = np.clip(np.asarray(ll, float)[read], -_F16_MAX, _F16_MAX).astype(np.float16)
    return Block(int(origin), int(version), float(t_s), read.astype(np.uint16),
                 np.minimum(om, _F16_MAX).astype(np.float16),
                 np.clip(r, -_F16_MAX, _F16_MAX).astype(np.float16),
                 np.minimum(v, _F16_MAX).astype(np.float16),
                 cov_idx.astype(np.uint16), coverage[cov_idx].astype(np.float32), ll, bool(fine))


def block_stats(b: Block, g: KernelGrid) -> KernelStats:
    """The statistics a block stands for, on the full grid."""
    n = g.n_cells
    om = b.omega.astype(np.float64)
    r = b.mean.astype(np.float64)
    v = b.var.astype(np.float64)
    idx = b.idx.astype(np.intp)
    out = KernelStats(np.zeros(n), np.zeros(n), np.zeros(n))
    out.omega[idx] = om
    out.s1[idx] = om * r
    out.s2[idx] = om * (v + r * r)
    if b.ll is not None:
        out.sl = np.zeros(n)
        out.sl[idx] = om * b.ll.astype(np.float64)
    return out


def block_coverage(b: Block, g: KernelGrid) -> np.ndarray:
    out = np.zeros(g.n_cells)
    out[b.cov_idx.astype(np.intp)] = b.cov.astype(np.float64)
    return out


def join(a: Mapping[int, Block], b: Mapping[int, Block]) -> dict[int, Block]:
    """The CRDT merge: per origin, the block with the larger (version, content) key."""
    out = dict(a)
    for o, blk in b.items():
        cur = out.get(o)
        if cur is None or blk.order_key() > cur.order_key():
            out[o] = blk
    return out


def admit(blocks: Iterable[Block], states: Iterable[Mapping[int, Block]],
          check: Callable[[Block], bool] | None = None) -> tuple[dict[int, Block], int]:
    """The blocks of one message that would advance every one of ``states`` (their join) and pass
    ``check`` (None: every one), as a state to join; and how many that would have advanced it
    ``check`` refused. Only a block that would win the join is checked: an older or repeated one
    changes nothing, so it costs no check (in field mode ``check`` verifies the origin's
    signature). Each origin appears at most once in ``blocks`` (a decoded message holds each
    origin once per layer)."""
    states = list(states)
    out: dict[int, Block] = {}
    refused = 0
    for b in blocks:
        cur = [st[b.origin] for st in states if b.origin in st]
        if cur and not b.order_key() > max(c.order_key() for c in cur):
            continue
        if check is not None and not check(b):
            refused += 1
            continue
        out[b.origin] = b
    return out, refused


def pack(own: Block | None, known: Mapping[int, Block], last_sent: Mapping[int, int],
         budget_bytes: int, header_bytes: int) -> list[Block]:
    """The blocks of one message: our own first (always, even over budget), then the others that
    fit, those we relayed longest ago (``last_sent[origin]``: our message count then) first."""
    out: list[Block] = []
    used = header_bytes
    if own is not None:
        out.append(own)
        used += own.nbytes
    others = sorted((b for o, b in known.items() if own is None or o != own.origin),
                    key=lambda b: (last_sent.get(b.origin, -1), b.origin))
    for b in others:
        if used + b.nbytes <= budget_bytes:
            out.append(b)
            used += b.nbytes
    return out


def fold_blocks(blocks: Iterable[Block]) -> dict[int, Block]:
    """Join a sequence of blocks into a state."""
    state: dict[int, Block] = {}
    for b in blocks:
        state = join(state, {b.origin: b})
    return state
