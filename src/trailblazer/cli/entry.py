"""The ``trailblazer`` console script and ``python -m trailblazer``: the CLI, interruptible early.

Importing the commands takes a moment (numpy, rasterio, typer…). A Ctrl-C in that moment,
before :func:`trailblazer.cli.main.main` installs its handlers, would otherwise end in
Python's own KeyboardInterrupt traceback; here it exits 130 like any other interrupt.
"""

from __future__ import annotations

import sys

__all__ = ["main"]


def main() -> int:
    """Import the CLI and run it on ``sys.argv``; 130 if interrupted while importing."""
    try:
        from trailblazer.cli.main import main as run  # lazy: the import is what may be interrupted
    except KeyboardInterrupt:
        print("trailblazer: interrupted", file=sys.stderr)
        return 130
    return run()
