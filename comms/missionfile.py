"""The mission file: one hand-written TOML file that describes a mission (DESIGN.md §7).

``onboard``, ``sim_vehicle``, ``groundstation mission`` and ``experiments`` all read it with
:func:`load_mission`; their CLI flags override what it says. The schema (docs/ONBOARD.md,
"Mission file") is the frozen dataclasses below; unknown tables and keys are errors; every error
is one line naming the file, the line, the table and the key, e.g.
``landfill.toml:14: [area] polygon: needs >= 3 vertices, got 2``.

Frames: the survey area is given in WGS84 (a polygon or a lat/lon box) or in metres relative to
the mission origin (``box_m``); either way the loader keeps both forms: latitude/longitude
vertices (for the autopilot's geofence) and mission-frame ENU vertices in metres (x east,
y north), from which :func:`bounding_domain_m` gives the (xmin, xmax, ymin, ymax) domain the
rest of the code uses. The prior is a ``.npz`` path relative to the file, or ``"uniform"``.
"""
from __future__ import annotations

import hashlib
import math
import os
import re
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import polygon as _poly
from .errors import ConfigError
from .geodesy import Geodetic, GeodesyError, enu_to_geodetic, geodetic_to_enu

__all__ = ["MissionFileError", "Altitude", "Team", "SurveyArea", "Mission", "load_mission",
           "parse_mission", "polygon_to_enu_m", "bounding_domain_m", "prior_points", "describe",
           "default_mission_path", "uniform_prior_file", "main", "END_ACTIONS", "MAX_AREA_RADIUS_M"]

END_ACTIONS = ("land", "rtl", "hold")
MAX_AREA_RADIUS_M = 10_000.0
"""Every vertex lies within this distance of the mission origin (a local mission, not a map of
a county; it also catches latitude/longitude written the wrong way round)."""
_MISSIONS_DIR = Path(__file__).resolve().parent / "missions"


def default_mission_path() -> Path:
    """The shipped landfill mission (package data of comms)."""
    return _MISSIONS_DIR / "landfill.toml"


class MissionFileError(ConfigError):
    """A mission file is unreadable or breaks the schema; the message is one line."""

    def __init__(self, problem: str, table: str | None = None, key: str | None = None,
                 source: str | None = None, line: int | None = None):
        self.problem, self.table, self.key, self.source, self.line = problem, table, key, source, line
        where = ""
        if source:
            where = f"{source}:{line}: " if line else f"{source}: "
        what = f"[{table}] " if table else ""
        if key:
            what += f"{key}: "
        elif table:
            what = f"[{table}]: "
        super().__init__(f"{where}{what}{problem}")

    def located(self, source: str, line: int | None) -> "MissionFileError":
        return MissionFileError(self.problem, self.table, self.key, source, line)


def _fail(table: str, key: str | None, problem: str) -> MissionFileError:
    return MissionFileError(problem, table, key)


def _number(table: str, key: str, v, lo: float, hi: float, unit: str = "") -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(table, key, f"must be a finite number, got {v!r}")
    if not lo <= v <= hi:
        raise _fail(table, key, f"must be in {lo:g}..{hi:g}{unit}, got {v!r}")
    return float(v)


