"""A kernel estimator of the gas distribution (in the spirit of Kernel DM+V, Lilienthal et al.,
IROS 2009), on a cell grid over the survey area.

Each reading r_i at x_i spreads over the cells c within ``cutoff_sigmas`` kernel widths with the
weight w_ic = exp(−‖x_i − c‖² / 2σ_k²) (peak 1). Per cell the sufficient statistics are

    Ω_c = Σ_i w_ic,   S1_c = Σ_i w_ic r_i,   S2_c = Σ_i w_ic r_i²

so that maps of different agents (origins) add exactly (``onboard.core.fusion``). From them:
the weighted mean r_c = S1/Ω (by default the intercept of a local-linear fit of the readings where
that is lower, which needs seven position moments more: ``ll_intercept``), the weighted variance
v_c = S2/Ω − (S1/Ω)², the confidence
α_c = 1 − exp(−Ω_c² / σ_Ω²), and the blend with the prior map value p_c:

    mean_c = α_c · r̃_c + (1 − α_c) · p_c,     var_c = α_c · se_c² + (1 − α_c) · prior_var

where se_c² = max(v_c, σ_noise²) / max(Ω_c, 1) is the standard error of r_c and r̃_c is the
measured mean where it is a detection, r_c > detect_z · se_c (then shrunk by noise_z · se_c,
0 by default), and 0 elsewhere: a cell of noise around zero gives zero mass (readings are never
clipped; clipping noise at zero and averaging is what biases a running mean upward), and a cell
that holds gas keeps its unbiased mean. Unread cells (Ω = 0, α = 0) keep the prior;
read cells forget it. Values are in relative units (density / uniform density), as in the core.

The reported map (not the drive's) has three more parts (sessions 11-12; docs/ALGORITHM.md):

- the wide kernel (``wide_kernel_m``): a cell's prior value is first lowered to what a wider
  kernel reads there, where that is less (``wide_prior``), so a cell its own kernel hardly reached
  takes what the readings around it say;
- the prior cap (``prior_cap_z``): a read cell's prior value is at most max(r_c, 0) +
  prior_cap_z · se_c, so readings that contradict the prior take it out of the blend while α_c is
  still small (``estimate(..., report=True)``);
- the fine layer (``fine_cells``): the same statistics on a grid of half the cell size with a
  narrower kernel, kept and exchanged only for the children of the ``fine_cells`` detected cells of
  highest mean; inside that region the map takes the fine layer's shape and keeps the coarse
  map's mass (``refined_map``). A compact source spread over 4 m cells by a 3 m kernel costs
  ~1.5 m of W2 on its own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .errors import ConfigError

__all__ = ["KernelConfig", "KernelGrid", "KernelStats", "KernelMap", "grid_for", "empty_stats",
           "fold", "fold_window", "usable_readings", "estimate", "ll_intercept", "prior_budget_scale", "prior_density",
           "MOMENTS", "detected", "wide_prior", "fine_config", "fine_grid", "fine_parent", "fine_children",
           "fine_region", "refined_map"]


@dataclass(frozen=True)
class KernelConfig:
    """Parameters of the kernel estimator (defaults: docs/COMPARISON.md, "Kernel estimator")."""

    cell_m: float = 4.0
    """Cell size of the estimator's grid (m)."""
    kernel_m: float = 3.0
    """σ_k: standard deviation of the Gaussian kernel a reading spreads with (m)."""
    cutoff_sigmas: float = 3.0
    """Cells farther than this many σ_k from a reading get no weight."""
    sigma_omega: float = 3.0
    """σ_Ω: confidence scale, α = 1 − exp(−Ω²/σ_Ω²)."""
    detect_z: float = 3.0
    """A cell's measured mean counts as mass only when it exceeds this many standard errors
    (a detection); below, the cell holds no gas."""
    noise_z: float = 0.0
    """A detected mean is shrunk by this many standard errors (0: kept as measured)."""
    sensor_noise_rel: float = 0.15
    """Noise std of one reading (relative units): the floor of a cell's variance."""
    prior_var_rel: float = 1.0
    """Variance (relative units²) of a cell that was never read."""
    prior_support_m: float = 10.0
    """A prior point spreads its mass over the cells within this radius that are nearest to it."""
    explore_weight: float = 1.0
    """κ: an unread cell's exploration density in units of the map's mean density (the drive's
    target is mean / mean(mean) + κ·(1 − α); 0 turns exploration off)."""
    local_linear: bool = True
    """Each cell's measured mean is the intercept of a local-linear fit (Fan 1993) of the readings
    in its kernel, r(x) ≈ a + b·(x − c), instead of their weighted mean (Kernel DM+V's local
    constant), where it is lower. Agents dwell where the gas is, so a shoulder cell's readings
    come mostly from its stronger side and their weighted mean overstates it (the design bias);
    the slope b takes that up. An intercept above the weighted mean is an extrapolation (a
    track's edge) or noise, so it is not taken. Needs seven position moments more per cell
    (``KernelStats.mom``), kept by the origin only: the wire carries each origin's intercept
    (``fusion.Block.ll``)."""
    ll_ridge: float = 0.2
    """Ridge on the slope of the local-linear fit, in units of σ_k² · Ω: where the readings do not
    span the kernel (one edge, one line) the slope shrinks to 0 and the fit to the weighted mean."""
    prior_budget: bool = False
    """The prior's mass is a budget the readings draw on: the prior value of the cells not yet
    read is scaled by s = min(1, (1 − M_read) / P_unread), where M_read is the mass the read cells
    hold (α·r̃) and P_unread the prior mass left in the unread share (1 − α)·p, both in units of
    the domain's total (the relative unit's mass is 1). A source found beside the prior's
    displaced copy of it then takes that copy's mass instead of adding to it; the prior is never
    inflated (s ≤ 1), so where the readings find less than the prior expected the blend is the
    plain one."""
    prior_cap_z: float = 0.5
    """In the reported map (not the drive's), a read cell's prior value is capped at what its
    readings allow, max(r, 0) + prior_cap_z · se (r their weighted mean, se its standard error):
    readings that contradict the prior (it claims more gas than they admit) take the prior's share
    out of the blend even while Ω, and so α, is still low. Where the readings agree with the prior,
    or the cell was never read, the prior is kept as it is. It never adds mass. The drive keeps the
    plain blend: a prior the readings doubt still draws agents to read it again. 0: off."""
    wide_kernel_m: float = 16.0
    """In the reported map (not the drive's), a cell's prior value is first lowered to a wider
    kernel's reading of the same statistics where that holds less, min(p, α_w · r̃_w + (1 − α_w) · p),
    before the cell's own blend (:func:`wide_prior`; it never adds mass). The wider kernel is the
    team statistics smoothed on the grid by a Gaussian of this std (m), so it is
    sqrt(σ_k² + wide_kernel_m²) wide, with the same detection rule and σ_Ω. A cell its own kernel
    barely reached (the edge of the area) then takes what the readings around it say before it
    falls back on the prior; a cell no reading reached within ~3 widths keeps the prior. 0: off
    (session 12: 16 m, tuned on seeds 100-109; docs/COMPARISON.md, "Session 12")."""
    fine_cells: int = 64
    """The reported map refines this many cells (the detected cells with the highest mean) onto a
    grid of half the cell size, read with its own kernel ``fine_kernel_m``: a second, sparse layer
    of the same statistics (:func:`fine_config`, :func:`refined_map`). The drive keeps the coarse
    grid. 0: no fine layer."""
    fine_kernel_m: float = 1.0
    """σ_k of the fine layer (m)."""
    virtual_peak_ratio: float = 0.5
    """σ_max of the virtual std (MLP-AdaptiveStd, ``d2oc-ai-kernel``) in the drive's units, as a
    share of the map's peak (the 99th percentile of mean / mean(mean), at least 1): a point long
    unread scores up to c2 · (ratio · peak)², whatever the field's strength (the rule that
    replaces the absolute σ_max = 80 of the sample map)."""

    def __post_init__(self) -> None:
        for name in ("cell_m", "kernel_m", "cutoff_sigmas", "sigma_omega", "sensor_noise_rel",
                     "prior_var_rel", "prior_support_m", "ll_ridge", "fine_kernel_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"KernelConfig.{name} must be a positive finite number, got {v!r}")
        for name in ("detect_z", "noise_z", "explore_weight", "virtual_peak_ratio", "prior_cap_z",
                     "wide_kernel_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"KernelConfig.{name} must be a non-negative finite number, got {v!r}")
        if not (isinstance(self.fine_cells, int) and not isinstance(self.fine_cells, bool)
                and 0 <= self.fine_cells <= 4096):
            raise ConfigError(f"KernelConfig.fine_cells must be an integer in 0..4096, got {self.fine_cells!r}")
        for name in ("local_linear", "prior_budget"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"KernelConfig.{name} must be true or false, got {getattr(self, name)!r}")

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


@dataclass(frozen=True)
class KernelGrid:
    """The cell grid over the domain (row-major, y rows of x cells)."""

    domain_m: tuple[float, float, float, float]
    nx: int
    ny: int
    dx: float
    dy: float
    centres: np.ndarray = field(repr=False)
    """(G, 2) cell centres (m)."""

    @property
    def n_cells(self) -> int:
        return self.nx * self.ny

    @property
    def cell_area_m2(self) -> float:
        return self.dx * self.dy


_GRIDS: dict[tuple, KernelGrid] = {}


def grid_for(domain_m, cell_m: float) -> KernelGrid:
    x0, x1, y0, y1 = (float(v) for v in domain_m)
    nx, ny = max(1, int(round((x1 - x0) / cell_m))), max(1, int(round((y1 - y0) / cell_m)))
    return _grid(domain_m, nx, ny)


def _grid(domain_m, nx: int, ny: int) -> KernelGrid:
    """The nx × ny grid over ``domain_m`` (cached)."""
    key = (tuple(float(v) for v in domain_m), int(nx), int(ny))
    g = _GRIDS.get(key)
    if g is None:
        x0, x1, y0, y1 = key[0]
        if nx * ny > 65535:
            raise ConfigError(f"grid of {nx}x{ny} cells exceeds 65535 (the wire's cell index)")
        dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
        gx, gy = np.meshgrid(x0 + (np.arange(nx) + 0.5) * dx, y0 + (np.arange(ny) + 0.5) * dy)
        g = _GRIDS[key] = KernelGrid(key[0], nx, ny, dx, dy, np.column_stack([gx.ravel(), gy.ravel()]))
    return g


MOMENTS = ("sx", "sy", "sxx", "sxy", "syy", "tx", "ty")
"""The position moments of ``KernelStats.mom``, rows in this order: Σw·dx, Σw·dy, Σw·dx², Σw·dx·dy,
Σw·dy², Σw·dx·r, Σw·dy·r, with (dx, dy) the reading's offset from the cell centre (m)."""


@dataclass
class KernelStats:
    """Sufficient statistics on the grid (mutable; owned by one agent): one origin's (exact, with
    the position moments ``mom``) or a sum over origins (with ``sl`` instead)."""

    omega: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    mom: np.ndarray | None = None
    """(7, G) position moments (``MOMENTS``) of an origin's own readings, or None."""
    sl: np.ndarray | None = None
    """(G,) Σ over origins of Ω · that origin's local-linear intercept, or None."""

    def copy(self) -> "KernelStats":
        return KernelStats(self.omega.copy(), self.s1.copy(), self.s2.copy(),
                           None if self.mom is None else self.mom.copy(),
                           None if self.sl is None else self.sl.copy())

    def __iadd__(self, other: "KernelStats") -> "KernelStats":
        """Adds what both hold; a part only one of them holds is dropped."""
        self.omega += other.omega
        self.s1 += other.s1
        self.s2 += other.s2
        self.mom = None if self.mom is None or other.mom is None else self.mom + other.mom
        self.sl = None if self.sl is None or other.sl is None else self.sl + other.sl
        return self


def empty_stats(g: KernelGrid) -> KernelStats:
    z = np.zeros(g.n_cells)
    return KernelStats(z.copy(), z.copy(), z.copy(), np.zeros((len(MOMENTS), g.n_cells)))


def ll_intercept(st: KernelStats, cfg: KernelConfig, cells: np.ndarray | slice | None = None) -> np.ndarray:
    """The local-linear fit's intercept per cell from exact statistics with moments (0 where
    unread): the weighted least-squares a of r ≈ a + b·(x − c), ridge λ = ll_ridge·σ_k²·Ω on b.
    (G,), or for the cells ``cells`` (indices or a slice) only."""
    if cells is None:
        om, s1, (sx, sy, sxx, sxy, syy, tx, ty) = st.omega, st.s1, st.mom
    else:
        om, s1, (sx, sy, sxx, sxy, syy, tx, ty) = st.omega[cells], st.s1[cells], st.mom[:, cells]
    lam = cfg.ll_ridge * cfg.kernel_m ** 2 * om
    bxx, byy = sxx + lam, syy + lam
    det = bxx * byy - sxy * sxy
    read = (om > 0) & (det > 0)
    safe = np.where(read, det, 1.0)
    # Schur complement of the slope block: a = (T0 − cᵀB⁻¹t) / (S0 − cᵀB⁻¹c), c = (Sx, Sy)
    ux = (byy * sx - sxy * sy) / safe
    uy = (bxx * sy - sxy * sx) / safe
    den = om - (ux * sx + uy * sy)
    num = s1 - (ux * tx + uy * ty)
    ok = read & (den > 1e-12 * np.maximum(om, 1e-300))
    return np.where(ok, num / np.where(ok, den, 1.0), np.where(om > 0, s1 / np.where(om > 0, om, 1.0), 0.0))


_STENCILS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _stencil(g: KernelGrid, cfg: KernelConfig) -> tuple[np.ndarray, np.ndarray]:
    r = cfg.cutoff_sigmas * cfg.kernel_m
    key = (g.dx, g.dy, r)
    out = _STENCILS.get(key)
    if out is None:
        kx, ky = int(math.ceil(r / g.dx)) + 1, int(math.ceil(r / g.dy)) + 1
        ox, oy = np.meshgrid(np.arange(-kx, kx + 1), np.arange(-ky, ky + 1))
        ox, oy = ox.ravel(), oy.ravel()
        # a reading anywhere in its cell [0, dx) x [0, dy) lies at least this far from the centre
        # of the cell (ox, oy) away; offsets beyond the cutoff (with a margin) never get weight
        gap_x = np.maximum(np.maximum((ox + 0.5) * g.dx - g.dx, -(ox + 0.5) * g.dx), 0.0)
        gap_y = np.maximum(np.maximum((oy + 0.5) * g.dy - g.dy, -(oy + 0.5) * g.dy), 0.0)
        near = gap_x * gap_x + gap_y * gap_y <= r * r * (1.0 + 1e-9) + 1e-9
        out = _STENCILS[key] = (ox[near], oy[near])
    return out


def fold(st: KernelStats, g: KernelGrid, cfg: KernelConfig, positions_m: np.ndarray,
         values_rel: np.ndarray) -> int:
    """Add readings (positions (K, 2) m, values (K,) relative units, unclipped) to ``st`` in place.
    Readings outside the domain or not finite are skipped; returns how many were used."""
    return fold_window(st, g, cfg, positions_m, values_rel)[0]


def usable_readings(g: KernelGrid, positions_m: np.ndarray, values_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The readings a fold uses, as (positions (K, 2), values (K,)) float64: finite values at
    positions inside the domain (edges included)."""
    p = np.asarray(positions_m, float).reshape(-1, 2)
    v = np.asarray(values_rel, float).ravel()
    x0, x1, y0, y1 = g.domain_m
    # a NaN fails every comparison and an infinity the domain's: the range test also drops them
    ok = np.isfinite(v) & (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
    if not ok.all():
        p, v = p[ok], v[ok]
    return p, v


def fold_window(st: KernelStats, g: KernelGrid, cfg: KernelConfig, positions_m: np.ndarray,
                values_rel: np.ndarray) -> tuple[int, slice]:
    """:func:`fold`, also returning the slice of cells it may have changed (every cell outside it
    is untouched; empty when no reading was used). Each reading spreads over the stencil cells
    within ``cutoff_sigmas`` kernel widths with weight exp(−d² / 2σ²): Ω, Σwr, Σwr² (and the
    position moments ``mom``) per cell. The loop is compiled (``kernel_loops.fold_into``) and
    gives what the numpy code before it gave, to the bit."""
    p, v = usable_readings(g, positions_m, values_rel)
    if len(v) == 0:
        return 0, slice(0, 0)
    x0, _, y0, _ = g.domain_m
    ox, oy = _stencil(g, cfg)
    with_mom = st.mom is not None
    lo, hi = _loops().fold_into(
        np.ascontiguousarray(p), np.ascontiguousarray(v), ox, oy, float(x0), float(y0), float(g.dx),
        float(g.dy), int(g.nx), int(g.ny), float((cfg.cutoff_sigmas * cfg.kernel_m) ** 2),
        float(2.0 * cfg.kernel_m ** 2), st.omega, st.s1, st.s2, st.mom if with_mom else _NO_MOM, with_mom)
    return int(len(v)), slice(lo, hi)


_NO_MOM = np.zeros((7, 0))


def _loops():
    """The compiled loops (``kernel_loops``: the fold, the drive's nearest point), imported on first
    use (numba costs ~0.4 s to import)."""
    from . import kernel_loops
    return kernel_loops


def warm() -> None:
    """Compile (or load from numba's cache) the fold and the drive's nearest-point search now,
    not inside the first frame."""
    st = KernelStats(np.zeros(4), np.zeros(4), np.zeros(4), np.zeros((7, 4)))
    ox = oy = np.zeros(1, np.int64)
    for mom, with_mom in ((st.mom, True), (_NO_MOM, False)):
        _loops().fold_into(np.ones((1, 2)), np.ones(1), ox, oy, 0.0, 0.0, 1.0, 1.0, 2, 2, 1.0, 1.0,
                           st.omega, st.s1, st.s2, mom, with_mom)
    _loops().nearest_index(np.zeros((1, 2)), np.zeros((1, 2)))


@dataclass(frozen=True)
class KernelMap:
    """The estimate on the grid (relative units)."""

    mean: np.ndarray
    """(G,) blended mean, ≥ 0."""
    var: np.ndarray
    """(G,) variance of that mean (prior variance where unread)."""
    alpha: np.ndarray
    """(G,) confidence in [0, 1) (0 where never read)."""
    raw_mean: np.ndarray
    """(G,) the measured mean r_c (0 where unread), unshrunk and unclipped: the readings' weighted
    mean, or the local-linear intercept where that is lower (``KernelConfig.local_linear``)."""
    lc_mean: np.ndarray | None = None
    """(G,) with the local-linear estimator, the map the readings' weighted means would give
    (Kernel DM+V's local constant); the drive reads its peak from it (``kernel_drive.map_peak``).
    None: ``mean`` is that map."""


def _mean_se2(st: KernelStats, cfg: KernelConfig):
    """(read, Ω where read else 1, weighted mean r, squared standard error of r) per cell."""
    om = st.omega
    read = om > 0
    safe = np.where(read, om, 1.0)
    r = np.where(read, st.s1 / safe, 0.0)
    v = np.where(read, np.maximum(st.s2 / safe - r * r, 0.0), 0.0)
    return read, safe, r, np.maximum(v, cfg.sensor_noise_rel ** 2) / np.maximum(om, 1.0)


def detected(st: KernelStats, cfg: KernelConfig) -> np.ndarray:
    """(G,) bool: the cells whose weighted mean is a detection, r > detect_z · se."""
    _, _, r, se2 = _mean_se2(st, cfg)
    return r > cfg.detect_z * np.sqrt(se2)


def estimate(st: KernelStats, prior_rel: np.ndarray, cfg: KernelConfig, report: bool = False) -> KernelMap:
    """The Kernel DM+V map of statistics ``st`` blended with the prior density ``prior_rel``;
    ``report``: the reported map's estimate (``KernelConfig.prior_cap_z`` applies)."""
    om = st.omega
    read, safe, r, se2 = _mean_se2(st, cfg)
    se = np.sqrt(se2)
    alpha = 1.0 - np.exp(-(om * om) / cfg.sigma_omega ** 2)

    if cfg.prior_cap_z > 0 and report:
        prior_rel = np.minimum(prior_rel, np.where(read, np.maximum(r, 0.0) + cfg.prior_cap_z * se, np.inf))

    def blend(r: np.ndarray, prior: np.ndarray) -> np.ndarray:
        shrunk = np.where(r > cfg.detect_z * se, np.maximum(r - cfg.noise_z * se, 0.0), 0.0)
        if cfg.prior_budget:
            prior = prior * prior_budget_scale(alpha * shrunk, (1.0 - alpha) * prior)
        return alpha * shrunk + (1.0 - alpha) * prior

    var = alpha * se2 + (1.0 - alpha) * cfg.prior_var_rel
    if cfg.local_linear and (st.sl is not None or st.mom is not None):
        # the fit may take the design bias out, never put mass in: an intercept above the
        # weighted mean is an extrapolation (a track's edge) or noise
        ll = np.where(read, st.sl / safe, 0.0) if st.sl is not None else ll_intercept(st, cfg)
        r_ll = np.minimum(ll, r)
        return KernelMap(blend(r_ll, prior_rel), var, alpha, r_ll, blend(r, prior_rel))
    return KernelMap(blend(r, prior_rel), var, alpha, r)


def wide_prior(st: KernelStats, prior_rel: np.ndarray, g: KernelGrid, cfg: KernelConfig) -> np.ndarray:
    """The prior blended with the wide kernel's map where that holds less (``KernelConfig.
    wide_kernel_m``): min(p, α_w · r̃_w + (1 − α_w) · p), with the statistics Ω, S1, S2 smoothed on
    ``st``'s grid by a normalized Gaussian of that std (zero outside the area), then the detection
    rule and α of :func:`estimate` on them. It never adds mass: a strong source's readings, smoothed
    16 m out, would otherwise put gas in the unread cells around it until they are read (tuning seed
    101 of ``hidden``, step 1500: 16.9 m against 2.4 m). A normalized
    smoothing scales each reading's weight by σ_k² / (σ_k² + σ_w²), as σ_Ω would scale with the
    kernel's area (:func:`fine_config`), so the same σ_Ω applies. The reported map passes this as
    the prior of ``estimate(..., report=True)``, whose cap then applies to it. (G,), relative units."""
    sig = (cfg.wide_kernel_m / g.dy, cfg.wide_kernel_m / g.dx)

    def smooth(a: np.ndarray) -> np.ndarray:
        return ndimage.gaussian_filter(a.reshape(g.ny, g.nx), sig, mode="constant", truncate=3.0).ravel()

    wide = KernelStats(np.maximum(smooth(st.omega), 0.0), smooth(st.s1), np.maximum(smooth(st.s2), 0.0))
    _, _, r, se2 = _mean_se2(wide, cfg)
    alpha = 1.0 - np.exp(-(wide.omega * wide.omega) / cfg.sigma_omega ** 2)
    shrunk = np.where(r > cfg.detect_z * np.sqrt(se2), np.maximum(r, 0.0), 0.0)
    return np.minimum(prior_rel, alpha * shrunk + (1.0 - alpha) * prior_rel)


def prior_budget_scale(read_rel: np.ndarray, unread_prior_rel: np.ndarray) -> float:
    """s = min(1, (1 − M_read) / P_unread) of ``KernelConfig.prior_budget``: the masses are the
    cells' means of the read share α·r̃ and the unread prior share (1 − α)·p (relative units, whose
    whole domain holds 1). 1 where nothing of the prior is left unread."""
    p_unread = float(np.mean(unread_prior_rel))
    if not p_unread > 0:
        return 1.0
    left = max(1.0 - float(np.mean(read_rel)), 0.0)
    return min(1.0, left / p_unread)


def prior_density(points_m: np.ndarray, weights: np.ndarray, g: KernelGrid, cfg: KernelConfig,
                  uniform_density: float) -> np.ndarray:
    """The prior map as a density per cell (relative units): each prior point's mass spread evenly
    over the cells nearest to it within ``prior_support_m`` (as ``core.samples.from_prior``
    gives a point its clipped Voronoi area). Cells beyond every point's support get 0."""
    pts = np.asarray(points_m, float).reshape(-1, 2)
    w = np.clip(np.asarray(weights, float).ravel(), 0.0, None)
    if len(w) == 0 or not w.sum() > 0:
        return np.zeros(g.n_cells)
    w = w / w.sum()
    d, owner = cKDTree(pts).query(g.centres, distance_upper_bound=cfg.prior_support_m)
    has = owner < len(pts)
    cnt = np.bincount(owner[has], minlength=len(pts)).astype(float)
    # a point whose support holds no cell centre gives its mass to the cell it lies in
    lonely = np.flatnonzero((cnt == 0) & (w > 0))
    mass = np.zeros(g.n_cells)
    np.add.at(mass, np.flatnonzero(has), (w / np.maximum(cnt, 1.0))[owner[has]])
    if len(lonely):
        x0, _, y0, _ = g.domain_m
        cx = np.clip(((pts[lonely, 0] - x0) // g.dx).astype(int), 0, g.nx - 1)
        cy = np.clip(((pts[lonely, 1] - y0) // g.dy).astype(int), 0, g.ny - 1)
        np.add.at(mass, cy * g.nx + cx, w[lonely])
    return mass / (g.cell_area_m2 * uniform_density)


# ---------------------------------------------------------------------------------------------
# the fine layer of the reported map (``KernelConfig.fine_cells``)

def fine_config(cfg: KernelConfig) -> KernelConfig:
    """The fine layer's estimator: half the cell size, σ_k = ``fine_kernel_m`` and σ_Ω scaled with
    σ_k² (a reading's weight sum over a patch of cells scales with the kernel's area, so the same
    readings give the same confidence)."""
    return replace(cfg, cell_m=cfg.cell_m / 2.0, kernel_m=cfg.fine_kernel_m,
                   sigma_omega=cfg.sigma_omega * (cfg.fine_kernel_m / cfg.kernel_m) ** 2, fine_cells=0)


def fine_grid(g: KernelGrid) -> KernelGrid:
    """The grid of half ``g``'s cell size over the same domain (four fine cells per cell)."""
    return _grid(g.domain_m, 2 * g.nx, 2 * g.ny)


def fine_parent(g: KernelGrid) -> np.ndarray:
    """(4G,) the cell of ``g`` each cell of ``fine_grid(g)`` lies in."""
    fx, fy = np.meshgrid(np.arange(2 * g.nx) // 2, np.arange(2 * g.ny) // 2)
    return (fy * g.nx + fx).ravel()


def fine_children(g: KernelGrid, cells: np.ndarray) -> np.ndarray:
    """The fine cells (ascending) of the cells ``cells`` of ``g``."""
    cells = np.asarray(cells, np.intp)
    cy, cx = np.divmod(cells, g.nx)
    fx = (2 * cx[:, None] + np.array([0, 1, 0, 1])[None, :])
    fy = (2 * cy[:, None] + np.array([0, 0, 1, 1])[None, :])
    return np.sort((fy * 2 * g.nx + fx).ravel())


def fine_region(st: KernelStats, km: KernelMap, cfg: KernelConfig) -> np.ndarray:
    """The cells the fine layer refines (ascending): of the detected cells, the ``fine_cells``
    with the highest mean."""
    det = np.flatnonzero(detected(st, cfg))
    if cfg.fine_cells == 0 or len(det) == 0:
        return det[:0]
    top = det[np.argsort(-km.mean[det], kind="stable")[: cfg.fine_cells]]
    return np.sort(top)


def refined_map(g: KernelGrid, km: KernelMap, region: np.ndarray, fine_mean: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The map as cells and their masses (relative units · m²): the coarse cells outside
    ``region``, and inside it the fine cells with the fine layer's shape ``fine_mean`` (4G,),
    scaled so that each connected patch of the region (cells touching by side or corner) holds
    its coarse mass: the fine layer places the mass within a patch, the exact coarse fusion says
    how much each patch holds (mass never moves between separate sources). A patch where the
    fine layer holds nothing stays coarse."""
    fg = fine_grid(g)
    region = np.asarray(region, np.intp)
    coarse_mass = km.mean * g.cell_area_m2
    if len(region) == 0:
        return g.centres, coarse_mass
    mask = np.zeros(g.n_cells, bool)
    mask[region] = True
    lab, n = ndimage.label(mask.reshape(g.ny, g.nx), structure=np.ones((3, 3), int))
    patch = lab.ravel()[region] - 1
    kids = fine_children(g, region)
    parent = fine_parent(g)[kids]
    kid_patch = lab.ravel()[parent] - 1
    fm = np.maximum(fine_mean[kids], 0.0) * fg.cell_area_m2
    want = np.bincount(patch, weights=coarse_mass[region], minlength=n)
    have = np.bincount(kid_patch, weights=fm, minlength=n)
    ok = (have > 0) & (want > 0)
    refine = ok[patch]
    if not refine.any():
        return g.centres, coarse_mass
    keep = np.ones(g.n_cells, bool)
    keep[region[refine]] = False
    take = ok[kid_patch]
    scale = np.where(ok, want / np.where(ok, have, 1.0), 0.0)
    return (np.vstack([g.centres[keep], fg.centres[kids[take]]]),
            np.concatenate([coarse_mass[keep], (fm * scale[kid_patch])[take]]))
