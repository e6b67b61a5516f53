"""Reading an input file whole: its size vetted first, every failure an InputFileError."""

from __future__ import annotations

from pathlib import Path

from trailblazer.errors import InputFileError
from trailblazer.resources import check_memory

__all__ = ["read_input_bytes"]


def read_input_bytes(
    p: Path,
    what: str,
    bytes_per_byte: float,
    advice: str,
    limit: tuple[int, str] | None = None,
) -> bytes:
    """The bytes of an input file, refused up front when parsing them would not fit.

    Parameters
    ----------
    p : Path
        The file.
    what : str
        Its kind, in the memory message (e.g. ``"GeoJSON file"``).
    bytes_per_byte : float
        Memory its parser needs per byte of the file.
    advice : str
        What to do when that memory is not available (see
        :func:`trailblazer.resources.check_memory`).
    limit : (int, str), optional
        The largest file of its kind, in bytes, and the end of the message refusing a larger
        one (after ``"<size> bytes is more than the <largest> bytes "``); checked before the
        memory.

    Raises
    ------
    InputFileError
        If the file is over ``limit`` or cannot be read (the message names the reason).
    ResourceError
        If parsing it would need more memory than is available.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
    >>> _ = f.write_bytes(b"abc")
    >>> read_input_bytes(f, "text file", 2.0, "free memory")
    b'abc'
    >>> read_input_bytes(f, "text file", 2.0, "free memory", (2, "allowed"))
    Traceback (most recent call last):
    ...
    trailblazer.errors.InputFileError: ...a.txt: 3 bytes is more than the 2 bytes allowed
    """
    try:
        size = p.stat().st_size
        if limit is not None and size > limit[0]:
            raise InputFileError(
                p, f"{size:,} bytes is more than the {limit[0]:,} bytes {limit[1]}"
            )
        check_memory(bytes_per_byte * size, f"reading the {what} {p} ({size:,} bytes)", advice)
        return p.read_bytes()
    except OSError as exc:
        raise InputFileError.unreadable(p, exc) from exc
