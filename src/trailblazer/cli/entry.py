"""The ``trailblazer`` console script and ``python -m trailblazer``: the CLI, interruptible early.

Importing the commands takes a moment (numpy, rasterio, typer…). A Ctrl-C in that moment,
before :func:`trailblazer.cli.main.main` installs its handlers, would otherwise end in
Python's own KeyboardInterrupt traceback; here it exits 130 like any other interrupt.
"""

from __future__ import annotations

import sys

__all__ = ["main"]


def main() -> int:
    """Import the CLI and run it on ``sys.argv``; 130 if interrupted while importing, or in
    the CLI's last instructions (a SIGTERM, which the CLI turns into KeyboardInterrupt, landing
    after its own handler has caught what it could, before the handler is restored).
    Like the CLI's own interrupted exits, this one clears CPython's record of the interrupt
    (:func:`~trailblazer.interrupts.forget_unhandled_interrupt`), or Python would die of
    SIGINT (-2) after returning 130."""
    try:
        from trailblazer.cli.main import main as run  # lazy: the import is what may be interrupted

        return run()
    except KeyboardInterrupt:
        print("trailblazer: interrupted", file=sys.stderr)
        from trailblazer.interrupts import forget_unhandled_interrupt

        forget_unhandled_interrupt()
        return 130
