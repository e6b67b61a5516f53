"""CRS arguments given on the command line: a CRS string, or a file holding WKT/PROJ text."""

from __future__ import annotations

from pathlib import Path

from pyproj import CRS

from trailblazer.errors import CRSError, InputFileError
from trailblazer.grid import parse_crs

__all__ = ["CRS_FILE_SUFFIXES", "crs_from_user"]

#: Endings of a CRS argument that names a file holding the CRS's WKT or PROJ text.
CRS_FILE_SUFFIXES = (".wkt", ".prj", ".txt")


def crs_from_user(value: str, *, what: str = "CRS") -> CRS:
    """Parse ``value`` as a CRS; if it names an existing file (``.wkt``, ``.prj``), read it.

    Raises
    ------
    CRSError
        If the text is not a known CRS.
    InputFileError
        If the file cannot be read.
    """
    p = Path(value)
    names_file = p.suffix.lower() in CRS_FILE_SUFFIXES
    looks_like_path = names_file or (
        "[" not in value and "+proj" not in value and not value.upper().startswith("EPSG:")
    )
    try:
        is_file = looks_like_path and p.is_file()
    except OSError:  # e.g. a WKT string longer than a file name may be
        is_file = False
    if is_file:
        try:
            text = p.read_text(encoding="utf-8", errors="strict").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(p, f"cannot read CRS file ({exc})") from exc
        try:
            return parse_crs(text, what=f"{what} file {p}")
        except CRSError as exc:
            raise InputFileError(p, f"not a CRS definition ({exc})") from exc
    if names_file and not is_file:
        raise InputFileError(p, f"{what}: CRS file not found")
    return parse_crs(value, what=what)
