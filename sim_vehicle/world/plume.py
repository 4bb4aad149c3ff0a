"""Synthetic ground-truth generators: ground-level gas plumes under wind, and Gaussian mixtures.

The plume model is the classic ground-level Gaussian plume of a ground source (with ground
reflection): c(x', y') ∝ Q / (σ_y σ_z) · exp(−y'² / 2σ_y²) for downwind distance x' > 0, with
Briggs-style spreads σ_y = a_y (x' + x0)^0.9, σ_z = a_z (x' + x0)^0.85 (x0 a small virtual-source
offset that keeps the source finite), then smoothed by turbulent meander (a Gaussian blur).
Every generator returns a normalized :class:`Field`.
"""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field

import numpy as np
from scipy.ndimage import gaussian_filter

from .field import Field, make_field

__all__ = ["PlumeSource", "PlumeConfig", "generate_plume_field", "generate_gmm_field",
           "generate_ring_field", "random_plume_field"]


@dataclass(frozen=True)
class PlumeSource:
    """One ground-level emission source."""

    x_m: float
    """East coordinate of the source (m)."""
    y_m: float
    """North coordinate of the source (m)."""
    rate: float = 1.0
    """Relative emission rate (dimensionless; fields are normalized afterwards)."""


@dataclass(frozen=True)
class PlumeConfig:
    """Grid and atmosphere of a plume field."""

    extent_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)
    """Domain (xmin, xmax, ymin, ymax) in metres."""
    cell_m: float = 2.0
    """Grid cell size (m)."""
    wind_from_deg: float = 240.0
    """Meteorological wind direction: where the wind blows FROM, degrees clockwise from north."""
    spread_y: float = 0.22
    """Horizontal spread coefficient a_y of σ_y = a_y (x' + x0)^0.9."""
    spread_z: float = 0.20
    """Vertical spread coefficient a_z of σ_z = a_z (x' + x0)^0.85."""
    virtual_offset_m: float = 6.0
    """Virtual-source offset x0 (m) that keeps the near-source concentration finite."""
    meander_m: float = 3.0
    """Standard deviation (m) of the Gaussian blur that models plume meander."""
    background: float = 0.0
    """Uniform background added before normalization, as a fraction of the mean plume level."""


def _grid(extent, cell_m):
    x0, x1, y0, y1 = extent
    nx = int(round((x1 - x0) / cell_m))
    ny = int(round((y1 - y0) / cell_m))
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    return np.meshgrid(xs, ys)


def generate_plume_field(sources: list[PlumeSource], cfg: PlumeConfig = PlumeConfig()) -> Field:
    """Ground-level concentration of several ground sources under one wind, normalized."""
    if not sources:
        raise ValueError("a plume field needs at least one source")
    gx, gy = _grid(cfg.extent_m, cfg.cell_m)
    # wind blows TOWARD (from + 180°); unit vector in (east, north)
    to_rad = np.deg2rad(cfg.wind_from_deg + 180.0)
    ux, uy = np.sin(to_rad), np.cos(to_rad)
    conc = np.zeros_like(gx)
    for s in sources:
        dx, dy = gx - s.x_m, gy - s.y_m
        along = dx * ux + dy * uy
        cross = -dx * uy + dy * ux
        xd = np.maximum(along, 0.0) + cfg.virtual_offset_m
        sig_y = cfg.spread_y * xd ** 0.9
        sig_z = cfg.spread_z * xd ** 0.85
        c = s.rate / (sig_y * sig_z) * np.exp(-0.5 * (cross / sig_y) ** 2)
        # upwind of the source only the near-source puff (decays over ~x0)
        c = np.where(along >= 0.0, c, c * np.exp(-0.5 * (along / cfg.virtual_offset_m) ** 2))
        conc += c
    px = cfg.meander_m / cfg.cell_m
    conc = gaussian_filter(conc, sigma=px, mode="constant")
    if cfg.background > 0:
        conc = conc + cfg.background * conc.mean()
    return make_field(conc, cfg.extent_m)


def generate_gmm_field(means_m: np.ndarray, covs_m2: np.ndarray, weights: np.ndarray,
                       extent_m=(0.0, 200.0, 0.0, 200.0), cell_m: float = 2.0) -> Field:
    """A Gaussian mixture density: means (K, 2), covariances (K, 2, 2), weights (K,)."""
    means = np.asarray(means_m, float).reshape(-1, 2)
    covs = np.asarray(covs_m2, float).reshape(-1, 2, 2)
    w = np.asarray(weights, float).ravel()
    if not (len(means) == len(covs) == len(w)) or len(w) == 0:
        raise ValueError("means, covariances and weights must have the same non-zero length")
    gx, gy = _grid(extent_m, cell_m)
    pts = np.stack([gx, gy], axis=-1)
    dens = np.zeros_like(gx)
    for m, c, wk in zip(means, covs, w):
        inv = np.linalg.inv(c)
        d = pts - m
        q = np.einsum("...i,ij,...j->...", d, inv, d)
        dens += wk * np.exp(-0.5 * q) / (2 * np.pi * np.sqrt(np.linalg.det(c)))
    return make_field(dens, extent_m)


def generate_ring_field(center_m=(100.0, 100.0), radius_m: float = 55.0, width_m: float = 8.0,
                        extent_m=(0.0, 200.0, 0.0, 200.0), cell_m: float = 2.0) -> Field:
    """A ring-shaped density (e.g. gas escaping along a landfill cell's perimeter liner)."""
    gx, gy = _grid(extent_m, cell_m)
    r = np.hypot(gx - center_m[0], gy - center_m[1])
    dens = np.exp(-0.5 * ((r - radius_m) / width_m) ** 2)
    return make_field(dens, extent_m)


def random_plume_field(rng: np.random.Generator, n_sources: tuple[int, int] = (2, 5),
                       extent_m=(0.0, 200.0, 0.0, 200.0), cell_m: float = 2.0) -> Field:
    """A random multi-source plume field (for training the MLP and for sweeps)."""
    x0, x1, y0, y1 = extent_m
    k = int(rng.integers(n_sources[0], n_sources[1] + 1))
    margin = 0.12 * (x1 - x0)
    sources = [PlumeSource(float(rng.uniform(x0 + margin, x1 - margin)),
                           float(rng.uniform(y0 + margin, y1 - margin)),
                           float(rng.uniform(0.4, 1.6))) for _ in range(k)]
    cfg = PlumeConfig(extent_m=tuple(extent_m), cell_m=cell_m,
                      wind_from_deg=float(rng.uniform(0, 360)),
                      spread_y=float(rng.uniform(0.15, 0.35)),
                      meander_m=float(rng.uniform(2.0, 5.0)))
    return generate_plume_field(sources, cfg)
