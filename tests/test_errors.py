"""The error classes: every one pickles whole (worker processes send them back)."""

from __future__ import annotations

import errno
import pickle

import pytest

import trailblazer.blocks  # noqa: F401  (defines BlockEngineError, a subclass to cover)
from trailblazer import errors
from trailblazer.errors import InputFileError, TrailblazerError


def _subclasses(cls: type[TrailblazerError]) -> list[type[TrailblazerError]]:
    out = [cls]
    for sub in cls.__subclasses__():
        out += _subclasses(sub)
    return out


def _example(cls: type[TrailblazerError]) -> TrailblazerError:
    if issubclass(cls, InputFileError):
        return cls("/data/site/stack.tif", "band 3 is missing")
    exc = cls("no path between (1, 2) and (30, 40)")
    if isinstance(exc, OSError):  # as io.atomic makes an OutputWriteError
        exc.errno = errno.ENOSPC
    return exc


@pytest.mark.parametrize("cls", _subclasses(TrailblazerError), ids=lambda c: c.__name__)
def test_every_error_pickles_whole(cls: type[TrailblazerError]) -> None:
    exc = _example(cls)
    exc.hint = "run again"  # type: ignore[attr-defined]  # an attribute set after raising
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is cls
    assert str(back) == str(exc) and back.args == exc.args
    assert back.__dict__ == exc.__dict__
    assert back.exit_code == exc.exit_code
    if isinstance(exc, OSError):
        fields = ("errno", "strerror", "filename", "filename2")
        assert [getattr(back, k) for k in fields] == [getattr(exc, k) for k in fields]


def test_an_input_file_error_keeps_its_path_and_problem() -> None:
    back = pickle.loads(pickle.dumps(errors.ModelFileError("m.pt", "not a model file")))
    assert (back.path, back.problem) == ("m.pt", "not a model file")
    assert str(back) == "m.pt: not a model file"


@pytest.mark.parametrize("cls", _subclasses(TrailblazerError), ids=lambda c: c.__name__)
def test_every_error_pickles_whole_with_dasks_exception_pickling(
    cls: type[TrailblazerError],
) -> None:
    """distributed installs tblib's pickling for every exception class when imported."""
    import distributed  # noqa: F401  (installs it, as in every Dask worker and client)

    test_every_error_pickles_whole(cls)


def test_the_subclasses_are_all_covered() -> None:
    names = {c.__name__ for c in _subclasses(TrailblazerError)}
    assert {"InputFileError", "ModelFileError", "BandError", "BlockEngineError"} <= names
