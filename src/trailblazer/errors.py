"""Exception hierarchy of Trailblazer.

Every error the package raises on purpose derives from :class:`TrailblazerError`.
Each specific error also subclasses the matching built-in exception, so callers
that already catch ``ValueError`` or ``FileNotFoundError`` keep working.

The command-line interface maps these errors to exit statuses: bad input
(any :class:`TrailblazerError` not listed otherwise) exits with status 2,
:class:`NoPathError` with status 3.
"""

from __future__ import annotations

from typing import Any, Self

__all__ = [
    "BandError",
    "TrailblazerError",
    "InputError",
    "InputFileError",
    "CRSError",
    "NoOverlapError",
    "OptionalDependencyError",
    "OutputExistsError",
    "NoPathError",
    "ModelFileError",
    "ConfigError",
    "ResourceError",
    "OutputWriteError",
]


class TrailblazerError(Exception):
    """Root of all errors raised by Trailblazer."""

    #: Exit status the CLI uses for this error.
    exit_code: int = 2

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle as ``cls(*args)`` plus the attributes (a worker process sends it back).

        Defined here because Dask installs tblib's exception pickling, which rebuilds an
        exception without calling its class when it has no ``__reduce__`` of its own and
        fails on classes that ``MemoryError`` or a custom ``__init__`` make special.
        """
        return (type(self), self.args, self._state())

    def _state(self) -> dict[str, Any]:
        """The attributes to restore: ``__dict__``, and an OSError's own fields that are set."""
        state = dict(self.__dict__)
        if isinstance(self, OSError):  # errno and the rest are not in __dict__
            fields = ("errno", "strerror", "filename", "filename2")
            state.update({k: getattr(self, k) for k in fields if getattr(self, k) is not None})
        return state


class InputError(TrailblazerError, ValueError):
    """An argument or input value is invalid (e.g. a resolution <= 0)."""


class InputFileError(InputError):
    """An input file is missing, unreadable, truncated or of the wrong kind.

    Parameters
    ----------
    path : str or os.PathLike
        The offending file.
    problem : str
        What is wrong with it, in words a user understands.
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle as ``cls(path, problem)`` (``args`` is the one message) plus the attributes."""
        return (type(self), (self.path, self.problem), self._state())

    @classmethod
    def unreadable(cls, path: object, exc: OSError) -> Self:
        """The error of a file the system would not read (the message names its reason)."""
        return cls(path, f"cannot read the file ({exc.strerror or exc})")

    @classmethod
    def not_utf8(cls, path: object, kind: str, exc: UnicodeDecodeError) -> Self:
        """The error of a ``kind`` file (e.g. ``"GPX file"``) that is not UTF-8 text."""
        return cls(path, f"not a {kind}: not UTF-8 text ({exc.reason} at byte {exc.start})")


class BandError(InputError, KeyError):
    """A raster lacks a named band."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class CRSError(InputError):
    """A coordinate reference system is unknown, missing or cannot be transformed."""


class NoOverlapError(InputError):
    """Inputs do not overlap the requested area."""


class OutputExistsError(TrailblazerError, FileExistsError):
    """An output file exists and overwriting was not requested."""


class NoPathError(TrailblazerError, RuntimeError):
    """No path exists between two points on a costmap."""

    exit_code = 3


class ModelFileError(InputFileError):
    """A model file is not a Trailblazer model or cannot be loaded safely."""


class ConfigError(InputError):
    """A configuration file or table is malformed."""


class OptionalDependencyError(TrailblazerError, ImportError):
    """An optional extra (e.g. ``rclpy`` for the ROS 2 publisher) is not installed."""


class ResourceError(TrailblazerError, MemoryError):
    """A grid, tile or dataset would need more memory (or disk) than is available.

    Raised before the work starts, with the size it would need and what to change
    (a coarser resolution, a smaller area, tiles).
    """


class OutputWriteError(TrailblazerError, OSError):
    """An output could not be written (disk full, file size limit, read-only folder).

    The message names the file and the cause; the previous outputs are left as they were.
    """
