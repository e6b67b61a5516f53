"""Reading torch files with ``weights_only=True``: tensors and plain data, never code.

The one reader behind :mod:`trailblazer.models.files` (costmap models, training
checkpoints) and :mod:`trailblazer.segmentation.files` (segmentation checkpoints):
:func:`load_weights_only` reads on the CPU and turns every failure into a
:class:`~trailblazer.errors.ModelFileError`, telling a file that holds Python objects
(refused: loading it could run code) from one that is damaged or of another kind.

torch is imported inside the reader, so importing this module stays light.
"""

from __future__ import annotations

import pickle
import pickletools
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trailblazer.errors import ModelFileError

__all__ = ["load_weights_only", "holds_python_objects"]

#: Phrases of torch's weights-only unpickler when a file holds Python objects (not damage).
_OBJECT_REFUSALS = ("GLOBAL", "Can only", "allowlist", "must be imported")
#: Pickle opcodes that import or build Python objects (beyond plain data).
_OBJECT_OPCODES = frozenset(
    {"GLOBAL", "STACK_GLOBAL", "INST", "OBJ", "NEWOBJ", "NEWOBJ_EX", "REDUCE", "BUILD"}
)


def load_weights_only(
    path: Path, what: str, fix: str, damaged: Callable[[BaseException], str]
) -> Any:
    """``torch.load(path, map_location="cpu", weights_only=True)``; a failure a ModelFileError.

    A file that holds Python objects beyond tensors and plain data is refused (its
    code never runs: the weights-only unpickler builds nothing else); any other
    failure means the file is damaged or of another kind.

    Parameters
    ----------
    path : Path
        An existing file (callers say themselves when it is missing).
    what : str
        What the file should be, in the refusal (``"model file"``...).
    fix : str
        What to do with a refused file, ending the refusal.
    damaged : callable
        The message for a file torch cannot read, from torch's exception.

    Raises
    ------
    ModelFileError
        ``"not a Trailblazer <what>: it holds Python objects ...; <fix>"`` or
        ``damaged(exc)``.
    """
    import torch

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's notes on pickle protocols
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a damaged file makes torch's reader fail in any way
        if holds_python_objects(path, exc):
            raise ModelFileError(
                path,
                f"not a Trailblazer {what}: it holds Python objects beyond tensors and plain "
                f"data, and loading it could run code; {fix}",
            ) from None
        raise ModelFileError(path, damaged(exc)) from None


def holds_python_objects(path: Path, exc: BaseException) -> bool:
    """Whether torch refused ``path`` because it holds Python objects (not because of damage).

    True when torch's weights-only unpickler met a global it does not allow, or when
    the file is a whole plain pickle (not torch's zip) that imports or builds
    objects: such a pickle could run code, and its opcodes are only read here
    (:func:`pickletools.genops` parses, it never builds anything).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = Path(d, "f.pt")
    ...     _ = p.write_bytes(pickle.dumps(Path("x"), 4))
    ...     holds_python_objects(p, pickle.UnpicklingError("Unsupported operand 149"))
    True
    """
    inner = str(exc.__context__ or exc) if isinstance(exc, pickle.UnpicklingError) else ""
    if any(s in inner for s in _OBJECT_REFUSALS):
        return True
    try:
        with open(path, "rb") as fh:
            data = fh.read(1 << 20)
        if data[:2] == b"PK":
            return False  # torch's zip: the weights-only unpickler judged its data.pkl
        builds, complete = False, False
        for op, _, _ in pickletools.genops(data):
            builds = builds or op.name in _OBJECT_OPCODES
            complete = op.name == "STOP"
            if complete:
                break
    except Exception:  # not a (whole) pickle: damage, not objects
        return False
    return builds and complete
