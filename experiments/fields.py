"""The generated benchmark fields of ``python -m experiments compare``, each with a biased prior
and the positions of its sources, built deterministically by name.

| name | truth | what the prior (an old survey) gets wrong |
|---|---|---|
| ``plumes`` | 4 ground sources under a WSW wind | sources ~15 m off, wind 25° off, misses the weakest, believes in a spurious one |
| ``ring`` | a ring (gas escaping along a cell's perimeter liner), r = 55 m | centre 14 m off, radius 42 m |
| ``weak`` | 12 weak sources (rates 0.2–0.5) under a SSW wind | only 5 of them, each ~12 m off |
| ``compact`` | one compact source (σ = 4 m) | a broad blob (σ = 25 m) 50 m away |
| ``landfill`` | the shipped scenario (3 vents) | as shipped |
| ``hidden`` | 2 plumes in the west and a strong compact source at (165, 40) | no uniform share: every prior point lies near the two plumes; the strong source is > 90 m from every prior point |

``hidden`` is not in ``FIELD_NAMES`` (the default set of ``compare``); name it in ``--fields``.

**Robustness cases.** ``NAME@KEY=VALUE`` (``parse_case``) is field NAME with one thing changed,
the agents' configuration untouched:

| case | what changes |
|---|---|
| ``noise=X`` | the sensor's additive noise std, X × the uniform density (default 0.15) |
| ``scale=X`` | the gas is X times stronger (``SensorConfig.field_scale``); the noise stays |
| ``prior=biased`` | the benchmark's own prior (the default) |
| ``prior=uniform`` | 300 points drawn uniformly over the area |
| ``prior=near`` | no uniform share: 300 points drawn from the truth within 25 m of the first ⌈S/2⌉ sources |
| ``prior=empty`` | 300 points drawn uniformly from where the truth is below 2 % of its peak |

``--fields`` also takes a path ``X.npz`` (a field file, optionally with ``sources_m`` (S, 2));
its prior is ``X_prior.npz`` beside it when present, else a biased prior made from the field
itself (the field shifted by (+14, −12) m and blurred, sampled by ``biased_prior``).

Sources: for the ring, 8 points evenly spaced on the ring stand in for sources. A source counts
as *found* when the map holds, within ``radius_m`` (10 m) of it, at least ``frac`` (½) of the mass
the ground truth holds there — so a map spread uniformly does not find a source by accident.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter, shift

from sim_vehicle.world import (Field, PlumeConfig, PlumeSource, Scenario, SensorConfig, biased_prior,
                               build_landfill_scenario, default_start_positions, generate_gmm_field,
                               generate_plume_field, generate_ring_field, load_field, load_scenario,
                               make_field, prior_path_for, save_prior)
from sim_vehicle.world.scenario import LANDFILL_SOURCES

from .errors import ExperimentError

__all__ = ["BenchmarkField", "FIELD_NAMES", "PRIOR_CASES", "build_field", "parse_case", "resolve_field",
           "robustness_specs", "save_benchmark", "sources_found", "source_masses"]

FIELD_NAMES = ("plumes", "ring", "weak", "compact", "landfill")


class FieldSpecError(ExperimentError, ValueError):
    """A --fields entry that is neither a benchmark name nor a readable field file."""


@dataclass(frozen=True)
class BenchmarkField:
    """A scenario plus where its sources are."""

    name: str
    scenario: Scenario
    sources_m: np.ndarray
    """(S, 2) source positions (m); S may be 0 for a field file without them."""
    spec: str
    """How it was asked for (a name or a path), so a worker process can rebuild it."""
    sensor: SensorConfig = SensorConfig()
    """The world's sensor on this field (a robustness case may change its noise or gain)."""


def _scenario(name: str, field: Field, wrong: Field, seed: int) -> Scenario:
    prior = biased_prior(wrong, np.random.default_rng(seed))
    return Scenario(name, field, prior, default_start_positions(field, 16))


