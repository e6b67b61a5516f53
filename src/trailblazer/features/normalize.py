"""The fixed transform from feature layers to network inputs.

The original research code min–max normalised each layer per site, so the same
slope or height meant different inputs at different sites. Here the transform is
fixed and documented, so a model carries from one site to another:

========== ============================================================ =========
channel    value                                                        range
========== ============================================================ =========
semantic   semantic code / 5 (0 unknown … 1 water; codes ascend by risk) [0, 1]
height     tanh((h − local mean of h) / ``relief_scale_m``): height      (−1, 1)
           relative to its surroundings (Gaussian of σ =
           ``relief_radius_m``), never absolute elevation
slope      slope in degrees / ``slope_scale_deg``, clipped              [0, 2]
intensity  LiDAR intensity already scaled 0–1 by the sensor's range     [0, 1]
========== ============================================================ =========

Missing values (NaN) become 0 in every channel after the transform (the local
mean ignores them: normalised convolution).

Examples
--------
>>> import numpy as np
>>> n = FeatureNormalization()
>>> sem = np.full((4, 5), 3, np.uint8)
>>> h = np.full((4, 5), 2500.0)          # a high site: absolute elevation is irrelevant
>>> x = n.apply(sem, h, np.full((4, 5), 22.5), np.full((4, 5), np.nan), cell_size_m=10.0)
>>> x.shape, [round(float(v), 4) for v in x[:, 0, 0]]
((4, 4, 5), [0.6, -0.0, 0.5, 0.0])
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from trailblazer.errors import InputError
from trailblazer.raster import Raster

__all__ = ["NETWORK_BANDS", "FeatureNormalization", "normalize_stack"]

#: The feature-stack bands the costmap network reads, in channel order.
NETWORK_BANDS: tuple[str, ...] = ("semantic", "height", "slope", "intensity")


def _nan_gaussian(z: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing that ignores NaNs (normalised convolution)."""
    valid = np.isfinite(z)
    filled = np.where(valid, z, 0.0)
    num = ndimage.gaussian_filter(filled, sigma, mode="nearest")
    den = ndimage.gaussian_filter(valid.astype(np.float64), sigma, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den < 1e-6] = np.nan
    return np.asarray(out)


@dataclass(frozen=True)
class FeatureNormalization:
    """Fixed feature → network-input transform (see the module docstring).

    Parameters
    ----------
    semantic_scale : float
        Divisor of the semantic code (5: the highest code, water).
    relief_radius_m : float
        σ in metres of the Gaussian local mean that heights are taken relative to.
    relief_scale_m : float
        Relative height in metres that maps to tanh(1) ≈ 0.76.
    slope_scale_deg : float
        Slope in degrees that maps to 1.
    """

    semantic_scale: float = 5.0
    relief_radius_m: float = 60.0
    relief_scale_m: float = 10.0
    slope_scale_deg: float = 45.0

    @property
    def bands(self) -> tuple[str, ...]:
        """Input bands in channel order."""
        return NETWORK_BANDS

    def apply(
        self,
        semantic: np.ndarray,
        height: np.ndarray,
        slope: np.ndarray,
        intensity: np.ndarray,
        *,
        cell_size_m: float,
    ) -> np.ndarray:
        """Network inputs from the four layers.

        Parameters
        ----------
        semantic : ndarray (..., H, W)
            Semantic codes 0–5.
        height : ndarray (..., H, W)
            Surface elevation in metres (NaN = missing).
        slope : ndarray (..., H, W)
            Slope in degrees.
        intensity : ndarray (..., H, W)
            Intensity scaled 0–1 (NaN where there is no LiDAR).
        cell_size_m : float
            Cell size in metres (sets the relief window in cells).

        Returns
        -------
        ndarray of float32, shape (..., 4, H, W)
        """
        if cell_size_m <= 0:
            raise InputError(f"cell size must be positive, got {cell_size_m}")
        sem = np.asarray(semantic, dtype=np.float64)
        h = np.asarray(height, dtype=np.float64)
        shape = sem.shape
        for name, a in (("height", h), ("slope", slope), ("intensity", intensity)):
            if np.shape(a) != shape:
                raise InputError(f"{name} has shape {np.shape(a)}, semantic has {shape}")
        sigma = self.relief_radius_m / cell_size_m
        flat = h.reshape((-1, *shape[-2:]))
        rel = np.stack([z - _nan_gaussian(z, sigma) for z in flat]).reshape(shape)
        out = np.stack(
            [
                np.clip(sem / self.semantic_scale, 0.0, 1.0),
                np.tanh(rel / self.relief_scale_m),
                np.clip(np.asarray(slope, np.float64) / self.slope_scale_deg, 0.0, 2.0),
                np.clip(np.asarray(intensity, np.float64), 0.0, 1.0),
            ],
            axis=-3,
        )
        result: np.ndarray = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
        return result

    def to_dict(self) -> dict[str, Any]:
        """Parameters as a plain dict (stored in model files)."""
        return {"kind": "FeatureNormalization", **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureNormalization:
        """Inverse of :meth:`to_dict`."""
        params: dict[str, float] = {}
        for k, v in d.items():
            if k == "kind":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(f"feature normalisation parameter {k!r} = {v!r} is not a number")
            params[k] = float(v)
        try:
            return cls(**params)
        except TypeError as exc:
            raise InputError(f"bad feature normalisation parameters {d}: {exc}") from exc


def normalize_stack(stack: Raster, norm: FeatureNormalization | None = None) -> np.ndarray:
    """Network inputs ``(4, H, W)`` float32 from a feature-stack :class:`Raster`."""
    norm = norm or FeatureNormalization()
    dx, dy = stack.grid.cell_size_m
    out: np.ndarray = norm.apply(
        *(stack.band(b) for b in NETWORK_BANDS), cell_size_m=(dx + dy) / 2.0
    )
    return out
