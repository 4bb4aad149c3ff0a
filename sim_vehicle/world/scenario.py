"""Scenarios: a ground-truth field, a deliberately biased prior and start positions.

Files follow DESIGN.md §7: ``X.npz`` holds the field (``density``, ``extent``, optionally
``start_positions_m`` (N, 2)); the prior ``X_prior.npz`` beside it holds ``points`` (N, 2) and
``weights`` (N,). The shipped "landfill" scenario lives in ``sim_vehicle/world/data``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FieldFileError, ScenarioError
from .field import Field, load_field, make_field, save_field
from .plume import PlumeConfig, PlumeSource, generate_plume_field

__all__ = ["Scenario", "Prior", "load_prior", "save_prior", "load_scenario", "save_scenario",
           "default_scenario_path", "prior_path_for", "biased_prior", "default_start_positions",
           "build_landfill_scenario"]

DATA_DIR = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True)
class Prior:
    """A sample-based prior map: points (N, 2) m and normalized weights (N,)."""

    points_m: np.ndarray
    weights: np.ndarray


@dataclass(frozen=True)
class Scenario:
    """Everything a mission needs about the world."""

    name: str
    field: Field
    prior: Prior
    start_positions_m: np.ndarray
    """(N_max, 2) start positions; missions with fewer agents use the first rows."""


def default_scenario_path() -> Path:
    """Path of the shipped landfill field (its prior is ``landfill_prior.npz`` beside it)."""
    return DATA_DIR / "landfill.npz"


def prior_path_for(field_path: str | os.PathLike) -> Path:
    p = Path(field_path)
    return p.with_name(p.stem + "_prior.npz")


def make_prior(points, weights, field: Field | None = None) -> Prior:
    pts = np.asarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise FieldFileError(f"prior points must have shape (N, 2) with N > 0, got {pts.shape}")
    if w.shape != (len(pts),):
        raise FieldFileError(f"prior weights must have shape ({len(pts)},), got {w.shape}")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(w))):
        raise FieldFileError("prior holds non-finite values")
    if np.any(w < 0) or not w.sum() > 0:
        raise FieldFileError("prior weights must be non-negative with a positive sum")
    if field is not None:
        outside = ~field.contains(pts)
        if outside.any():
            raise ScenarioError(f"prior does not match the field: {int(outside.sum())} of {len(pts)} "
                                f"points lie outside the field's extent {list(field.extent)}")
    return Prior(points_m=pts, weights=w / w.sum())


def load_prior(path: str | os.PathLike, field: Field | None = None) -> Prior:
    """Load a prior .npz (``points``, ``weights``); checked against ``field`` when given."""
    p = Path(path)
    if not p.is_file():
        raise FieldFileError(f"{p}: prior file not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            missing = {"points", "weights"} - set(z.files)
            if missing:
                raise FieldFileError(f"{p}: missing key(s) {sorted(missing)} (has {sorted(z.files)})")
            pts, w = np.array(z["points"]), np.array(z["weights"])
    except FieldFileError:
        raise
    except Exception as exc:
        raise FieldFileError(f"{p}: not a readable .npz file ({exc.__class__.__name__}: {exc})") from exc
    try:
        return make_prior(pts, w, field)
    except (FieldFileError, ScenarioError) as exc:
        raise type(exc)(f"{p}: {exc}") from exc


def save_prior(path: str | os.PathLike, prior: Prior) -> None:
    np.savez_compressed(Path(path), points=prior.points_m, weights=prior.weights)


def default_start_positions(field: Field, n: int) -> np.ndarray:
    """n start positions spaced 12 m apart along the domain's south edge, 15 m inside."""
    x0, x1, y0, _ = field.extent
    xs = x0 + 15.0 + 12.0 * np.arange(n)
    xs = np.where(xs > x1 - 15.0, x0 + 15.0 + (xs - x1 + 15.0), xs)
    return np.column_stack([xs, np.full(n, y0 + 15.0)])


def load_scenario(field_path: str | os.PathLike | None = None,
                  prior_path: str | os.PathLike | None = None) -> Scenario:
    """Load a field and its prior (default: the prior beside the field)."""
    fpath = Path(field_path) if field_path is not None else default_scenario_path()
    field = load_field(fpath)
    ppath = Path(prior_path) if prior_path is not None else prior_path_for(fpath)
    prior = load_prior(ppath, field)
    with np.load(fpath, allow_pickle=False) as z:
        starts = np.array(z["start_positions_m"]) if "start_positions_m" in z.files else None
    if starts is None:
        starts = default_start_positions(field, 16)
    elif starts.ndim != 2 or starts.shape[1] != 2 or not field.contains(starts).all():
        raise ScenarioError(f"{fpath}: start_positions_m must be (N, 2) inside the extent")
    return Scenario(name=fpath.stem, field=field, prior=prior, start_positions_m=starts)


def save_scenario(field_path: str | os.PathLike, scenario: Scenario) -> None:
    fpath = Path(field_path)
    np.savez_compressed(fpath, density=np.asarray(scenario.field.density),
                        extent=np.asarray(scenario.field.extent, dtype=np.float64),
                        start_positions_m=scenario.start_positions_m)
    save_prior(prior_path_for(fpath), scenario.prior)


def biased_prior(biased_density: Field, rng: np.random.Generator, n_samples: int = 300,
                 uniform_fraction: float = 0.25) -> Prior:
    """i.i.d. equal-weight draws from a (deliberately wrong) density mixed with a uniform share."""
    masses = biased_density.cell_masses()
    centres = biased_density.cell_centers()
    n_uni = int(round(uniform_fraction * n_samples))
    idx = rng.choice(len(masses), size=n_samples - n_uni, p=masses / masses.sum())
    jitter = (rng.random((len(idx), 2)) - 0.5) * [biased_density.dx_m, biased_density.dy_m]
    x0, x1, y0, y1 = biased_density.extent
    uni = np.column_stack([rng.uniform(x0, x1, n_uni), rng.uniform(y0, y1, n_uni)])
    pts = np.vstack([centres[idx] + jitter, uni])
    return make_prior(pts, np.full(len(pts), 1.0 / len(pts)))


LANDFILL_SOURCES = (PlumeSource(62.0, 118.0, 1.0), PlumeSource(118.0, 62.0, 0.8),
                    PlumeSource(140.0, 140.0, 0.55))
LANDFILL_WIND_FROM_DEG = 235.0


def build_landfill_scenario(seed: int = 7) -> Scenario:
    """The shipped scenario: three landfill vents under a south-westerly wind; the prior (an old
    survey) believes in two of them displaced by ~18 m under a wind 20° off, misses the third,
    and spreads a quarter of its samples uniformly (cf. the paper's Fig. 2(a))."""
    cfg = PlumeConfig(wind_from_deg=LANDFILL_WIND_FROM_DEG)
    field = generate_plume_field(list(LANDFILL_SOURCES), cfg)
    wrong = [PlumeSource(s.x_m + 14.0, s.y_m - 12.0, s.rate) for s in LANDFILL_SOURCES[:2]]
    wrong_field = generate_plume_field(wrong, PlumeConfig(wind_from_deg=LANDFILL_WIND_FROM_DEG + 20.0))
    prior = biased_prior(wrong_field, np.random.default_rng(seed))
    return Scenario("landfill", field, prior, default_start_positions(field, 16))