def _plumes() -> tuple[Scenario, np.ndarray]:
    src = [PlumeSource(40.0, 70.0, 1.0), PlumeSource(100.0, 40.0, 0.7), PlumeSource(60.0, 140.0, 0.8),
           PlumeSource(130.0, 110.0, 0.45)]
    field = generate_plume_field(src, PlumeConfig(wind_from_deg=240.0))
    wrong = [PlumeSource(s.x_m + 12.0, s.y_m - 10.0, s.rate) for s in src[:3]] + [PlumeSource(160.0, 40.0, 0.6)]
    wf = generate_plume_field(wrong, PlumeConfig(wind_from_deg=265.0))
    return _scenario("plumes", field, wf, 101), np.array([[s.x_m, s.y_m] for s in src])


def _ring() -> tuple[Scenario, np.ndarray]:
    field = generate_ring_field((100.0, 100.0), 55.0, 8.0)
    wf = generate_ring_field((110.0, 92.0), 42.0, 10.0)
    th = np.arange(8) * np.pi / 4
    return _scenario("ring", field, wf, 102), np.column_stack([100 + 55 * np.cos(th), 100 + 55 * np.sin(th)])


def _weak() -> tuple[Scenario, np.ndarray]:
    rng = np.random.default_rng(103)
    gx, gy = np.meshgrid(np.linspace(30, 170, 4), np.linspace(30, 150, 3))
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-10, 10, (12, 2))
    rates = rng.uniform(0.2, 0.5, 12)
    src = [PlumeSource(float(x), float(y), float(r)) for (x, y), r in zip(xy, rates)]
    cfg = PlumeConfig(wind_from_deg=200.0, spread_y=0.3, meander_m=3.0)
    field = generate_plume_field(src, cfg)
    pick = rng.choice(12, size=5, replace=False)
    wrong = [PlumeSource(src[i].x_m + float(rng.uniform(-12, 12)), src[i].y_m + float(rng.uniform(-12, 12)),
                         src[i].rate) for i in pick]
    wf = generate_plume_field(wrong, cfg)
    return _scenario("weak", field, wf, 104), xy


def _compact() -> tuple[Scenario, np.ndarray]:
    field = generate_gmm_field(np.array([[130.0, 75.0]]), np.array([np.eye(2) * 16.0]), np.array([1.0]))
    wf = generate_gmm_field(np.array([[95.0, 110.0]]), np.array([np.eye(2) * 625.0]), np.array([1.0]))
    return _scenario("compact", field, wf, 105), np.array([[130.0, 75.0]])


def _landfill() -> tuple[Scenario, np.ndarray]:
    return build_landfill_scenario(), np.array([[s.x_m, s.y_m] for s in LANDFILL_SOURCES])


def _hidden() -> tuple[Scenario, np.ndarray]:
    src = [PlumeSource(40.0, 60.0, 0.6), PlumeSource(55.0, 135.0, 0.5)]
    cfg = PlumeConfig(wind_from_deg=200.0)
    plumes = generate_plume_field(src, cfg)
    spot = generate_gmm_field(np.array([[165.0, 40.0]]), np.array([np.eye(2) * 25.0]), np.array([1.0]))
    d = np.asarray(plumes.density) / np.asarray(plumes.density).sum() + np.asarray(spot.density) / np.asarray(spot.density).sum()
    field = make_field(d, plumes.extent)
    wrong = generate_plume_field([PlumeSource(s.x_m + 8.0, s.y_m - 8.0, s.rate) for s in src], cfg)
    prior = biased_prior(wrong, np.random.default_rng(106), uniform_fraction=0.0)
    sc = Scenario("hidden", field, prior, default_start_positions(field, 16))
    return sc, np.array([[s.x_m, s.y_m] for s in src] + [[165.0, 40.0]])


