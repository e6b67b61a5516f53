"""Reflectance bands from overhead imagery: one fixed 0–1 scale per data type.

An image's pixel values become the stack bands ``red, green, blue`` (and ``nir``
for a fourth, near-infrared band) scaled to 0–1 by a rule that depends only on
the file's data type, never on the values a site happens to hold (a per-site
min–max would make the same grass a different input on every photo):

=========== ======================================================================
data type   reflectance
=========== ======================================================================
``uint8``   value / 255 (8-bit photos, NAIP)
``uint16``  value / 65535 (the full 16-bit range; 16-bit scans and cameras)
float       taken as reflectance already, clipped to [0, 1]
other       refused: convert the image to one of the above first (a product that
            stores reflectance × 10000 in integers, such as Sentinel-2 L2A, is
            float reflectance after dividing by 10000)
=========== ======================================================================

NaN (no data) stays NaN. The values are scaled after they are area-averaged onto
the grid; the scale is linear, so the order does not matter.

Examples
--------
>>> to_reflectance(np.array([0.0, 51.0, 255.0]), "uint8", source="photo.tif").tolist()
[0.0, 0.20000000298023224, 1.0]
>>> to_reflectance(np.array([-0.1, 0.5, 1.7]), "float32", source="refl.tif").tolist()
[0.0, 0.5, 1.0]
>>> reflectance_rule("uint16")
'value / 65535'
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trailblazer.errors import InputFileError

__all__ = ["IMAGERY_BANDS", "reflectance_rule", "to_reflectance"]

#: The reflectance bands an image can put on the feature stack, in stack order.
IMAGERY_BANDS: tuple[str, ...] = ("red", "green", "blue", "nir")

#: Divisor of each integer data type with a fixed scale.
_DIVISORS: dict[str, float] = {"uint8": 255.0, "uint16": 65535.0}


def _divisor(dtype: Any, source: object) -> float | None:
    """The divisor of ``dtype`` (None: float, already reflectance).

    Raises
    ------
    InputFileError
        For a data type without a fixed scale.
    """
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return None
    if dt.name in _DIVISORS:
        return _DIVISORS[dt.name]
    raise InputFileError(
        source,
        f"image data type {dt.name} has no fixed reflectance scale (uint8 is divided by 255, "
        "uint16 by 65535, float is taken as 0-1 reflectance); convert the image to one of "
        "these first (e.g. gdal_translate -ot Byte -scale, or divide scaled integers to float "
        "reflectance)",
    )


def reflectance_rule(dtype: Any, source: object = "image") -> str:
    """The scaling rule of ``dtype`` in words (recorded in the stack's tags).

    Raises
    ------
    InputFileError
        For a data type without a fixed scale (see the module docstring).
    """
    d = _divisor(dtype, source)
    return "clipped to 0-1 (float reflectance)" if d is None else f"value / {d:g}"


def to_reflectance(values: np.ndarray, dtype: Any, *, source: object) -> np.ndarray:
    """Pixel values of an image of data type ``dtype`` as 0–1 reflectance.

    Parameters
    ----------
    values : ndarray, any shape
        Pixel values (any numeric dtype, e.g. the float32 an area-averaged read
        gives), NaN where there is no data.
    dtype : numpy dtype-like
        The data type of the image file, which picks the scale.
    source : str or path
        The image, named in errors.

    Returns
    -------
    ndarray of float32, the shape of ``values``, in [0, 1] (NaN kept).

    Raises
    ------
    InputFileError
        For a data type without a fixed scale.
    """
    d = _divisor(dtype, source)
    v = np.asarray(values, dtype=np.float32)
    scaled = v if d is None else v / np.float32(d)
    out: np.ndarray = np.clip(scaled, 0.0, 1.0).astype(np.float32)
    return out
