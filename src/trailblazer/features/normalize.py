"""The fixed transform from feature layers to network inputs.

The original research code min–max normalised each layer per site, so the same
slope or height meant different inputs at different sites. Here the transform is
fixed and documented, so a model carries from one site to another. A network
reads any list of the :data:`INPUT_BANDS` (chosen when it is trained and stored in
its model file; :data:`NETWORK_BANDS` by default), one channel per band:

========== ============================================================ =========
channel    value                                                        range
========== ============================================================ =========
semantic   semantic code / 5 (0 unknown … 1 water; codes ascend by risk) [0, 1]
height     tanh((h − local mean of h) / ``relief_scale_m``): height      (−1, 1)
           relative to its surroundings (Gaussian of σ =
           ``relief_radius_m``), never absolute elevation
slope      slope in degrees / ``slope_scale_deg``, clipped              [0, 2]
intensity  LiDAR intensity already scaled 0–1 by the sensor's range     [0, 1]
red, green imagery reflectance as the stack holds it (already 0–1 by the [0, 1]
blue, nir  fixed rule of :mod:`trailblazer.features.reflectance`), clipped
========== ============================================================ =========

Missing values (NaN) become 0 in every channel after the transform (the local
mean ignores them: normalised convolution).

A stack built without DEM or LiDAR records the terrain bands no input measured
in its ``not_measured`` tag (:data:`NOT_MEASURED_TAG`); :func:`stack_band_problem`
says, in one place, why a stack cannot give a list of bands (absent, or not
measured) and how to get them.

Examples
--------
>>> import numpy as np
>>> n = FeatureNormalization()
>>> sem = np.full((4, 5), 3, np.uint8)
>>> h = np.full((4, 5), 2500.0)          # a high site: absolute elevation is irrelevant
>>> x = n.apply(sem, h, np.full((4, 5), 22.5), np.full((4, 5), np.nan), cell_size_m=10.0)
>>> x.shape, [round(float(v), 4) for v in x[:, 0, 0]]
((4, 4, 5), [0.6, -0.0, 0.5, 0.0])
>>> rgb = {b: np.full((4, 5), 0.25) for b in ("red", "green", "blue")}
>>> n.apply_bands(rgb, ("blue", "red"), cell_size_m=10.0)[:, 0, 0].tolist()
[0.25, 0.25]
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from trailblazer.errors import InputError
from trailblazer.features.reflectance import IMAGERY_BANDS
from trailblazer.raster import Raster
from trailblazer.semantic import SemanticClass

__all__ = [
    "INPUT_BANDS",
    "NETWORK_BANDS",
    "NOT_MEASURED_TAG",
    "STAND_IN_BANDS",
    "FeatureNormalization",
    "check_bands",
    "check_stack_values",
    "normalize_stack",
    "not_measured",
    "parse_bands",
    "stack_band_problem",
]

#: The feature-stack bands a costmap network reads by default (and every model file
#: older than the ``bands`` field), in channel order.
NETWORK_BANDS: tuple[str, ...] = ("semantic", "height", "slope", "intensity")
#: Every band a network may read: the terrain bands, then the imagery reflectance bands.
INPUT_BANDS: tuple[str, ...] = (*NETWORK_BANDS, *IMAGERY_BANDS)
#: Stack tag listing the bands no input measured (comma-separated; NaN in the stack).
NOT_MEASURED_TAG = "not_measured"
#: Bands a model may read on a stack without data in them: every site without LiDAR has
#: no intensity, which costmap prediction imputes from the surfaces
#: (:func:`trailblazer.models.predict.expected_intensity`) and training reads as 0.
#: They never make a stack unfit (:func:`stack_band_problem`) nor a cell unknown
#: (:func:`trailblazer.models.predict.unknown_mask`).
STAND_IN_BANDS: tuple[str, ...] = ("intensity",)

#: How to put each band on a stack, for messages.
_HOW = {
    "semantic": "give --osm, or --image with --segmenter",
    "height": "give --dem or --lidar",
    "slope": "give --dem or --lidar",
    "intensity": "give --lidar",
    "red": "give --image PHOTO (an RGB image of the site)",
    "green": "give --image PHOTO (an RGB image of the site)",
    "blue": "give --image PHOTO (an RGB image of the site)",
    "nir": "give --image PHOTO with a fourth, near-infrared band (RGB + NIR)",
}


def check_bands(bands: Iterable[str], what: str = "bands") -> tuple[str, ...]:
    """``bands`` as a tuple, checked: known input bands (:data:`INPUT_BANDS`), no repeats.

    Raises
    ------
    InputError
        If the list is empty, names an unknown band or names one twice.

    Examples
    --------
    >>> check_bands(["red", "green", "blue"])
    ('red', 'green', 'blue')
    """
    out = tuple(bands)
    if not out or not all(isinstance(b, str) for b in out):
        raise InputError(
            f"{what} must be a non-empty list of band names ({', '.join(INPUT_BANDS)}), "
            f"got {list(out)!r}"
        )
    unknown = [b for b in out if b not in INPUT_BANDS]
    if unknown:
        raise InputError(
            f"{what}: unknown band(s) {', '.join(unknown)}; a network reads any of "
            f"{', '.join(INPUT_BANDS)}"
        )
    twice = sorted({b for b in out if out.count(b) > 1})
    if twice:
        raise InputError(f"{what}: band(s) {', '.join(twice)} named twice")
    return out


def parse_bands(text: str, what: str = "--bands") -> tuple[str, ...]:
    """Band names from a comma-separated list (``"red,green,blue"``), checked.

    >>> parse_bands(" red, green ,blue")
    ('red', 'green', 'blue')
    """
    return check_bands([b.strip().lower() for b in str(text).split(",") if b.strip()], what)


def not_measured(stack: Raster) -> tuple[str, ...]:
    """The bands ``stack`` records as measured by no input (its ``not_measured`` tag).

    Only those still NaN everywhere count: a band filled in after the stack was built
    (``Raster.with_band``) holds data, whatever the tag says.
    """
    raw = str(stack.tags.get(NOT_MEASURED_TAG, ""))
    listed = (b.strip() for b in raw.split(",") if b.strip())
    return tuple(b for b in listed if b in stack and not np.isfinite(stack.band(b)).any())


#: The values a stack's coded bands may hold (NaN aside): semantic codes, slope in degrees.
_BAND_DOMAINS: dict[str, tuple[float, float, bool, str]] = {
    "semantic": (0, max(SemanticClass), True, "the semantic codes 0-5"),
    "slope": (0.0, 90.0, False, "0-90 degrees"),
}


def check_stack_values(stack: Raster) -> str | None:
    """What is wrong with the values of ``stack``'s semantic and slope bands, or None.

    The text continues "the feature stack ...". A semantic code of 9 or 1.5, or a
    negative slope, went through the network and the passability rules as if it meant
    something (a costmap with exit 0). NaN is no data and is allowed.

    Examples
    --------
    >>> import numpy as np
    >>> from trailblazer.grid import GridSpec
    >>> g = GridSpec.from_bounds((0, 0, 20, 20), 10, "EPSG:32632")
    >>> s = Raster(np.array([[[1, 9], [np.nan, 2]]], np.float32), g, ("semantic",))
    >>> print(check_stack_values(s))
    holds 1 semantic value outside the semantic codes 0-5 (e.g. 9); rebuild it with \
