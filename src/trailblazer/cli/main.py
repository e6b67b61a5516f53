"""Entry point of the ``trailblazer`` command, and its one error contract.

Exit status (the README's "Exit codes and errors" section):

====  ==================================================================================
0     done
1     internal error: a bug in Trailblazer; the one case that prints a traceback, with a
      line asking for a report
2     bad input or usage: the message names the file, the value and what to do
3     no route between the waypoints
130   interrupted (Ctrl-C, or SIGTERM, which is turned into the same clean stop so that
      temporary files are removed and previous outputs stay as they were)
====  ==================================================================================
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import logging
import signal
import sys
import traceback
import types
from types import FrameType
from typing import Any

import click
import typer
from typer._click.exceptions import ClickException as TyperClickException

from trailblazer.cli import (  # noqa: F401  (each module registers its commands)
    bench,
    costmap,
    demo,
    export,
    features,
    plan,
    sdd,
    segment,
    serve,
    sim,
    site,
    train,
    train_site,
)
from trailblazer.cli.app import app
from trailblazer.errors import InputError, TrailblazerError
from trailblazer.interrupts import forget_unhandled_interrupt, held_interrupts

__all__ = ["app", "main"]

log = logging.getLogger("trailblazer")


#: Usage errors from either click: typer 0.29 ships its own copy (``typer._click``).
_CLICK_ERRORS: tuple[type[Exception], ...] = (click.exceptions.ClickException, TyperClickException)
_ABORTS: tuple[type[BaseException], ...] = (KeyboardInterrupt, click.exceptions.Abort, typer.Abort)
_EXITS: tuple[type[Exception], ...] = (click.exceptions.Exit, typer.Exit)
#: Exit status of an interrupted command.
EXIT_INTERRUPTED = 130
#: Exit status of an internal error (a bug).
EXIT_INTERNAL = 1
_REPORT = (
    "trailblazer: internal error (a bug in Trailblazer, not in your input). Please report it "
    "with the command line and the traceback above."
)


def _sigterm_as_interrupt(signum: int, frame: FrameType | None) -> None:
    """SIGTERM stops the command the way Ctrl-C does: cleanup handlers run."""
    raise KeyboardInterrupt


#: Packages (with their submodules) whose first import runs C++ initialisers that an exception
#: cannot unwind: a Ctrl-C or SIGTERM landing in them aborted the process (exit -6) or killed
#: it by SIGINT with no message (-2) instead of the clean 130 (measured: 3 of 25 SIGTERMs in
#: `run`). matplotlib's ``ft2font`` (pybind11), imported by the first picture of `run`'s
#: exports or of a training run's log, keeps a static map of Python objects that a broken
#: initialisation leaves for the C exit handlers, which free it without the GIL: "Fatal
#: Python error: PyThreadState_Get" and exit -6 after the clean stop (2 of 25 SIGTERMs in
#: `run`'s exports; core dump: ``ft2font``'s ``unordered_map`` destructor).
_UNINTERRUPTIBLE_IMPORTS = frozenset({"torch", "transformers", "matplotlib"})


def _uninterruptible(fullname: str) -> bool:
    """Whether ``fullname`` is one of :data:`_UNINTERRUPTIBLE_IMPORTS` or in one of them."""
    return fullname.partition(".")[0] in _UNINTERRUPTIBLE_IMPORTS


class _DeferSignalsWhileImporting(importlib.abc.MetaPathFinder):
    """Import :data:`_UNINTERRUPTIBLE_IMPORTS` with SIGINT/SIGTERM held until they are loaded.

    It finds nothing itself: it asks the path finder for the spec and wraps the loader's
    ``create_module`` (where an extension module's initialiser runs) and ``exec_module`` in
    :func:`~trailblazer.interrupts.held_interrupts`, so a signal received meanwhile is
    delivered (and stops the command cleanly) right after the import. Nested imports nest:
    the outermost delivers.
    """

    def find_spec(
        self, fullname: str, path: Any, target: types.ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if not _uninterruptible(fullname):
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        loader = spec.loader

        class _Held(importlib.abc.Loader):
            def create_module(self, spec: importlib.machinery.ModuleSpec) -> Any:
                with held_interrupts():
                    return loader.create_module(spec)

            def exec_module(self, module: types.ModuleType) -> None:
                # the module keeps its own loader (importlib.resources and others read it)
                module.__loader__ = loader
                if module.__spec__ is not None:
                    module.__spec__.loader = loader
                with held_interrupts():
                    loader.exec_module(module)

        spec.loader = _Held()
        return spec


def _check_encoding(argv: list[str]) -> None:
    """Refuse arguments (file names) that are not valid UTF-8: GDAL and PROJ cannot open them."""
    for arg in argv:
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError:
            raw = arg.encode("utf-8", "surrogateescape")
            raise InputError(
                f"{raw!r}: this argument is not valid UTF-8 (a file name in another encoding?); "
                "rename the file with UTF-8 characters only"
            ) from None


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether an interrupt is in ``exc``'s chain of causes: then it is no bug.

    A SIGTERM or Ctrl-C landing in an extension module's initialisation comes out as the
    ``ImportError: initialization failed`` of that import, raised from the KeyboardInterrupt
    (seen: matplotlib's ``ft2font`` imported for a training run's log figure).
    """
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, _ABORTS):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _run(argv: list[str] | None) -> int:
    _check_encoding(sys.argv[1:] if argv is None else argv)
    result = app(args=argv, standalone_mode=False, prog_name="trailblazer")
    if result == EXIT_INTERRUPTED:  # typer turned a KeyboardInterrupt into Exit(130), silently
        raise KeyboardInterrupt
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return (and, as a script, exit with) its status (see the module doc)."""
    previous = signal.getsignal(signal.SIGTERM)
    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    guard = _DeferSignalsWhileImporting()
    sys.meta_path.insert(0, guard)
    try:
        return _run(argv)
    except TrailblazerError as exc:
        print(f"trailblazer: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except _ABORTS:
        print("trailblazer: interrupted", file=sys.stderr)
        forget_unhandled_interrupt()
        return EXIT_INTERRUPTED
    except _CLICK_ERRORS as exc:
        exc.show()  # type: ignore[attr-defined]  # both clicks' exceptions have show()
        code: int = exc.exit_code  # type: ignore[attr-defined]
        return code
    except _EXITS as exc:
        return int(exc.exit_code or 0)  # type: ignore[attr-defined]
    except OSError as exc:  # a file system problem the library did not foresee: name the file
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"trailblazer: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if _caused_by_interrupt(exc):
            print("trailblazer: interrupted", file=sys.stderr)
            forget_unhandled_interrupt()
            return EXIT_INTERRUPTED
        traceback.print_exc()
        print(_REPORT, file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        sys.meta_path.remove(guard)
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
