"""Training logs (CSV) in, training-curve pictures out."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trailblazer.errors import InputError, InputFileError
from trailblazer.io.atomic import check_output

__all__ = ["read_training_log", "write_training_curves"]

PathLike = str | os.PathLike[str]


def read_training_log(path: PathLike) -> dict[str, np.ndarray]:
    """Read a training log CSV (header row; columns ``epoch``, ``train_loss``, ...).

    Returns
    -------
    dict of str to ndarray
        One array per column (numeric columns as float64, others as objects).

    Raises
    ------
    InputFileError
        If the file is missing, empty or not CSV, or lacks ``epoch``/``train_loss``.
    """
    import pandas as pd

    p = Path(path)
    if not p.is_file():
        raise InputFileError(p, "file not found")
    try:
        df = pd.read_csv(p)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise InputFileError(p, f"cannot read as CSV ({exc})") from exc
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in ("epoch", "train_loss") if c not in df.columns]
    if missing:
        raise InputFileError(
            p, f"training log lacks column(s) {missing}; columns are {list(df.columns)}"
        )
    if len(df) == 0:
        raise InputFileError(p, "training log has no rows")
    out: dict[str, np.ndarray] = {}
    for c in df.columns:
        col = df[c]
        out[c] = (
            col.to_numpy(dtype=np.float64, na_value=np.nan)
            if pd.api.types.is_numeric_dtype(col)
            else col.to_numpy(dtype=object)
        )
    return out


def write_training_curves(
    log_path: PathLike,
    out_path: PathLike,
    *,
    title: str | None = None,
    overwrite: bool = False,
    dpi: int = 110,
    columns: Sequence[str] | None = None,
) -> Path:
    """Read a training log and write its curves picture (format from the suffix).

    ``columns`` plots only those columns (besides ``epoch``; all by default).
    """
    from trailblazer.io.figures import save_figure
    from trailblazer.viz.curves import training_curves

    check_output(out_path, overwrite)
    log = read_training_log(log_path)
    if columns is not None:
        log = {k: v for k, v in log.items() if k == "epoch" or k in columns}
    try:
        fig = training_curves(log, title=title)
    except InputError as exc:
        raise InputFileError(log_path, str(exc)) from exc
    return save_figure(fig, out_path, overwrite=overwrite, dpi=dpi)