def _integer(table: str, key: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(table, key, f"must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise _fail(table, key, f"must be in {lo}..{hi}, got {v}")
    return v


# ---------------------------------------------------------------------- the schema
@dataclass(frozen=True)
class Altitude:
    """Table ``[altitude]``: how high the team flies."""

    above_home_m: float
    """Mission altitude above the home position (m), 0.5..120; the takeoff altitude."""
    min_above_ground_m: float
    """The lowest height above ground the crew accepts anywhere in the area (m), 0..above_home_m."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "above_home_m",
                           _number("altitude", "above_home_m", self.above_home_m, 0.5, 120.0, " m"))
        object.__setattr__(self, "min_above_ground_m",
                           _number("altitude", "min_above_ground_m", self.min_above_ground_m, 0.0, 120.0, " m"))
        if self.min_above_ground_m > self.above_home_m:
            raise _fail("altitude", "min_above_ground_m",
                        f"{self.min_above_ground_m:g} m exceeds above_home_m {self.above_home_m:g} m")


@dataclass(frozen=True)
class Team:
    """Table ``[team]``: who flies."""

    sysids: tuple[int, ...]
    """MAVLink system ids of the vehicles, exactly 1..N in any order (the agents' ledgers keep
    one slot per sysid), so N_a = len(sysids)."""

    def __post_init__(self) -> None:
        if not isinstance(self.sysids, tuple) or not self.sysids:
            raise _fail("team", "sysids", "needs a non-empty list of integers")
        for s in self.sysids:
            _integer("team", "sysids", s, 1, 255)
        if len(set(self.sysids)) != len(self.sysids):
            dup = sorted({s for s in self.sysids if self.sysids.count(s) > 1})
            raise _fail("team", "sysids", f"repeats {dup}")
        if max(self.sysids) != len(self.sysids):
            raise _fail("team", "sysids", f"must be exactly 1..{len(self.sysids)} "
                                          f"(one ledger slot per agent), got {list(self.sysids)}")

    @property
    def n_agents(self) -> int:
        return len(self.sysids)


@dataclass(frozen=True)
class SurveyArea:
    """Table ``[area]``: the survey polygon, in both frames (set exactly one of ``polygon``,
    ``box``, ``box_m`` in the file)."""

    kind: str
    """Which key gave the area: polygon, box (lat/lon) or box_m (metres about the origin)."""
    vertices_deg: tuple[tuple[float, float], ...]
    """(lat, lon) WGS84 vertices in degrees, counter-clockwise, not closed."""
    vertices_m: tuple[tuple[float, float], ...]
    """The same vertices in the mission ENU frame (x east, y north) in metres."""
    fence_margin_m: float = 5.0
    """Setpoints and the autopilot fence keep the vehicle this far inside the polygon (m)."""

    def __post_init__(self) -> None:
        if self.kind not in ("polygon", "box", "box_m"):
            raise _fail("area", None, f"unknown area kind {self.kind!r}")
        key = self.kind
        if len(self.vertices_m) < 3 or len(self.vertices_deg) != len(self.vertices_m):
            raise _fail("area", key, f"needs >= 3 vertices, got {len(self.vertices_m)}")
        poly = np.asarray(self.vertices_m, dtype=float)
        for i in range(len(poly)):
            if np.allclose(poly[i], poly[(i + 1) % len(poly)], atol=1e-3):
                raise _fail("area", key, f"vertices {i} and {(i + 1) % len(poly)} coincide")
        far = np.hypot(poly[:, 0], poly[:, 1])
        if far.max() > MAX_AREA_RADIUS_M:
            i = int(far.argmax())
            raise _fail("area", key, f"vertex {i} is {far[i] / 1000:.1f} km from the origin "
                                     f"(limit {MAX_AREA_RADIUS_M / 1000:g} km; lat and lon swapped?)")
        hit = _poly.self_intersection(poly)
        if hit is not None:
            raise _fail("area", key, f"polygon intersects itself (edges {hit[0]} and {hit[1]})")
        if abs(_poly.signed_area_m2(poly)) < 1.0:
            raise _fail("area", key, "polygon has no area")
        if _poly.signed_area_m2(poly) < 0:
            raise _fail("area", key, "vertices must be counter-clockwise (the loader orders them)")
        x0, x1, y0, y1 = _poly.bounding_domain(poly)
        _number("area", "fence_margin_m", self.fence_margin_m, 0.0, 0.25 * min(x1 - x0, y1 - y0), " m")

    @property
    def polygon_m(self) -> np.ndarray:
        """(N, 2) mission-frame vertices in metres."""
        return np.asarray(self.vertices_m, dtype=float)


@dataclass(frozen=True)
class Mission:
    """A whole mission file: tables ``[mission]``, ``[origin]``, ``[area]``, ``[altitude]``,
    ``[team]``."""

    path: Path
    """The file it was read from (relative prior paths resolve against its folder)."""
    name: str
    """``[mission] name``: a label for run folders and logs (default: the file's stem)."""
    origin: Geodetic
    """``[origin] lat, lon, alt_amsl_m``: the mission frame's origin (WGS84 degrees, m AMSL)."""
    area: SurveyArea
    """``[area]``: the survey polygon and the fence margin."""
    altitude: Altitude
    """``[altitude]``: above home and the minimum above ground."""
    team: Team
    """``[team]``: the vehicles' sysids."""
    prior_path: Path | None
    """``[mission] prior``: the prior map .npz (absolute once loaded), or None for "uniform"."""
    n_samples: int = 300
    """``[mission] n_samples``: N_s, samples per agent map, 1..100000."""
    steps: int = 3000
    """``[mission] steps``: M, mission length in D²OC steps, >= 1."""
    dt_s: float = 0.2
    """``[mission] dt_s``: Δt of vehicle time per step (s), 0.01..10."""
    end_action: str = "land"
    """``[mission] end_action``: after the last step, land, rtl or hold."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise _fail("mission", "name", f"must be a non-empty string, got {self.name!r}")
        _integer("mission", "n_samples", self.n_samples, 1, 100_000)
        _integer("mission", "steps", self.steps, 1, 10_000_000)
        object.__setattr__(self, "dt_s", _number("mission", "dt_s", self.dt_s, 0.01, 10.0, " s"))
        if self.end_action not in END_ACTIONS:
            raise _fail("mission", "end_action", f"must be one of {', '.join(END_ACTIONS)}, got {self.end_action!r}")
        if self.prior_path is not None:
            _check_prior(self.prior_path, bounding_domain_m(self))

    @property
    def domain_m(self) -> tuple[float, float, float, float]:
        return bounding_domain_m(self)

    @property
    def prior_uniform(self) -> bool:
        return self.prior_path is None


def _check_prior(path: Path, domain: tuple[float, float, float, float]) -> None:
    if not path.is_file():
        raise _fail("mission", "prior", f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not {"points", "weights"} <= set(z.files):
                raise _fail("mission", "prior", f"{path}: needs arrays points and weights, has {sorted(z.files)}")
            pts, w = np.asarray(z["points"], float), np.asarray(z["weights"], float)
    except MissionFileError:
        raise
    except Exception as exc:
        raise _fail("mission", "prior", f"{path}: not a readable .npz ({exc.__class__.__name__})") from exc
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or w.shape != (len(pts),):
        raise _fail("mission", "prior", f"{path}: points {pts.shape} and weights {w.shape} do not match")
    if not (np.isfinite(pts).all() and np.isfinite(w).all()) or (w < 0).any() or not w.sum() > 0:
        raise _fail("mission", "prior", f"{path}: non-finite points or weights, or weights not >= 0 with a positive sum")
    x0, x1, y0, y1 = domain
    tol = 1.0
    out = ((pts[:, 0] < x0 - tol) | (pts[:, 0] > x1 + tol) | (pts[:, 1] < y0 - tol) | (pts[:, 1] > y1 + tol))
    if out.any():
        raise _fail("mission", "prior", f"{path}: {int(out.sum())} of {len(pts)} points lie outside the area's "
                                        f"domain {[round(v, 1) for v in domain]} (another frame?)")


# ---------------------------------------------------------------------- conversions
def polygon_to_enu_m(vertices_deg, origin: Geodetic) -> np.ndarray:
    """(N, 2) mission-frame ENU metres (x east, y north) of (lat, lon) vertices, at the origin's
    altitude (exact on the ellipsoid)."""
    v = np.asarray(vertices_deg, dtype=float).reshape(-1, 2)
    enu = geodetic_to_enu(v[:, 0], v[:, 1], np.full(len(v), origin.alt_m), origin)
    return enu[:, :2]


def bounding_domain_m(mission: Mission) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) in metres of the area in the mission frame."""
    return _poly.bounding_domain(mission.area.polygon_m)


def prior_points(mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """The mission's prior as (points (N, 2) m, normalized weights (N,)): the file's arrays, or
    for "uniform" n_samples equal-weight points, evenly thinned from the centres of the coarsest
    regular grid whose cells inside the polygon number at least n_samples."""
    if mission.prior_path is not None:
        with np.load(mission.prior_path, allow_pickle=False) as z:
            pts, w = np.array(z["points"], float), np.array(z["weights"], float)
        return pts, w / w.sum()
    poly = mission.area.polygon_m
    x0, x1, y0, y1 = _poly.bounding_domain(poly)
    cell = math.sqrt(abs(_poly.signed_area_m2(poly)) / mission.n_samples)
    pts = np.empty((0, 2))
    for _ in range(30):  # shrink the cell until the polygon holds at least n_samples centres
        xs = np.arange(x0 + cell / 2, x1, cell)
        ys = np.arange(y0 + cell / 2, y1, cell)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        pts = grid[_poly.contains(poly, grid)]
        if len(pts) >= mission.n_samples:
            break
        cell *= 0.97
    if len(pts) > mission.n_samples:
        pts = pts[np.round(np.linspace(0, len(pts) - 1, mission.n_samples)).astype(int)]
    return pts, np.full(len(pts), 1.0 / len(pts))


def uniform_prior_file(mission: Mission, folder: str | os.PathLike | None = None) -> Path:
    """The mission's prior as a .npz path every program can take as ``--prior``: the file's own
    prior, or for "uniform" the :func:`prior_points` of the polygon written once to ``folder``
    (default: ``<tmp>/d2oc-mission-priors``) under a name keyed by the polygon and N_s, so two
    processes of one mission read the same points."""
    if mission.prior_path is not None:
        return mission.prior_path
    poly = np.round(mission.area.polygon_m, 3)
    key = hashlib.sha256(poly.tobytes() + str(mission.n_samples).encode()).hexdigest()[:16]
    d = Path(folder) if folder is not None else Path(tempfile.gettempdir()) / "d2oc-mission-priors"
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", mission.name)
    path = d / f"{stem}_uniform_{key}.npz"
    if not path.is_file():
        d.mkdir(parents=True, exist_ok=True)
        pts, w = prior_points(mission)
        fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, points=pts, weights=w)
        os.replace(tmp, path)   # atomic: a concurrent reader sees the whole file or none
    return path


# ---------------------------------------------------------------------- the loader
_TABLES: dict[str, tuple[str, ...]] = {
    "mission": ("name", "n_samples", "steps", "dt_s", "end_action", "prior"),
    "origin": ("lat", "lon", "alt_amsl_m"),
    "area": ("polygon", "box", "box_m", "fence_margin_m"),
    "altitude": ("above_home_m", "min_above_ground_m"),
    "team": ("sysids",),
}
_REQUIRED: dict[str, tuple[str, ...]] = {
    "mission": ("prior",), "origin": ("lat", "lon", "alt_amsl_m"),
    "altitude": ("above_home_m", "min_above_ground_m"), "team": ("sysids",), "area": (),
}
_BOX = ("lat_min", "lat_max", "lon_min", "lon_max")
_BOX_M = ("x_min_m", "x_max_m", "y_min_m", "y_max_m")


def _locate(text: str, table: str | None, key: str | None) -> int | None:
    """1-based line of ``key`` in ``[table]`` (or of the table header), best effort."""
    current = None
    header = re.compile(r"^\s*\[\s*([A-Za-z0-9_.-]+)\s*\]")
    for n, line in enumerate(text.splitlines(), 1):
        m = header.match(line)
        if m:
            current = m.group(1)
            if key is None and current == table:
                return n
            continue
        if key is not None and current == table and re.match(rf"^\s*{re.escape(key)}\s*=", line):
            return n
        if key is not None and current is None and table is not None and \
                re.match(rf"^\s*{re.escape(table)}\s*\.\s*{re.escape(key)}\s*=", line):
            return n
    return None


def _closed_keys(table: str, value, allowed: tuple[str, ...], what: str) -> dict:
    if not isinstance(value, dict):
        raise _fail(table, what, f"must be a table {{{', '.join(allowed)}}}, got {value!r}")
    unknown = sorted(set(value) - set(allowed))
    if unknown:
        raise _fail(table, what, f"unknown key {unknown[0]!r} (allowed: {', '.join(allowed)})")
    missing = [k for k in allowed if k not in value]
    if missing:
        raise _fail(table, what, f"missing {', '.join(missing)}")
    return value


def _ccw(deg: list[tuple[float, float]], m: np.ndarray):
    if _poly.signed_area_m2(m) < 0:
        return deg[::-1], m[::-1]
    return deg, m


def _area(raw: dict, origin: Geodetic) -> SurveyArea:
    shapes = [k for k in ("polygon", "box", "box_m") if k in raw]
    if len(shapes) != 1:
        raise _fail("area", None, f"set exactly one of polygon, box, box_m (got {', '.join(shapes) or 'none'})")
    kind = shapes[0]
    margin = raw.get("fence_margin_m", 5.0)
    _number("area", "fence_margin_m", margin, 0.0, 1000.0, " m")
    if kind == "box_m":
        b = _closed_keys("area", raw[kind], _BOX_M, kind)
        for k in _BOX_M:
            _number("area", f"box_m.{k}", b[k], -MAX_AREA_RADIUS_M, MAX_AREA_RADIUS_M, " m")
        if not (b["x_max_m"] > b["x_min_m"] and b["y_max_m"] > b["y_min_m"]):
            raise _fail("area", kind, "needs x_max_m > x_min_m and y_max_m > y_min_m")
        m = np.array([[b["x_min_m"], b["y_min_m"]], [b["x_max_m"], b["y_min_m"]],
                      [b["x_max_m"], b["y_max_m"]], [b["x_min_m"], b["y_max_m"]]], dtype=float)
        lat, lon, _ = enu_to_geodetic(np.column_stack([m, np.zeros(4)]), origin)
        deg = [(float(a), float(o)) for a, o in zip(lat, lon)]
        return SurveyArea(kind, tuple(deg), tuple(map(tuple, m.tolist())), float(margin))
    if kind == "box":
        b = _closed_keys("area", raw[kind], _BOX, kind)
        for k in _BOX:
            lim = 90.0 if k.startswith("lat") else 180.0
            _number("area", f"box.{k}", b[k], -lim, lim, " deg")
        if not (b["lat_max"] > b["lat_min"] and b["lon_max"] > b["lon_min"]):
            raise _fail("area", kind, "needs lat_max > lat_min and lon_max > lon_min")
        deg = [(b["lat_min"], b["lon_min"]), (b["lat_min"], b["lon_max"]),
               (b["lat_max"], b["lon_max"]), (b["lat_max"], b["lon_min"])]
    else:
        v = raw[kind]
        if not isinstance(v, list) or not all(isinstance(p, list) and len(p) == 2 for p in v):
            raise _fail("area", kind, "must be a list of [lat, lon] pairs")
        for i, (la, lo) in enumerate(v):
            _number("area", f"polygon[{i}] lat", la, -90.0, 90.0, " deg")
            _number("area", f"polygon[{i}] lon", lo, -180.0, 180.0, " deg")
        deg = [(float(la), float(lo)) for la, lo in v]
        if len(deg) > 3 and deg[0] == deg[-1]:
            deg = deg[:-1]  # a closed ring (as KML writes it): drop the repeated vertex
        if len(deg) < 3:
            raise _fail("area", kind, f"needs >= 3 vertices, got {len(deg)}")
    lons = [o for _, o in deg]
    if max(lons) - min(lons) > 180.0:
        raise _fail("area", kind, "crosses the antimeridian (not supported)")
    m = polygon_to_enu_m(deg, origin)
    far = np.hypot(m[:, 0], m[:, 1])
    if far.max() > MAX_AREA_RADIUS_M:   # here, before reordering, so the index is the file's
        i = int(far.argmax())
        raise _fail("area", kind, f"vertex {i} is {far[i] / 1000:.1f} km from the origin "
                                  f"(limit {MAX_AREA_RADIUS_M / 1000:g} km; lat and lon swapped?)")
    deg, m = _ccw(deg, m)
    return SurveyArea(kind, tuple(deg), tuple(map(tuple, m.tolist())), float(margin))


def parse_mission(text: str, path: str | os.PathLike = "mission.toml") -> Mission:
    """Parse mission-file text; ``path`` names it in errors and anchors a relative prior."""
    p = Path(path)
    src = p.name
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise MissionFileError(f"not valid TOML: {exc}", source=src, line=int(m.group(1)) if m else None) from None
    try:
        return _build(raw, p)
    except MissionFileError as exc:
        if exc.source is not None:
            raise
        key = exc.key.split(".")[0].split("[")[0].split(" ")[0] if exc.key else None
        raise exc.located(src, _locate(text, exc.table, key)) from None


def load_mission(path: str | os.PathLike | None = None) -> Mission:
    """Read and validate a mission file (default: the shipped landfill mission)."""
    p = Path(path) if path is not None else default_mission_path()
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionFileError("no such file", source=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"unreadable ({exc.__class__.__name__}: {exc})", source=str(p)) from None
    return parse_mission(text, p)


def _build(raw: dict, path: Path) -> Mission:
    for t, v in raw.items():
        if t not in _TABLES:
            if isinstance(v, dict):
                raise _fail(t, None, f"unknown table (allowed: {', '.join(_TABLES)})")
            raise MissionFileError(f"unknown top-level key {t!r} (every key belongs in a table: "
                                   f"{', '.join('[' + x + ']' for x in _TABLES)})")
        if not isinstance(v, dict):
            raise MissionFileError(f"{t!r} must be a table [{t}]")
        for k in v:
            if k not in _TABLES[t]:
                raise _fail(t, k, f"unknown key (allowed in [{t}]: {', '.join(_TABLES[t])})")
    for t, keys in _REQUIRED.items():
        if t not in raw:
            raise MissionFileError(f"missing table [{t}]")
        for k in keys:
            if k not in raw[t]:
                raise _fail(t, None, f"missing key {k!r}")
    o = raw["origin"]
    for k, lim in (("lat", 90.0), ("lon", 180.0)):
        _number("origin", k, o[k], -lim, lim, " deg")
    _number("origin", "alt_amsl_m", o["alt_amsl_m"], -500.0, 9000.0, " m")
    try:
        origin = Geodetic(float(o["lat"]), float(o["lon"]), float(o["alt_amsl_m"]))
    except GeodesyError as exc:
        raise _fail("origin", None, str(exc)) from None
    area = _area(raw["area"], origin)
    a = raw["altitude"]
    altitude = Altitude(a["above_home_m"], a["min_above_ground_m"])
    sysids = raw["team"]["sysids"]
    if not isinstance(sysids, list):
        raise _fail("team", "sysids", f"must be a list of integers, got {sysids!r}")
    team = Team(tuple(sysids))
    mis = raw.get("mission", {})
    prior = mis["prior"]
    if not isinstance(prior, str) or not prior.strip():
        raise _fail("mission", "prior", f'must be a .npz path relative to the file or "uniform", got {prior!r}')
    prior_path = None if prior == "uniform" else (path.parent / prior).resolve()
    kwargs = {k: mis[k] for k in ("n_samples", "steps", "dt_s", "end_action") if k in mis}
    return Mission(path=path.resolve(), name=mis.get("name", path.stem), origin=origin, area=area,
                   altitude=altitude, team=team, prior_path=prior_path, **kwargs)


def describe(mission: Mission) -> str:
    """A few lines a crew reads to check a mission file: frame, area, team, prior."""
    m, o = mission, mission.origin
    x0, x1, y0, y1 = m.domain_m
    area_m2 = abs(_poly.signed_area_m2(m.area.polygon_m))
    lines = [f"mission {m.name!r} ({m.path})",
             f"origin: lat {o.lat_deg:.7f} lon {o.lon_deg:.7f} alt {o.alt_m:.1f} m AMSL (mission frame: x east, y north)",
             f"area: {m.area.kind}, {len(m.area.vertices_m)} vertices, {area_m2 / 1e4:.2f} ha, "
             f"domain x {x0:.1f}..{x1:.1f} m, y {y0:.1f}..{y1:.1f} m, fence margin {m.area.fence_margin_m:g} m"]
    for i, ((la, lo), (x, y)) in enumerate(zip(m.area.vertices_deg, m.area.vertices_m)):
        lines.append(f"  vertex {i}: lat {la:.7f} lon {lo:.7f} = x {x:8.1f} y {y:8.1f} m")
    lines += [f"altitude: {m.altitude.above_home_m:g} m above home, >= {m.altitude.min_above_ground_m:g} m above ground",
              f"team: sysids {list(m.team.sysids)}; N_s {m.n_samples}, M {m.steps} steps of {m.dt_s:g} s "
              f"({m.steps * m.dt_s:g} s), then {m.end_action}",
              f"prior: {'uniform' if m.prior_uniform else m.prior_path}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m comms.missionfile [FILE]``: check a mission file; 0 and its description, or
    2 and the one-line error."""
    import sys
    args = sys.argv[1:] if argv is None else argv
    if len(args) > 1 or (args and args[0].startswith("-")):
        sys.stderr.write("usage: python -m comms.missionfile [MISSION.toml]  (default: the shipped landfill mission)\n")
        return 2
    try:
        m = load_mission(args[0] if args else None)
    except MissionFileError as exc:
        sys.stderr.write(f"mission file: error: {exc}\n")
        return 2
    sys.stdout.write(describe(m) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
