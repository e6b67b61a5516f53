"""The compute device a network runs on: one check of the ``device`` arguments.

Every function that runs a network takes ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:1"``,
``"mps"`` or a :class:`torch.device`); :func:`torch_device` turns it into a
:class:`torch.device` that this torch can use, or says why not. torch's own errors for a
device it does not know or was not built for are bare ``RuntimeError``/``AssertionError``s
naming none of the choices.

torch is imported inside the function, so importing this module stays light.
"""

from __future__ import annotations

from typing import Any

from trailblazer.errors import InputError

__all__ = ["DEVICE_TYPES", "torch_device"]

#: Device types a Trailblazer network runs on.
DEVICE_TYPES = ("cpu", "cuda", "mps")


def torch_device(device: Any) -> Any:
    """``device`` as a :class:`torch.device` this torch can run on.

    Parameters
    ----------
    device : str, int or torch.device
        ``"cpu"``, ``"cuda"`` / ``"cuda:N"`` (or ``N``, a CUDA index) or ``"mps"``.

    Returns
    -------
    torch.device

    Raises
    ------
    InputError
        If it is not a device of :data:`DEVICE_TYPES`, or this torch or machine does not
        have it (a CPU-only wheel, no visible GPU, an index beyond the GPUs there are).

    Examples
    --------
    >>> torch_device("cpu")
    device(type='cpu')
    """
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise InputError(
            f"device {device!r} is not a device torch knows; use 'cpu', 'cuda' (or 'cuda:N') "
            "or 'mps'"
        ) from None
    if dev.type not in DEVICE_TYPES:
        raise InputError(
            f"device {device!r}: Trailblazer's networks run on {', '.join(DEVICE_TYPES)}"
        )
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise InputError(
                f"device {device!r}: this torch sees no CUDA GPU (a CPU-only build, or no GPU "
                "visible to this process); use 'cpu'"
            )
        if dev.index is not None and dev.index >= count:
            raise InputError(f"device {device!r}: this machine has {count} CUDA GPU(s)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise InputError(f"device {device!r}: Apple's MPS is not available here; use 'cpu'")
    return dev