_BUILDERS = {"plumes": _plumes, "ring": _ring, "weak": _weak, "compact": _compact, "landfill": _landfill, "hidden": _hidden}


@lru_cache(maxsize=16)
def build_field(name: str) -> BenchmarkField:
    """The named benchmark field (deterministic)."""
    if name not in _BUILDERS:
        raise FieldSpecError(f"unknown benchmark field {name!r}; choose one of {', '.join(FIELD_NAMES)} or give a path X.npz")
    sc, src = _BUILDERS[name]()
    return BenchmarkField(name, sc, np.asarray(src, float).reshape(-1, 2), name)


def _prior_from_field(field: Field, seed: int = 7):
    """A deliberately wrong prior from the field itself: shifted by (+14, −12) m, blurred 6 m."""
    d = np.asarray(field.density)
    moved = shift(d, (-12.0 / field.dy_m, 14.0 / field.dx_m), order=1, mode="constant", cval=0.0)
    moved = gaussian_filter(moved, 6.0 / field.dx_m) + 1e-12
    return biased_prior(make_field(moved, field.extent), np.random.default_rng(seed))


@lru_cache(maxsize=16)
def _from_path(spec: str) -> BenchmarkField:
    p = Path(spec)
    if not p.is_file():
        raise FieldSpecError(f"--fields {spec!r}: not a benchmark name ({', '.join(FIELD_NAMES)}) and no such file")
    pp = prior_path_for(p)
    if pp.is_file():
        sc = load_scenario(p, pp)
    else:
        field = load_field(p)
        with np.load(p, allow_pickle=False) as z:
            starts = np.array(z["start_positions_m"]) if "start_positions_m" in z.files else None
        if starts is None or starts.ndim != 2 or starts.shape[1] != 2 or not field.contains(starts).all():
            starts = default_start_positions(field, 16)
        sc = Scenario(p.stem, field, _prior_from_field(field), starts)
    with np.load(p, allow_pickle=False) as z:
        src = np.array(z["sources_m"], float).reshape(-1, 2) if "sources_m" in z.files else np.zeros((0, 2))
    return BenchmarkField(p.stem, sc, src, str(p))


PRIOR_CASES = ("biased", "uniform", "near", "empty")
ROBUSTNESS_CASES = ("noise=0.5", "noise=1.0", "prior=uniform", "prior=near", "prior=empty", "scale=0.1", "scale=10")
"""The cases of the robustness sweep besides the field as it is (``robustness_specs``)."""
_PRIOR_SEED = 7
_NEAR_RADIUS_M = 25.0
_EMPTY_FRAC = 0.02


def parse_case(spec: str) -> tuple[str, str | None, str | None]:
    """``NAME@KEY=VALUE`` → (NAME, KEY, VALUE); a plain spec → (spec, None, None)."""
    if "@" not in spec:
        return spec, None, None
    base, case = spec.rsplit("@", 1)
    key, eq, value = case.partition("=")
    if not eq or key not in ("noise", "scale", "prior") or not value:
        raise FieldSpecError(f"--fields {spec!r}: a case is @noise=X, @scale=X or @prior={'|'.join(PRIOR_CASES)}")
    if key == "prior":
        if value not in PRIOR_CASES:
            raise FieldSpecError(f"--fields {spec!r}: prior must be one of {', '.join(PRIOR_CASES)}")
    else:
        try:
            float(value)
        except ValueError:
            raise FieldSpecError(f"--fields {spec!r}: {key} must be a number, got {value!r}") from None
    return base, key, value


def robustness_specs(fields: list[str]) -> list[str]:
    """Each field as it is, then each of ``ROBUSTNESS_CASES`` on it."""
    return [s for f in fields for s in [f, *(f"{f}@{c}" for c in ROBUSTNESS_CASES)]]


