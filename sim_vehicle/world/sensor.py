"""The footprint gas sensor: readings ξ = ρ(x) + ε inside the sensing radius, from the TRUE state.

Each frame samples ``points_per_frame`` locations uniformly in the disc of radius r_s around the
vehicle's true horizontal position and returns offsets from the vehicle plus noisy values. The
noise is N(0, σ²) with σ = ``noise_rel`` × the field's uniform density (so the noise level means
the same thing on any domain size), plus an optional multiplicative part. ``field_scale`` makes
the gas stronger or weaker than the field's density without touching the additive noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .field import Field

__all__ = ["SensorConfig", "SensorFrame", "FootprintSensor"]


@dataclass(frozen=True)
class SensorConfig:
    """Footprint sensor model."""

    radius_m: float = 10.0
    """Sensing radius r_s (m)."""
    points_per_frame: int = 16
    """Readings per frame (locations drawn uniformly in the footprint disc)."""
    noise_rel: float = 0.15
    """Additive noise std as a multiple of the uniform density (σ_sensor / ρ_uniform)."""
    noise_mult: float = 0.1
    """Multiplicative noise std (fraction of the true value)."""
    field_scale: float = 1.0
    """The gas is this many times the field's density (a source of the same shape, ten times
    stronger or weaker); the additive noise does not scale with it (it is the sensor's)."""

    def __post_init__(self) -> None:
        for name in ("radius_m", "noise_rel", "noise_mult", "field_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"SensorConfig.{name} must be a non-negative finite number, got {v!r}")
        if not self.field_scale > 0:
            raise ValueError(f"SensorConfig.field_scale must be positive, got {self.field_scale!r}")


@dataclass(frozen=True)
class SensorFrame:
    """One footprint frame."""

    offsets_m: np.ndarray
    """(K, 2) east/north offsets of the readings from the vehicle's true position (m)."""
    values: np.ndarray
    """(K,) noisy density readings (per m²; may be slightly negative from noise)."""


class FootprintSensor:
    """Simulated footprint sensor; pure apart from the RNG passed to :meth:`read`."""

    def __init__(self, config: SensorConfig = SensorConfig()):
        if config.radius_m <= 0 or config.points_per_frame <= 0:
            raise ValueError("sensor radius and points per frame must be positive")
        self.config = config

    def read(self, true_pos_m: np.ndarray, field: Field, rng: np.random.Generator) -> SensorFrame:
        c = self.config
        k = c.points_per_frame
        r = c.radius_m * np.sqrt(rng.random(k))
        th = 2 * np.pi * rng.random(k)
        offsets = np.column_stack([r * np.cos(th), r * np.sin(th)])
        pts = np.asarray(true_pos_m, float)[:2] + offsets
        truth = field.value_at(pts) * c.field_scale
        sigma = c.noise_rel * field.uniform_density
        vals = truth * (1.0 + c.noise_mult * rng.standard_normal(k)) + sigma * rng.standard_normal(k)
        return SensorFrame(offsets_m=offsets, values=vals)
