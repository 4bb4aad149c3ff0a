"""D²OC on the kernel estimator (``--estimator kernel``): the policy an agent flies with the fused
kernel map instead of the paper's sample map.

- ``sense`` folds the frame into this agent's own (exact) kernel statistics and, every
  ``merge_period_steps``, publishes a ``comms.KernelStatsMsg`` on ``agent/<sysid>/kernel``: its own
  block (quantized once) plus relayed blocks of other origins, newest known per origin, under
  ``budget_bytes`` (``onboard.core.fusion.pack``);
- ``act`` joins the blocks received through the range gate (re-judged against our position now)
  into the per-origin CRDT state, sums the origins into the team statistics, and runs
  ``onboard.core.kernel_drive.kernel_step``. With the MLPs (``d2oc-ai-kernel``) it first builds
  the drive points' view (``kernel_drive.point_view``: each point's cell statistics, the time the
  team last read that cell): MLP-AdaptiveStd gives each point's virtual std as a share of its
  bound, and, when the estimator carries MLP-MeanVar (option ``kernel_meanvar``, off by default),
  MeanVar's μ of each unread point becomes the prior value of its cells in the blend;
- ``map`` reports the kernel map's mean quantized to N_s points (weighted Lloyd, warm-started from
  the drive's points), with the prior capped where the readings contradict it
  (``KernelConfig.prior_cap_z``) and, in the cells of highest mean, the shape of the fine layer
  (``KernelConfig.fine_cells``: half-size cells with their own kernel, whose blocks travel in the
  same message every ``fine_every_msgs`` merge periods and join in a CRDT state of their own).
  The cells and masses come from ``onboard.core.kernel_report.report_cells``, the one function the
  ground station also forms its fused map with (``groundstation.kernel_map``).

This is the agent's one exchange message (``shares_sample_sets`` False: the Mission publishes
no sample set). The mission's ``PeerExchange`` gives the range gate and keys, and each message
heard is recorded with ``PeerExchange.heard``: lockstep waits for these, and the emulated loss
drops them as it would a sample set. In field mode (``signing``) our blocks carry our signature
and another origin's block is joined only with a valid signature of that origin
(``comms.security.blocksign``, docs/SECURITY.md).
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, replace
from typing import Protocol, Sequence

import numpy as np

from comms import DecodeLimits, Inbox
from comms.schema import KernelBlockMsg, KernelStatsMsg, encode_kernel_stats

from .core import AgentState, AgentView, D2ocConfig, Estimator, Readings, RenewalStats, SampleSet
from .core.errors import ConfigError
from .core.fusion import Block, admit, block_coverage, join, make_block, pack
from .core.kernel import (KernelConfig, KernelStats, empty_stats, estimate, fine_children, fine_config,
                          fine_grid, fine_parent, fine_region, fold, fold_window, grid_for, ll_intercept,
                          prior_density)
from .core.kernel import warm as kernel_warm
from .core.kernel_report import report_cells, sum_blocks
from .core.kernel_drive import kernel_step, lloyd, nearest_point, point_view
from .policy import Move, Policy

__all__ = ["KernelExchangeConfig", "KernelD2ocPolicy", "block_from_msg", "block_to_msg"]

log = logging.getLogger(__name__)

_MSG_HEADER_BYTES = 38 + 6


@dataclass(frozen=True)
class KernelExchangeConfig:
    budget_bytes: int = 32768
    """Most bytes of one kernel message (own block always goes, even alone over budget)."""
    map_lloyd_iters: int = 10
    """Lloyd iterations of the reported map (warm-started from the drive's points)."""
    lloyd_every_steps: int = 5
    """The drive's points make one Lloyd move every this many steps (between, they stay)."""
    fine_every_msgs: int = 5
    """With the fine layer (``KernelConfig.fine_cells``), every this many merge periods the
    buffered readings are folded into it and the message also carries fine-layer blocks (our own
    and relayed ones, within the budget left)."""

    def __post_init__(self) -> None:
        if (self.budget_bytes < _MSG_HEADER_BYTES or self.map_lloyd_iters < 0 or self.lloyd_every_steps < 1
                or self.fine_every_msgs < 1):
            raise ConfigError(f"budget_bytes must be >= {_MSG_HEADER_BYTES}, map_lloyd_iters >= 0, "
                              "lloyd_every_steps >= 1 and fine_every_msgs >= 1")


def block_to_msg(b: Block) -> KernelBlockMsg:
    """The wire form of a block (``comms.schema.encode_kernel_stats`` encodes it)."""
    return KernelBlockMsg(b.origin, b.version, b.t_s, b.idx, b.omega, b.mean, b.var, b.cov_idx, b.cov, b.ll,
                          b.fine, b.sig)


def block_from_msg(m: KernelBlockMsg) -> Block:
    """A decoded wire block as the fusion's ``Block`` (the agents' and the ground station's one
    conversion)."""
    return Block(m.origin, m.version, m.t_s, m.idx, m.omega, m.mean, m.var, m.cov_idx, m.cov, m.ll, m.fine,
                 m.sig)


class BlockSigner(Protocol):
    """Field mode's origin signatures of kernel blocks (``comms.security.blocksign.BlockSigning``)."""

    def sign(self, nx: int, ny: int, block: Block) -> bytes: ...

    def verify(self, nx: int, ny: int, block: Block) -> bool: ...


class KernelD2ocPolicy(Policy):
    """D²OC driven by the fused kernel map of this agent's own and its peers' readings."""

    shares_sample_sets = False

    def __init__(self, kcfg: KernelConfig | None = None, xcfg: KernelExchangeConfig | None = None,
                 virtual: Estimator | None = None, signing: BlockSigner | None = None):
        """``virtual``: the MLPs on the drive's points (``onboard.estimators.kernel_virtual``):
        ``update_virtual`` gives each point's virtual std as a share of its bound
        (MLP-AdaptiveStd) and, when ``virtual`` carries MLP-MeanVar (its ``meanvar``),
        ``estimate`` gives an unread point's μ, which replaces the prior value of its cells in
        the blend: ``d2oc-ai-kernel``. None: neither (``d2oc-kernel``).

        ``signing`` (field mode, ``comms.security.blocksign.BlockSigning``): our blocks go out
        signed, and a block of another origin that would change our state is joined only if its
        origin's signature verifies (else it changes nothing and counts in
        ``kernel_blocks_unverified``). None: no signatures, as in-process."""
        kernel_warm()  # compile or load the kernel map's compiled fold now, not inside the first frame
        self.signing = signing
        self.blocks_unverified = 0
        self._unverified_logged: set[tuple[int, int]] = set()
        self.kcfg = kcfg or KernelConfig()
        self.xcfg = xcfg or KernelExchangeConfig()
        self.virtual = virtual
        self.meanvar_prior = getattr(virtual, "meanvar", None) is not None
        self._blend_prior: np.ndarray | None = None
        """The prior values the map blends with (MeanVar's where a point is unread), last step."""
        self._sigma_v_rel: np.ndarray | None = None
        self._last_read_s: np.ndarray | None = None
        """(G,) vehicle time each cell's team weight Ω last grew (−1: never read)."""
        self._omega_seen: np.ndarray | None = None
        self.exchange = None
        self._inbox: Inbox | None = None
        self._lock = threading.Lock()
        self._fresh: list[KernelStatsMsg] = []
        self.known: dict[int, Block] = {}
        self.known_fine: dict[int, Block] = {}
        """The fine layer's CRDT state (other origins), apart from the coarse one."""
        self._last_sent_fine: dict[int, int] = {}
        self._others: tuple[KernelStats, np.ndarray] | None = None
        self._last_sent: dict[int, int] = {}
        self._sent_msgs = 0
        self.bytes_sent = 0
        self.msgs_sent = 0
        self.msgs_taken = 0
        self._g = None
        self._prior: np.ndarray | None = None
        self._own: KernelStats | None = None
        self._own_cov: np.ndarray | None = None
        self._points: np.ndarray | None = None
        self._version = 0
        self._labels: np.ndarray | None = None
        self._sub = None

    # ------------------------------------------------------------------ setup
    def attach(self, exchange) -> None:
        self.exchange = exchange
        if exchange is None:
            return
        self._inbox = Inbox(exchange.limits, exchange.keys)
        self._sub = exchange.subscribe(exchange.keys.all_kernel(), self._on_payload)

    def _on_payload(self, key: str, payload: bytes) -> None:
        msg = self._inbox.receive(key, payload)
        if isinstance(msg, KernelStatsMsg) and msg.sender_sysid != self.exchange.sysid:
            self.exchange.heard(int(msg.sender_sysid), float(msg.sim_time_s), msg.sender_pos_m,
                                lambda: self._keep(msg))

    def _keep(self, msg: KernelStatsMsg) -> None:
        with self._lock:
            self._fresh.append(msg)

    def _init(self, samples: SampleSet, cfg: D2ocConfig) -> None:
        if self._g is not None:
            return
        g = grid_for(cfg.domain_m, self.kcfg.cell_m)
        self._g = g
        self._prior = prior_density(samples.pos_m, samples.map_w, g, self.kcfg, cfg.uniform_density)
        self._own = empty_stats(g)
        self._own_ll = np.zeros(g.n_cells)
        """Our own local-linear intercepts, refreshed on the cells each fold changes."""
        self._own_cov = np.zeros(g.n_cells)
        self._points = samples.pos_m.copy()
        self._sigma_v_rel = np.zeros(len(self._points))
        self._last_read_s = np.full(g.n_cells, -1.0)
        self._omega_seen = np.zeros(g.n_cells)
        self._fine = None
        if self.kcfg.fine_cells:
            if 4 * g.n_cells > 65535:
                raise ConfigError(f"the fine layer of a {g.nx}x{g.ny} grid exceeds 65535 cells (the wire's "
                                  "cell index): use a larger cell_m or fine_cells 0")
            fg = fine_grid(g)
            self._fine = (fg, fine_config(self.kcfg), fine_parent(g))
            self._own_f = empty_stats(fg)
            self._pending: list[tuple[np.ndarray, np.ndarray]] = []
            """Readings not yet folded into the fine layer (folded every ``fine_every_msgs`` merge
            periods, at fixed steps, so the fine blocks do not depend on when ``map`` is asked)."""

    # ------------------------------------------------------------------ the two calls
    def sense(self, agent: AgentState, samples: SampleSet, frame: Readings | None,
              cfg: D2ocConfig) -> tuple[SampleSet, RenewalStats]:
        self._init(samples, cfg)
        if frame is not None and len(frame.values):
            _, window = fold_window(self._own, self._g, self.kcfg, frame.positions_m,
                                    np.asarray(frame.values, float) / cfg.uniform_density)
            if self.kcfg.local_linear:
                self._own_ll[window] = ll_intercept(self._own, self.kcfg, window)
            if self._fine is not None:
                self._pending.append((np.asarray(frame.positions_m, float),
                                      np.asarray(frame.values, float) / cfg.uniform_density))
        if agent.step % cfg.merge_period_steps == 0:
            fine_now = self._fine is not None and self._fine_step(agent, cfg)
            if fine_now:
                self._fold_fine(self._own_f)
                self._pending = []
            if self.exchange is not None:
                self._publish(agent, cfg, fine_now)
        return samples, RenewalStats()

    def act(self, agent: AgentState, samples: SampleSet, frame: Readings | None,
            peers: Sequence[SampleSet], cfg: D2ocConfig) -> Move:
        self._init(samples, cfg)
        taken = self._take(agent.pos_m) if self.exchange is not None else []
        st, cov = self.team_stats()
        grew = st.omega > self._omega_seen
        self._last_read_s[grew] = agent.t_s
        self._omega_seen = st.omega
        km = estimate(st, self._prior, self.kcfg)
        loss = None
        if self.virtual is not None:
            view, labels = self._view(km, st, cfg)
            av = AgentView(agent.sysid, agent.pos_m, agent.vel_m_s, agent.t_s, agent.step)
            if self.meanvar_prior:
                # MLP-MeanVar's μ of each unread point becomes the prior value of its cells
                mu = np.maximum(np.asarray(self.virtual.estimate(view, av, cfg).mu, float), 0.0)
                prior = self._prior.copy()
                from_mlp = (view.n_obs == 0)[labels]
                prior[from_mlp] = mu[labels[from_mlp]]
                self._blend_prior = prior
                km = estimate(st, prior, self.kcfg)
            vu = self.virtual.update_virtual(view, av, cfg)
            self._sigma_v_rel = np.clip(np.asarray(vu.sigma_v, float), 0.0, 1.0)
            loss = vu.loss
        relabel = self._labels is None or agent.step % self.xcfg.lloyd_every_steps == 0
        r = kernel_step(agent, self._points, km, cov, self._g, cfg, self.kcfg,
                        sigma_v_rel=None if self.virtual is None else self._sigma_v_rel,
                        labels=None if relabel else self._labels)
        self._own_cov += r.coverage_added
        # between moves the points keep the partition they are the centroids of
        self._labels = r.labels
        self._points = r.points_m
        return Move(r.cmd_vel_m_s, r.agent, r.samples, RenewalStats(), loss, len(taken), tuple(taken))

    def _view(self, km, st: KernelStats, cfg: D2ocConfig) -> tuple[SampleSet, np.ndarray]:
        """The drive points as the MLPs see them (``kernel_drive.point_view``) and the partition of
        the cells under them."""
        g = self._g
        labels = self._labels if self._labels is not None else nearest_point(self._points, g.centres)
        cnt = np.bincount(labels, minlength=len(self._points))
        view = point_view(self._points, km, st.omega, self._last_read_s, g, cfg, self._sigma_v_rel,
                          area_m2=np.maximum(cnt, 0.25) * g.cell_area_m2)
        return view, labels

    def drive_view(self, cfg: D2ocConfig) -> SampleSet | None:
        """The MLPs' view of the drive points now, on the map blended with the prior map (what
        MLP-MeanVar reads when it flies here; ``experiments.train_meanvar --view kernel`` trains on
        it). None before the first step."""
        if self._g is None:
            return None
        st, _ = self.team_stats()
        return self._view(estimate(st, self._prior, self.kcfg), st, cfg)[0]

    def map(self, samples: SampleSet) -> tuple[np.ndarray, np.ndarray]:
        if self._g is None:
            return samples.pos_m.copy(), samples.map_w.copy()
        st, _ = self.team_stats()
        prior = self._prior if self._blend_prior is None else self._blend_prior
        fine = self.fine_stats() if self._fine is not None else None
        cells, mass = report_cells(st, fine, prior, self._g, self.kcfg)
        return lloyd(self._points, cells, mass, self.xcfg.map_lloyd_iters)

    # ------------------------------------------------------------------ the fine layer
    def _fold_fine(self, st: KernelStats) -> None:
        if self._pending:
            fg, fcfg, _ = self._fine
            fold(st, fg, fcfg, np.vstack([p for p, _ in self._pending]),
                 np.concatenate([v for _, v in self._pending]))

    def fine_stats(self) -> KernelStats:
        """The fine layer's team statistics: our own (with every reading so far, folded into a
        copy, so asking changes nothing) and the newest fine block of every other origin."""
        fg, fcfg, _ = self._fine
        own = self._own_f.copy()
        self._fold_fine(own)
        o = sum_blocks(self.known_fine.values(), fg)
        out = KernelStats(own.omega + o.omega, own.s1 + o.s1, own.s2 + o.s2)
        if fcfg.local_linear:
            out.sl = own.omega * ll_intercept(own, fcfg) + o.sl
        return out

    def counters(self) -> dict:
        return {"kernel_msgs_sent": self.msgs_sent, "kernel_bytes_sent": self.bytes_sent,
                "kernel_msgs_taken": self.msgs_taken, "kernel_origins_known": sorted(self.known),
                "kernel_blocks_unverified": self.blocks_unverified}

    # ------------------------------------------------------------------ fusion
    def team_stats(self) -> tuple[KernelStats, np.ndarray]:
        """Own exact statistics + every other origin's newest known block, each counted once; with
        the local-linear estimator ``sl`` sums each origin's Ω · intercept (a block without
        intercepts stands in with its weighted mean)."""
        if self._others is None:
            g = self._g
            c = np.zeros(g.n_cells)
            for b in self.known.values():
                c += block_coverage(b, g)
            self._others = (sum_blocks(self.known.values(), g), c)
        o, c = self._others
        own = self._own
        st = KernelStats(own.omega + o.omega, own.s1 + o.s1, own.s2 + o.s2)
        if self.kcfg.local_linear:
            st.sl = own.omega * self._own_ll + o.sl
        return st, self._own_cov + c

    def _take(self, own_pos_m) -> list[tuple[int, float, tuple[float, float]]]:
        """Join the messages heard since the last call that are in range of ``own_pos_m`` now;
        returns (sender, its vehicle time, its tagged position) of each one taken."""
        with self._lock:
            msgs, self._fresh = self._fresh, []
        me = self.exchange.sysid
        g = self._g
        incoming: dict[int, Block] = {}
        taken = []
        for m in msgs:
            if not self.exchange.gate.in_range(m.sender_pos_m, own_pos_m):
                continue
            if (m.nx, m.ny) != (g.nx, g.ny):
                log.warning("agent %d: kernel grid %dx%d from %d does not match ours %dx%d",
                            me, m.nx, m.ny, m.sender_sysid, g.nx, g.ny)
                continue
            taken.append((int(m.sender_sysid), float(m.sim_time_s),
                          (float(m.sender_pos_m[0]), float(m.sender_pos_m[1]))))
            self.msgs_taken += 1
            coarse = [block_from_msg(b) for b in m.blocks if b.origin != me and not b.fine]
            incoming = join(incoming, self._admit(m, coarse, (self.known, incoming)))
            if self._fine is not None:
                fine = [block_from_msg(b) for b in m.blocks if b.origin != me and b.fine]
                fine_in = self._admit(m, fine, (self.known_fine,))
                if fine_in:
                    self.known_fine = join(self.known_fine, fine_in)
        if incoming:
            new = join(self.known, incoming)
            if any(o not in self.known or not new[o].same(self.known[o]) for o in new):
                self.known = new
                self._others = None
        return taken

    def _admit(self, m: KernelStatsMsg, blocks: list[Block], states) -> dict[int, Block]:
        """The blocks of message ``m`` that would advance ``states``, with a valid origin signature
        in field mode (``fusion.admit``; a refused one is counted and logged once per sender and
        origin)."""
        if self.signing is None:
            return admit(blocks, states)[0]
        g = self._g
        refused: list[int] = []

        def check(b: Block) -> bool:
            ok = self.signing.verify(g.nx, g.ny, b)
            if not ok:
                refused.append(b.origin)
            return ok
        out, n_bad = admit(blocks, states, check)
        self.blocks_unverified += n_bad
        for o in refused:
            if (int(m.sender_sysid), o) not in self._unverified_logged:
                self._unverified_logged.add((int(m.sender_sysid), o))
                log.warning("agent %d: a kernel block of origin %d from agent %d has no valid signature of "
                            "its origin; it changes nothing (counted in kernel_blocks_unverified)",
                            self.exchange.sysid, o, m.sender_sysid)
        return out

    def _signed(self, b: Block) -> Block:
        if self.signing is None:
            return b
        return replace(b, sig=self.signing.sign(self._g.nx, self._g.ny, b))

    def own_block(self, agent: AgentState) -> Block:
        self._version += 1
        return self._signed(make_block(agent.sysid, self._version, agent.t_s, self._own, self._own_cov,
                                       self._own_ll if self.kcfg.local_linear else None))

    def own_fine_block(self, agent: AgentState) -> Block:
        """Our fine-layer block: our fine statistics on the children of the cells the team map
        refines now (``kernel.fine_region``), with our intercepts there."""
        fg, fcfg, _ = self._fine
        st, _ = self.team_stats()
        km = estimate(st, self._prior if self._blend_prior is None else self._blend_prior, self.kcfg)
        kids = fine_children(self._g, fine_region(st, km, self.kcfg))
        ll = None
        if fcfg.local_linear:
            ll = np.zeros(fg.n_cells)
            ll[kids] = ll_intercept(self._own_f, fcfg, kids)
        return self._signed(make_block(agent.sysid, self._version, agent.t_s, self._own_f, None, ll, cells=kids,
                                       fine=True))

    def _fine_step(self, agent: AgentState, cfg: D2ocConfig) -> bool:
        """Whether this merge step folds the buffered readings into the fine layer and sends fine
        blocks: every ``fine_every_msgs``-th merge period, from step 0."""
        return (agent.step // cfg.merge_period_steps) % self.xcfg.fine_every_msgs == 0

    def _publish(self, agent: AgentState, cfg: D2ocConfig, fine_now: bool = False) -> None:
        own = self.own_block(agent)
        blocks = pack(own, self.known, self._last_sent, self.xcfg.budget_bytes, _MSG_HEADER_BYTES)
        self._sent_msgs += 1
        for b in blocks:
            self._last_sent[b.origin] = self._sent_msgs
        if fine_now:
            used = _MSG_HEADER_BYTES + sum(b.nbytes for b in blocks)
            fine = pack(self.own_fine_block(agent), self.known_fine, self._last_sent_fine,
                        self.xcfg.budget_bytes - used, 0)
            for b in fine:
                self._last_sent_fine[b.origin] = self._sent_msgs
            blocks = blocks + fine
        msg = KernelStatsMsg(agent.sysid, self._sent_msgs, agent.t_s, (float(agent.pos_m[0]), float(agent.pos_m[1])),
                             self._g.nx, self._g.ny, tuple(block_to_msg(b) for b in blocks))
        payload = encode_kernel_stats(msg)
        self.exchange.gate.put(self.exchange.keys.kernel(agent.sysid), payload)
        self.bytes_sent += len(payload)
        self.msgs_sent += 1
