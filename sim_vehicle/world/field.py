"""Ground-truth density fields: the .npz contract of DESIGN.md §7, loading, sampling, saving.

A field is a non-negative density per m² on a regular grid over ``extent``; it is normalized on
load so that ``density.sum() * cell_area_m2 == 1``. Row r is y = ymin + (r + ½)·dy, column c is
x = xmin + (c + ½)·dx (x east, y north).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FieldFileError

__all__ = ["Field", "load_field", "save_field", "make_field"]


@dataclass(frozen=True)
class Field:
    """A normalized density field on a regular grid."""

    density: np.ndarray
    """(ny, nx) float64 density per m², sums to 1 when weighted by the cell area."""
    extent: tuple[float, float, float, float]
    """(xmin, xmax, ymin, ymax) in metres."""

    @property
    def shape(self) -> tuple[int, int]:
        return self.density.shape  # type: ignore[return-value]

    @property
    def dx_m(self) -> float:
        return (self.extent[1] - self.extent[0]) / self.density.shape[1]

    @property
    def dy_m(self) -> float:
        return (self.extent[3] - self.extent[2]) / self.density.shape[0]

    @property
    def cell_area_m2(self) -> float:
        return self.dx_m * self.dy_m

    @property
    def area_m2(self) -> float:
        return (self.extent[1] - self.extent[0]) * (self.extent[3] - self.extent[2])

    @property
    def uniform_density(self) -> float:
        """The density of the uniform distribution over the domain (per m²)."""
        return 1.0 / self.area_m2

    def cell_centers(self) -> np.ndarray:
        """(ny*nx, 2) cell centres in row-major order (matching ``density.ravel()``)."""
        ny, nx = self.density.shape
        xs = self.extent[0] + (np.arange(nx) + 0.5) * self.dx_m
        ys = self.extent[2] + (np.arange(ny) + 0.5) * self.dy_m
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel()])

    def cell_masses(self) -> np.ndarray:
        """(ny*nx,) probability mass of each cell (sums to 1)."""
        return self.density.ravel() * self.cell_area_m2

    def contains(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        x0, x1, y0, y1 = self.extent
        return (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)

    def value_at(self, points: np.ndarray) -> np.ndarray:
        """Bilinear density per m² at (K, 2) points; 0 outside the domain."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        ny, nx = self.density.shape
        fx = (p[:, 0] - self.extent[0]) / self.dx_m - 0.5
        fy = (p[:, 1] - self.extent[2]) / self.dy_m - 0.5
        inside = self.contains(p)
        fx = np.clip(fx, 0.0, nx - 1.0)
        fy = np.clip(fy, 0.0, ny - 1.0)
        c0 = np.minimum(np.floor(fx).astype(np.intp), max(nx - 2, 0))
        r0 = np.minimum(np.floor(fy).astype(np.intp), max(ny - 2, 0))
        c1 = np.minimum(c0 + 1, nx - 1)
        r1 = np.minimum(r0 + 1, ny - 1)
        tx = fx - c0
        ty = fy - r0
        d = self.density
        v = (d[r0, c0] * (1 - tx) * (1 - ty) + d[r0, c1] * tx * (1 - ty)
             + d[r1, c0] * (1 - tx) * ty + d[r1, c1] * tx * ty)
        return np.where(inside, v, 0.0)

    def resampled(self, cell_m: float) -> "Field":
        """The same field on a grid of ``cell_m`` cells (mass-conserving box averaging/bilinear)."""
        x0, x1, y0, y1 = self.extent
        nx = max(1, int(round((x1 - x0) / cell_m)))
        ny = max(1, int(round((y1 - y0) / cell_m)))
        # supersample each target cell 4x4 with bilinear values, then renormalize
        sub = 4
        xs = x0 + (np.arange(nx * sub) + 0.5) * (x1 - x0) / (nx * sub)
        ys = y0 + (np.arange(ny * sub) + 0.5) * (y1 - y0) / (ny * sub)
        gx, gy = np.meshgrid(xs, ys)
        vals = self.value_at(np.column_stack([gx.ravel(), gy.ravel()])).reshape(ny * sub, nx * sub)
        coarse = vals.reshape(ny, sub, nx, sub).mean(axis=(1, 3))
        return make_field(coarse, self.extent)


def make_field(density: np.ndarray, extent) -> Field:
    """Validate and normalize a density grid into a :class:`Field` (raises FieldFileError)."""
    d = np.asarray(density, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] < 2 or d.shape[1] < 2:
        raise FieldFileError(f"density must be a 2-D array of at least 2x2 cells, got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise FieldFileError("density holds non-finite values (NaN or inf)")
    if np.any(d < 0):
        raise FieldFileError(f"density holds negative values (min {d.min():.3g})")
    ext = np.asarray(extent, dtype=np.float64).ravel()
    if ext.shape != (4,) or not np.all(np.isfinite(ext)):
        raise FieldFileError(f"extent must be 4 finite numbers [xmin, xmax, ymin, ymax], got {extent!r}")
    if not (ext[1] > ext[0] and ext[3] > ext[2]):
        raise FieldFileError(f"extent must have xmax > xmin and ymax > ymin, got {ext.tolist()}")
    cell_area = (ext[1] - ext[0]) / d.shape[1] * (ext[3] - ext[2]) / d.shape[0]
    total = d.sum() * cell_area
    if not total > 0:
        raise FieldFileError("density has zero total mass")
    d = d / total
    d.setflags(write=False)
    return Field(density=d, extent=(float(ext[0]), float(ext[1]), float(ext[2]), float(ext[3])))


def load_field(path: str | os.PathLike) -> Field:
    """Load a ground-truth field .npz (keys ``density`` and ``extent``) and normalize it."""
    p = Path(path)
    if not p.is_file():
        raise FieldFileError(f"{p}: field file not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            keys = set(z.files)
            missing = {"density", "extent"} - keys
            if missing:
                raise FieldFileError(f"{p}: missing key(s) {sorted(missing)} (has {sorted(keys)})")
            density = np.array(z["density"])
            extent = np.array(z["extent"])
    except FieldFileError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError from numpy
        raise FieldFileError(f"{p}: not a readable .npz file ({exc.__class__.__name__}: {exc})") from exc
    try:
        return make_field(density, extent)
    except FieldFileError as exc:
        raise FieldFileError(f"{p}: {exc}") from exc


def save_field(path: str | os.PathLike, field: Field) -> None:
    """Write a field .npz following the contract."""
    np.savez_compressed(Path(path), density=np.asarray(field.density),
                        extent=np.asarray(field.extent, dtype=np.float64))