trailblazer features
    """
    for band, (lo, hi, integral, domain) in _BAND_DOMAINS.items():
        if band not in stack:
            continue
        v = stack.band(band)
        with np.errstate(invalid="ignore"):
            bad = np.isfinite(v) & (
                (v < lo) | (v > hi) | ((v != np.round(v)) if integral else False)
            )
            bad |= np.isinf(v)
        if bad.any():
            n = int(bad.sum())
            return (
                f"holds {n} {band} value{'s' if n > 1 else ''} outside {domain} (e.g. "
                f"{float(v[bad][0]):g}); rebuild it with trailblazer features"
            )
    return None


def stack_band_problem(stack: Raster, bands: Sequence[str]) -> str | None:
    """Why ``stack`` cannot give the channels ``bands``, and what to do; None when it can.

    The text continues "the feature stack ..." (``lacks red, green, blue; give --image
    ...``).

    A band is unavailable when the stack has no band of that name, or has it but
    records it as not measured (:data:`NOT_MEASURED_TAG`: NaN everywhere, e.g.
    height on a stack made from imagery alone), so a network would read zeros made
    up for it; :data:`STAND_IN_BANDS` (intensity) excepted.

    Examples
    --------
    >>> import numpy as np
    >>> from trailblazer.grid import GridSpec
    >>> g = GridSpec.from_bounds((0, 0, 20, 20), 10, "EPSG:32632")
    >>> layers = np.stack([np.zeros((2, 2)), np.full((2, 2), np.nan)]).astype(np.float32)
    >>> s = Raster(layers, g, ("semantic", "height"), tags={"not_measured": "height"})
    >>> stack_band_problem(s, ["semantic"]) is None
    True
    >>> print(stack_band_problem(s, ["height", "red"]))
    lacks red and does not measure height (no input gave it: NaN); give --dem or --lidar for \
