"""``trailblazer features``: build the georeferenced feature stack of a site."""

from __future__ import annotations

from trailblazer.cli.app import app  # noqa: F401
