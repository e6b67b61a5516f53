"""``trailblazer costmap`` commands."""

from __future__ import annotations

from trailblazer.cli.app import app  # noqa: F401
