"""Entry point of the ``trailblazer`` command.

Errors derived from :class:`~trailblazer.errors.TrailblazerError` are printed as
one line naming the file and the problem, and the process exits with the
error's ``exit_code`` (2 for bad input, 3 for no path).
"""

from __future__ import annotations

import logging
import sys

import click

from trailblazer.cli import (  # noqa: F401  (each module registers its commands)
    bench,
    costmap,
    demo,
    export,
    features,
    plan,
    segment,
    sim,
    site,
    train,
    train_site,
)
from trailblazer.cli.app import app
from trailblazer.errors import TrailblazerError

__all__ = ["app", "main"]

log = logging.getLogger("trailblazer")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return (and, as a script, exit with) its status."""
    try:
        app(args=argv, standalone_mode=False)
    except TrailblazerError as exc:
        print(f"trailblazer: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except click.exceptions.Abort:
        print("trailblazer: aborted", file=sys.stderr)
        return 130
    except click.exceptions.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return int(exc.exit_code or 0)
    except OSError as exc:  # a file system problem the library did not foresee: name the file
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"trailblazer: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
