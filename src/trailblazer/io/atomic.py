"""Atomic output files: write to a temporary name beside the target, then rename.

A failure while writing leaves no partial output behind, and an existing file
is only replaced when the caller allows it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from trailblazer.errors import InputFileError, OutputExistsError

__all__ = ["atomic_path", "check_output"]


def check_output(path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Validate an output path before any work is done.

    Raises
    ------
    OutputExistsError
        If the file exists and ``overwrite`` is false.
    InputFileError
        If its folder does not exist or is not writable.
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p}: output exists (use --overwrite to replace it)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputFileError(p, f"output folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputFileError(p, f"output folder {parent} is not writable")
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it to ``path`` on success.

    The temporary file keeps the target's suffix, so drivers that choose a
    format by extension (GDAL, matplotlib) still work.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "out.txt") as tmp:
    ...     _ = tmp.write_text("hello")
    >>> (d / "out.txt").read_text()
    'hello'
    """
    target = check_output(path, overwrite)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{target.name}.",
        suffix=f".tmp{target.suffix}",
        dir=target.parent if str(target.parent) else ".",
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if not overwrite and target.exists():
            raise OutputExistsError(f"{target}: output appeared while writing")
        if tmp.exists():
            # mkstemp makes the file private (0600); give it the usual umask-based mode.
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    finally:
        for leftover in (tmp, Path(str(tmp) + ".aux.xml")):
            with contextlib.suppress(FileNotFoundError):
                leftover.unlink()
