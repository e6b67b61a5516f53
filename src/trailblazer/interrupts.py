"""SIGINT and SIGTERM held through code that an interrupt must not break.

An interrupt (Ctrl-C, or SIGTERM, which the CLI turns into one) is raised at whatever
bytecode runs when it comes. Some code cannot be unwound there: the first import of a
package whose C++ initialisers run (torch, matplotlib's ``ft2font``), the first call of
numba kernels being compiled. :func:`held_interrupts` records the signals that come during
such a block and delivers the first one right after it, so that the command stops as
cleanly as anywhere else.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from types import FrameType
from typing import Any

__all__ = ["INTERRUPTS", "forget_unhandled_interrupt", "held_interrupts"]

#: The signals :func:`held_interrupts` holds.
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def held_interrupts() -> Iterator[None]:
    """Record SIGINT/SIGTERM during the block; deliver the first one after it.

    Python runs signal handlers in the main thread, whichever thread the signal reached (a
    package's import may start threads), so swapping the handlers holds them everywhere,
    where a signal mask would hold only the signals sent to this thread. Elsewhere than in
    the main thread (handlers cannot be set there) the block just runs. Holds nest: the
    outermost delivers. A signal received before the block (its handler not yet run) stops
    it before the block starts.
    """
    got: list[int] = []

    def hold(signum: int, frame: FrameType | None) -> None:
        got.append(signum)

    try:
        old, came = _set_handlers(dict.fromkeys(INTERRUPTS, hold))
    except ValueError:
        yield
        return
    if came is not None:
        _set_handlers(old)
        raise came
    try:
        yield
    finally:
        _, came = _set_handlers(old)
        if came is not None:
            raise came
        if got:
            signal.raise_signal(got[0])


def _set_handlers(
    handlers: dict[signal.Signals, Any],
) -> tuple[dict[signal.Signals, Any], KeyboardInterrupt | None]:
    """Set every signal's handler; return the handlers replaced, and an interrupt raised meanwhile.

    ``signal.signal`` first runs the handlers of signals already received, and one that
    raises (a Ctrl-C, or SIGTERM as one) leaves its own handler unset: that one is set
    again, so no handler stays swapped, and the interrupt is returned for the caller to
    raise once all are in place.

    Raises
    ------
    ValueError
        Elsewhere than in the main thread (before any handler is set).
    """
    old: dict[signal.Signals, Any] = {}
    came: KeyboardInterrupt | None = None
    for s, handler in handlers.items():
        while s not in old:
            try:
                old[s] = signal.signal(s, handler)
            except KeyboardInterrupt as exc:
                came = came or exc
    return old, came


def forget_unhandled_interrupt() -> None:
    """Clear CPython's record of an interrupt that left code run by ``exec`` of a string.

    CPython (since bpo-1054041, ``Python/pythonrun.c``: ``run_eval_code_obj``) records a
    KeyboardInterrupt that leaves code run from a string, and at the end of ``Py_RunMain``
    ends the process by SIGINT to tell the shell "interrupted", even when the program caught
    the interrupt and exits with its own status. dataclasses and namedtuples make their
    methods with ``exec``: a Ctrl-C or SIGTERM that lands while an import defines one (``run``
    imports many) made a clean ``trailblazer: interrupted``, exit 130, die of SIGINT (-2)
    instead (measured: 5 of 60 SIGTERMs in `run`'s first second, none of 60 with this call).
    Every run of code from a string starts by clearing the record; an empty one does just that.
    """
    exec("")  # the clearing described above, nothing else