height; give --image PHOTO (an RGB image of the site) for red (trailblazer features)
    """
    bands = list(dict.fromkeys(bands))  # each named once
    absent = [b for b in bands if b not in stack]
    unmeasured = [b for b in bands if b in not_measured(stack) and b not in STAND_IN_BANDS]
    if not absent and not unmeasured:
        return None
    parts = [f"lacks {', '.join(absent)}"] if absent else []
    if unmeasured:
        parts.append(
            f"does not measure {', '.join(unmeasured)} (no input gave "
            f"{'it' if len(unmeasured) == 1 else 'them'}: NaN)"
        )
    how: dict[str, list[str]] = {}
    for b in (*unmeasured, *absent):
        how.setdefault(_HOW[b], []).append(b)
    todo = "; ".join(f"{h} for {', '.join(bs)}" for h, bs in how.items())
    return f"{' and '.join(parts)}; {todo} (trailblazer features)"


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
        """The default input bands in channel order (:data:`NETWORK_BANDS`)."""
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
        """Network inputs from the four terrain layers (:data:`NETWORK_BANDS`).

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
        layers = {"semantic": semantic, "height": height, "slope": slope, "intensity": intensity}
        return self.apply_bands(layers, NETWORK_BANDS, cell_size_m=cell_size_m)

    def apply_bands(
        self, layers: Mapping[str, np.ndarray], bands: Sequence[str], *, cell_size_m: float
    ) -> np.ndarray:
        """Network inputs, one channel per band of ``bands`` (see the module docstring).

        Parameters
        ----------
        layers : mapping of str to ndarray (..., H, W)
            The raw layers by band name (at least those of ``bands``, all one shape):
            semantic codes, height in metres, slope in degrees, intensity and
            reflectance in 0–1; NaN = missing.
        bands : sequence of str
            Channels to make, in order (any of :data:`INPUT_BANDS`).
        cell_size_m : float
            Cell size in metres (sets the relief window in cells).

        Returns
        -------
        ndarray of float32, shape (..., len(bands), H, W), NaN replaced by 0

        Raises
        ------
        InputError
            For an unknown band, a band missing from ``layers``, layers of different
            shapes or a cell size that is not positive.
        """
        bands = check_bands(bands)
        if cell_size_m <= 0:
            raise InputError(f"cell size must be positive, got {cell_size_m}")
        missing = [b for b in bands if b not in layers]
        if missing:
            raise InputError(f"no layer for band(s) {', '.join(missing)}")
        shape = np.shape(layers[bands[0]])
        for b in bands:
            if np.shape(layers[b]) != shape:
                raise InputError(f"{b} has shape {np.shape(layers[b])}, {bands[0]} has {shape}")
        out = np.stack([self._channel(b, layers[b], cell_size_m) for b in bands], axis=-3)
        result: np.ndarray = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
        return result

    def _channel(self, band: str, values: np.ndarray, cell_size_m: float) -> np.ndarray:
        """One channel (float64, NaN kept) of the transform in the module docstring."""
        a = np.asarray(values, dtype=np.float64)
        if band == "semantic":
            return np.clip(a / self.semantic_scale, 0.0, 1.0)
        if band == "height":
            sigma = self.relief_radius_m / cell_size_m
            flat = a.reshape((-1, *a.shape[-2:]))
            rel = np.stack([z - _nan_gaussian(z, sigma) for z in flat]).reshape(a.shape)
            return np.tanh(rel / self.relief_scale_m)
        if band == "slope":
            return np.clip(a / self.slope_scale_deg, 0.0, 2.0)
        return np.clip(a, 0.0, 1.0)  # intensity and reflectance: already 0-1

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


def normalize_stack(
    stack: Raster,
    norm: FeatureNormalization | None = None,
    bands: Sequence[str] = NETWORK_BANDS,
) -> np.ndarray:
    """Network inputs ``(len(bands), H, W)`` float32 from a feature-stack :class:`Raster`.

    Raises
    ------
    BandError
        If the stack lacks one of ``bands``.
    """
    norm = norm or FeatureNormalization()
    dx, dy = stack.grid.cell_size_m
    layers = {b: stack.band(b) for b in check_bands(bands)}
    out: np.ndarray = norm.apply_bands(layers, bands, cell_size_m=(dx + dy) / 2.0)
    return out
