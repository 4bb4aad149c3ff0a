"""``lawnmower-gp``: the classic survey pipeline — lawnmower readings pooled at the ground, a
Gaussian-process regression (scikit-learn) of the concentration, the regression mean as the map.

Readings (relative units: density / uniform density) are binned on a ``bin_m`` grid (mean per
cell, so the training set stays small and the noise of a bin is averaged down); at most
``max_train`` bins (seeded subsample) train a GP with kernel C·RBF + White (hyperparameters fitted
by marginal likelihood on a ``max_tune`` subsample, zero prior mean, so unobserved ground reverts to zero concentration).
The posterior mean on a ``grid_m`` grid, clipped at 0, is the density; it is quantized to N_s
weighted points by weighted Lloyd (the map form every method reports). The fit runs when the map
is asked for (at evaluations and at the end), only if readings arrived since the last fit; its
time is reported as ``offstep_wall_s``. Every agent reports the same pooled map.
"""
from __future__ import annotations

import time

import numpy as np

from ..team import TeamPlan
from ._common import MotionPolicy
from ._quantize import quantize
from .lawnmower import LawnmowerMotion

__all__ = ["GpMapper", "LawnmowerGpPolicy", "lawnmower_gp_plan"]


class GpMapper:
    """Pooled readings → GP posterior mean density → N_s weighted points."""

    def __init__(self, domain_m, uniform_density: float, rng: np.random.Generator, n_points: int = 300,
                 bin_m: float = 4.0, grid_m: float = 2.0, max_train: int = 800,
                 max_tune: int = 250):
        self.domain_m = tuple(domain_m)
        self.unif = float(uniform_density)
        self.rng = rng
        self.n_points = n_points
        self.bin_m = bin_m
        self.grid_m = grid_m
        self.max_train = max_train
        self.max_tune = max_tune
        x0, x1, y0, y1 = self.domain_m
        self.nx = max(1, int(round((x1 - x0) / bin_m)))
        self.ny = max(1, int(round((y1 - y0) / bin_m)))
        self.sum = np.zeros(self.nx * self.ny)
        self.cnt = np.zeros(self.nx * self.ny)
        self.dirty = False
        self.gp = None
        self.wall_s = 0.0
        gx = x0 + (np.arange(int(round((x1 - x0) / grid_m))) + 0.5) * grid_m
        gy = y0 + (np.arange(int(round((y1 - y0) / grid_m))) + 0.5) * grid_m
        mx, my = np.meshgrid(gx, gy)
        self.grid = np.column_stack([mx.ravel(), my.ravel()])
        self._map: tuple[np.ndarray, np.ndarray] | None = None

    def add(self, positions_m: np.ndarray, values: np.ndarray) -> None:
        p = np.asarray(positions_m, float).reshape(-1, 2)
        v = np.asarray(values, float).ravel() / self.unif
        x0, x1, y0, y1 = self.domain_m
        ok = np.isfinite(v) & np.all(np.isfinite(p), axis=1)
        ok &= (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
        p, v = p[ok], v[ok]
        if not len(v):
            return
        cx = np.clip(((p[:, 0] - x0) / self.bin_m).astype(int), 0, self.nx - 1)
        cy = np.clip(((p[:, 1] - y0) / self.bin_m).astype(int), 0, self.ny - 1)
        idx = cy * self.nx + cx
        np.add.at(self.sum, idx, v)
        np.add.at(self.cnt, idx, 1.0)
        self.dirty = True

    def training_set(self) -> tuple[np.ndarray, np.ndarray]:
        """(bin centres, bin mean readings) of the bins that hold readings (subsampled)."""
        hit = np.flatnonzero(self.cnt > 0)
        if len(hit) > self.max_train:
            hit = np.sort(self.rng.choice(hit, size=self.max_train, replace=False))
        x0, _, y0, _ = self.domain_m
        cx, cy = hit % self.nx, hit // self.nx
        X = np.column_stack([x0 + (cx + 0.5) * self.bin_m, y0 + (cy + 0.5) * self.bin_m])
        return X, self.sum[hit] / self.cnt[hit]

    def fit(self) -> None:
        """Hyperparameters by marginal likelihood on a ``max_tune`` subsample (the optimizer is
        the costly part), then the posterior on up to ``max_train`` bins with them fixed."""
        # scikit-learn loads on the first fit, not at import (start-up time of every harness run)
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
        t0 = time.perf_counter()
        X, y = self.training_set()
        kernel = (ConstantKernel(1.0, (1e-3, 1e5)) * RBF(10.0, (2.0, 80.0))
                  + WhiteKernel(0.05, (1e-3, 1e2)))
        sub = np.arange(len(y))
        if len(y) > self.max_tune:
            sub = np.sort(self.rng.choice(len(y), size=self.max_tune, replace=False))
        tuner = GaussianProcessRegressor(kernel=kernel, normalize_y=False, n_restarts_optimizer=0)
        tuner.fit(X[sub], y[sub])
        gp = GaussianProcessRegressor(kernel=tuner.kernel_, normalize_y=False, optimizer=None)
        gp.fit(X, y)
        self.gp = gp
        self.dirty = False
        self._map = None
        self.wall_s += time.perf_counter() - t0

    def predict(self, points_m: np.ndarray) -> np.ndarray:
        """Posterior mean (relative units) at points; requires a fit."""
        return self.gp.predict(np.asarray(points_m, float).reshape(-1, 2))

    def density_map(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The current map, or None before any reading arrived."""
        if self.dirty:
            self.fit()
        if self.gp is None:
            return None
        if self._map is None:
            t0 = time.perf_counter()
            mean = np.clip(self.predict(self.grid), 0.0, None)
            if not mean.sum() > 0:
                mean = np.ones(len(self.grid))
            self._map = quantize(self.grid, mean, self.n_points, self.rng)
            self.wall_s += time.perf_counter() - t0
        return self._map


class LawnmowerGpPolicy(MotionPolicy):
    """Agent i flies its lawnmower strip and hands its readings to the team's pooled mapper;
    its map is the pooled GP map (the prior before any reading)."""

    def __init__(self, motion: LawnmowerMotion, i: int, mapper: GpMapper, prior):
        self.motion = motion
        self.i = i
        self.mapper = mapper
        self.prior = prior

    def sense(self, agent, samples, frame, cfg):
        if frame is not None and len(frame.values):
            self.mapper.add(frame.positions_m, frame.values)
        return super().sense(agent, samples, frame, cfg)

    def velocity(self, agent, samples, cfg):
        return self.motion.velocity(self.i, agent.pos_m)

    def map(self, samples):
        m = self.mapper.density_map()
        return self.prior if m is None else m


def lawnmower_gp_plan(ctx) -> TeamPlan:
    cfg = ctx.cfg
    n = len(ctx.start_positions_m)
    motion = LawnmowerMotion(cfg, ctx.start_positions_m, ctx.options.get("track_spacing_m"))
    mapper = GpMapper(cfg.domain_m, cfg.uniform_density, np.random.default_rng([ctx.seed, 21]),
                      n_points=cfg.n_samples)
    prior = (np.asarray(ctx.prior_points_m, float), np.asarray(ctx.prior_weights, float))
    return TeamPlan([LawnmowerGpPolicy(motion, i, mapper, prior) for i in range(n)],
                    exchange=False, sample_maps=False,
                    extras=lambda: {"passes": motion.passes.tolist(), "offstep_wall_s": mapper.wall_s,
                                    "train_bins": int((mapper.cnt > 0).sum())})
