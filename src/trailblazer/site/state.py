"""Files behind site runs: content hashes, the stage state file, small text files."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from trailblazer.io.atomic import atomic_path

__all__ = [
    "file_digest",
    "load_state",
    "recorded_path",
    "save_state",
    "stage_key",
    "stored_path",
    "text_digest",
    "write_text",
]


def _update(h: Any, path: Path) -> None:
    if path.is_dir():
        for p in sorted(path.rglob("*")):
            if p.is_file():
                h.update(str(p.relative_to(path)).encode())
                _update(h, p)
        return
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's content (of every file, by relative name, for a folder)."""
    h = hashlib.sha256()
    _update(h, Path(path))
    return h.hexdigest()


def text_digest(text: str) -> str:
    """SHA-256 of a text's UTF-8 bytes (compare with :func:`file_digest` of a written file)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def stage_key(settings: Any, files: list[Path], version: str) -> str:
    """Hash of a stage's settings (JSON), the package version and its input files' content."""
    h = hashlib.sha256()
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    h.update(version.encode())
    for f in files:
        h.update(Path(f).name.encode())
        _update(h, Path(f))
    return h.hexdigest()


def load_state(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The stage state of a site, or ``{}`` when missing or unreadable (runs every stage)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def save_state(path: str | os.PathLike[str], state: dict[str, Any]) -> None:
    """Write the stage state atomically."""
    write_text(path, json.dumps(state, indent=2, sort_keys=True), overwrite=True)


def write_text(path: str | os.PathLike[str], text: str, *, overwrite: bool = False) -> Path:
    """Write a text file atomically (folder created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(p, overwrite) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return p


def stored_path(path: Path, state_file: Path) -> str:
    """How the state file records an output: relative to the outputs folder's own place (the
    state file's folder) when it lies in the outputs folder, else absolute.

    Absolute paths tied a site to where it was built: a moved site reran every stage, and a
    copied one took the original's files as its own (serve showed the original's costmap).
    """
    base = state_file.parent
    if path.resolve().is_relative_to(base.parent.resolve()):
        return os.path.relpath(path.resolve(), base.resolve())
    return str(path)


def recorded_path(value: str, state_file: Path) -> Path:
    """An output as the state file records it (:func:`stored_path`), as a path."""
    p = Path(value)
    return p if p.is_absolute() else state_file.parent / p
