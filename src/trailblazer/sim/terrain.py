"""Procedural terrain: multi-octave (fractal) noise with ridges and valleys.

Noise is made by spectral synthesis: white noise shaped in the Fourier domain
by a power law ``|f|^-beta`` sums every octave at once (one FFT per field),
which is far cheaper than adding up interpolated lattices octave by octave.

Examples
--------
>>> rng = np.random.default_rng(0)
>>> n = fractal_noise((32, 48), rng)
>>> n.shape, round(float(n.std()), 6)
((32, 48), 1.0)
>>> z = terrain_height((32, 32), 4.0, np.random.default_rng(1), relief_m=20.0)
>>> bool(np.isfinite(z).all())
True
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from trailblazer.errors import InputError

__all__ = ["fractal_noise", "ridged_noise", "terrain_height", "slope_deg"]


def fractal_noise(
    shape: tuple[int, int],
    rng: np.random.Generator,
    *,
    beta: float = 2.6,
    min_wavelength_cells: float = 2.0,
) -> np.ndarray:
    """Zero-mean, unit-variance fractal noise.

    Parameters
    ----------
    shape : (rows, cols)
    rng : numpy Generator
    beta : float
        Spectral exponent: the power at frequency ``f`` is ``f^-beta`` (about 2–3
        for natural terrain; larger is smoother).
    min_wavelength_cells : float
        Shortest wavelength kept, in cells (the finest octave).

    Returns
    -------
    ndarray of float64, shape ``shape``
    """
    h, w = (int(v) for v in shape)
    if h < 1 or w < 1:
        raise InputError(f"noise shape must be positive, got {shape}")
    # Pad by half the size so the periodic FFT field does not visibly wrap.
    ph, pw = h + (h + 1) // 2, w + (w + 1) // 2
    amp = _amplitude(ph, pw, float(beta), float(min_wavelength_cells))
    white = rng.standard_normal((2, *amp.shape), dtype=np.float32)
    spec = (white[0] + 1j * white[1]) * amp
    field = np.fft.irfft2(spec, s=(ph, pw))[:h, :w]
    field -= field.mean()
    sd = field.std()
    out: np.ndarray = field / sd if sd > 0 else field
    return out


@lru_cache(maxsize=64)
def _amplitude(ph: int, pw: int, beta: float, min_wavelength_cells: float) -> np.ndarray:
    """Spectral amplitude ``|f|^(-beta/2)`` on the rfft grid (cached, read-only)."""
    fy = np.fft.fftfreq(ph)[:, None]
    fx = np.fft.rfftfreq(pw)[None, :]
    f = np.hypot(fy, fx)
    amp = np.zeros_like(f)
    keep = (f > 0) & (f <= 1.0 / min_wavelength_cells)
    amp[keep] = f[keep] ** (-beta / 2.0)
    amp.flags.writeable = False
    out: np.ndarray = amp
    return out


def ridged_noise(
    shape: tuple[int, int], rng: np.random.Generator, *, beta: float = 2.2
) -> np.ndarray:
    """Ridged noise in [0, 1]: sharp crests where a noise field crosses zero.

    Returns
    -------
    ndarray of float64, shape ``shape``
    """
    n = fractal_noise(shape, rng, beta=beta)
    r = 1.0 - np.minimum(np.abs(n), 2.0) / 2.0
    return np.asarray(r**3)


def terrain_height(
    shape: tuple[int, int],
    cell_size_m: float,
    rng: np.random.Generator,
    *,
    relief_m: float = 20.0,
    ridge_weight: float = 0.6,
    base_m: float = 200.0,
) -> np.ndarray:
    """Ground elevation in metres: fractal hills plus ridges and a regional tilt.

    Parameters
    ----------
    shape : (rows, cols)
    cell_size_m : float
        Cell size in metres (the tilt is expressed per metre).
    rng : numpy Generator
    relief_m : float
        Standard deviation of the hills, in metres.
    ridge_weight : float
        Share of ridged noise (0: rolling hills only).
    base_m : float
        Mean elevation.

    Returns
    -------
    ndarray of float64, shape ``shape``, metres
    """
    if cell_size_m <= 0:
        raise InputError(f"cell size must be positive, got {cell_size_m}")
    hills = fractal_noise(shape, rng, beta=3.0)
    ridges = ridged_noise(shape, rng)
    z = relief_m * ((1.0 - ridge_weight) * hills + ridge_weight * 2.0 * (ridges - ridges.mean()))
    rows, cols = np.indices(shape, dtype=np.float64)
    gy, gx = rng.normal(0.0, 0.04, size=2)  # regional tilt, m per m (about 2 degrees)
    z += (gy * rows + gx * cols) * cell_size_m
    return np.asarray(z + base_m)


def slope_deg(z: np.ndarray, cell_size_m: float) -> np.ndarray:
    """Slope in degrees of a regular-grid elevation model (central differences).

    Parameters
    ----------
    z : ndarray (H, W)
        Elevation in metres.
    cell_size_m : float
        Cell size in metres.

    Returns
    -------
    ndarray of float64 (H, W), degrees in [0, 90)
    """
    if min(z.shape) < 2:
        return np.zeros(z.shape, dtype=np.float64)
    dzy, dzx = np.gradient(np.asarray(z, dtype=np.float64), cell_size_m)
    out: np.ndarray = np.degrees(np.arctan(np.hypot(dzx, dzy)))
    return out