def _case_prior(bf: BenchmarkField, kind: str):
    fld = bf.scenario.field
    rng = np.random.default_rng(_PRIOR_SEED)
    d = np.asarray(fld.density, float)
    if kind == "uniform":
        return biased_prior(fld, rng, uniform_fraction=1.0)
    if kind == "near":
        if not len(bf.sources_m):
            raise FieldSpecError(f"{bf.name}: prior=near needs the field's sources")
        c = fld.cell_centers()
        keep = bf.sources_m[: (len(bf.sources_m) + 1) // 2]
        near = (((c[:, None, :] - keep[None, :, :]) ** 2).sum(-1) <= _NEAR_RADIUS_M ** 2).any(axis=1)
        m = np.where(near.reshape(d.shape), d, 0.0)
    else:  # empty
        m = (d < _EMPTY_FRAC * d.max()).astype(float)
    if not m.sum() > 0:
        raise FieldSpecError(f"{bf.name}: prior={kind} has no mass on this field")
    return biased_prior(make_field(m, fld.extent), rng, uniform_fraction=0.0)


@lru_cache(maxsize=64)
def _with_case(spec: str) -> BenchmarkField:
    base, key, value = parse_case(spec)
    bf = resolve_field(base)
    sc, sensor = bf.scenario, bf.sensor
    try:  # the range of a value is SensorConfig's to judge
        if key == "noise":
            sensor = replace(sensor, noise_rel=float(value))
        elif key == "scale":
            sensor = replace(sensor, field_scale=float(value))
    except ValueError as exc:
        raise FieldSpecError(f"--fields {spec!r}: {exc}") from None
    if key == "prior" and value != "biased":
        sc = replace(sc, prior=_case_prior(bf, value))
    return BenchmarkField(f"{bf.name}@{key}={value}", sc, bf.sources_m, spec, sensor)


def resolve_field(spec: str | os.PathLike) -> BenchmarkField:
    """A benchmark name or a path to a field file, optionally with a robustness case
    ``@KEY=VALUE`` (see the module docstring)."""
    s = str(spec)
    if "@" in s:
        return _with_case(s)
    if s in _BUILDERS:
        return build_field(s)
    if s.endswith(".npz") or os.sep in s or Path(s).exists():
        return _from_path(s)
    raise FieldSpecError(f"--fields {s!r}: not a benchmark name ({', '.join(FIELD_NAMES)}) nor a path to a .npz file")


def save_benchmark(path: str | os.PathLike, bf: BenchmarkField) -> Path:
    """Write X.npz (field, start positions, sources_m) and X_prior.npz beside it."""
    p = Path(path)
    sc = bf.scenario
    np.savez_compressed(p, density=np.asarray(sc.field.density),
                        extent=np.asarray(sc.field.extent, dtype=np.float64),
                        start_positions_m=sc.start_positions_m, sources_m=bf.sources_m)
    save_prior(prior_path_for(p), sc.prior)
    return p


def source_masses(points_m: np.ndarray, weights: np.ndarray, sources_m: np.ndarray,
                  radius_m: float = 10.0) -> np.ndarray:
    """(S,) mass of the (normalized) weighted point set within ``radius_m`` of each source."""
    pts = np.asarray(points_m, float).reshape(-1, 2)
    w = np.asarray(weights, float).ravel()
    w = w / w.sum()
    src = np.asarray(sources_m, float).reshape(-1, 2)
    d2 = ((src[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    return (d2 <= radius_m ** 2).astype(float) @ w


def sources_found(points_m: np.ndarray, weights: np.ndarray, bf: BenchmarkField,
                  radius_m: float = 10.0, frac: float = 0.5) -> int:
    """How many sources the map finds: map mass within ``radius_m`` ≥ ``frac`` × the truth's."""
    if len(bf.sources_m) == 0:
        return 0
    f = bf.scenario.field
    truth = source_masses(f.cell_centers(), f.cell_masses(), bf.sources_m, radius_m)
    mine = source_masses(points_m, weights, bf.sources_m, radius_m)
    return int(np.sum(mine >= frac * truth))
