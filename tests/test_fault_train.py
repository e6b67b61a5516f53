"""``trailblazer train`` under faults: signals at random points, a full disk, a file size limit.

Every run trains on the same tiny simulated dataset with the same seed, so each one that is
stopped and then continued (``--resume`` where the stopped run kept a checkpoint, a fresh
start where it had none to keep) must end with the weights and the losses of one
uninterrupted run (:func:`reference`): the checkpoints are written atomically and hold the
whole state of the trainer.

Signals go to the real entry point (``python -m trailblazer``) in its own session, as from
a terminal; each case must exit 130 (or, for a Ctrl-C, die of SIGINT, which a shell reports
as 130) without a traceback, without a model file and without temporary files, and keep its
run folder only if it holds a checkpoint.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import os
import random
import re
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch

from trailblazer.cli.main import main

pytestmark = pytest.mark.fault

#: Training options of every run (4 short epochs on 32-cell worlds, one thread: exact).
_OPTIONS = ["--crop", "16", "--batch-size", "4", "--val-fraction", "0.25", "--seed", "0"]
_OPTIONS += ["--epochs", "4", "--threads", "1"]
#: Hidden temporaries of :mod:`trailblazer.io.atomic` (``.NAME.<pid>-<host>-<rand>.tmp...``).
_TEMPORARY = re.compile(r"^\..+\.tmp")
#: The loss columns of ``log.csv`` (the timing columns differ from run to run).
_LOSSES = ("epoch", "train_loss", "val_loss", "lr")


@dataclass(frozen=True)
class Reference:
    """The uninterrupted run: its weights, its losses and how long it trained."""

    state: dict[str, torch.Tensor]
    losses: list[tuple[str, ...]]
    span_s: float  # from the run folder's creation to the model file's


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from trailblazer.sim import SimConfig
    from trailblazer.sim.files import generate_sim_dataset

    folder = tmp_path_factory.mktemp("faults") / "sim"
    generate_sim_dataset(folder, count=16, seed=0, config=SimConfig(size=32))
    return folder


def _train_argv(data: Path, model: Path, *more: str) -> list[str]:
    return ["train", "--data", str(data), "-o", str(model), *_OPTIONS, *more]


def _start(argv: list[str], preexec_fn: Callable[[], Any] | None = None) -> subprocess.Popen[str]:
    """``python -m trailblazer ARGV`` in a new session (stderr piped), Ctrl-C at its default
    as a shell starts a command (a test worker's ignored SIGINT is not inherited), then
    ``preexec_fn``."""

    def setup() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if preexec_fn is not None:
            preexec_fn()

    return subprocess.Popen(
        [sys.executable, "-m", "trailblazer", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=setup,
    )


def _wait_for(path: Path, proc: subprocess.Popen[str], timeout_s: float = 180.0) -> bool:
    """Wait until ``path`` exists (True) or the process ends (False)."""
    end = time.monotonic() + timeout_s
    while not path.exists():
        if proc.poll() is not None:
            return path.exists()
        if time.monotonic() > end:
            proc.kill()
            pytest.fail(f"{path} did not appear in {timeout_s} s")
        time.sleep(0.005)
    return True


def _losses(log_csv: Path) -> list[tuple[str, ...]]:
    with open(log_csv, newline="") as fh:
        return [tuple(row[k] for k in _LOSSES) for row in csv.DictReader(fh)]


def _weights(model: Path) -> dict[str, torch.Tensor]:
    state: dict[str, torch.Tensor] = torch.load(model, weights_only=True)["state_dict"]
    return state


def _temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob(".*") if _TEMPORARY.match(p.name)]


def _assert_same_run(model: Path, ref: Reference) -> None:
    """``model`` (and its run's log) hold the reference run's weights and losses."""
    state = _weights(model)
    assert state.keys() == ref.state.keys()
    for k, v in ref.state.items():
        assert torch.equal(state[k], v), k
    assert _losses(model.with_name(model.name + ".train") / "log.csv") == ref.losses
    assert torch.load(model, weights_only=True)["metadata"]["epochs"] == 4


@pytest.fixture(scope="module")
def reference(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Reference:
    """One uninterrupted run through the real entry point."""
    model = tmp_path_factory.mktemp("reference") / "m.pt"
    proc = _start(_train_argv(dataset, model))
    assert _wait_for(model.with_name("m.pt.train"), proc)
    t0 = time.monotonic()
    _wait_for(model, proc)
    span = time.monotonic() - t0
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return Reference(_weights(model), _losses(model.with_name("m.pt.train") / "log.csv"), span)


def _continue(data: Path, model: Path, ref: Reference) -> str:
    """Finish a stopped run in this process: ``--resume`` if it kept a checkpoint."""
    work = model.with_name(model.name + ".train")
    kept = (work / "checkpoint.pt").is_file()
    assert work.exists() == kept, "a run folder without a checkpoint was left"
    assert main(_train_argv(data, model, *(["--resume"] if kept else []))) == 0
    _assert_same_run(model, ref)
    return "resumed" if kept else "restarted"


#: (signal, where): a random moment after the run folder appears (other moments: set
#: TRAILBLAZER_FAULT_SEED), or the first moment a file is there (the checkpoint of epoch 1;
#: the log of epoch 2, so epoch 3 is running).
_SIGNAL_CASES = [(s, f"random-{k}") for k in range(3) for s in ("SIGINT", "SIGTERM")]
_SIGNAL_CASES += [("SIGINT", "checkpoint-1"), ("SIGTERM", "log-2")]
_OUTCOMES: dict[str, str] = {}


def _signal_when(
    where: str, sig: str, work: Path, proc: subprocess.Popen[str], span: float
) -> None:
    """Wait for the moment ``where`` of the run in ``work`` (or its end)."""
    if where.startswith("random"):
        _wait_for(work, proc)
        rng = random.Random(f"{sig}-{where}-{os.environ.get('TRAILBLAZER_FAULT_SEED', '')}")
        end = time.monotonic() + rng.uniform(0.0, 0.9) * span
        while proc.poll() is None and time.monotonic() < end:
            time.sleep(0.002)
    elif where == "checkpoint-1":
        _wait_for(work / "checkpoint.pt", proc)
    else:
        _wait_for(work / "log.csv", proc)
        while proc.poll() is None and len(_losses_safe(work / "log.csv")) < 2:
            time.sleep(0.002)


@pytest.mark.parametrize(("sig", "where"), _SIGNAL_CASES)
def test_signal_then_resume_is_exact(
    sig: str, where: str, dataset: Path, reference: Reference, tmp_path: Path
) -> None:
    model = tmp_path / "m.pt"
    work = tmp_path / "m.pt.train"
    proc = _start(_train_argv(dataset, model))
    _signal_when(where, sig, work, proc, reference.span_s)
    with contextlib.suppress(ProcessLookupError):  # (it may have just ended)
        os.killpg(proc.pid, getattr(signal, sig))
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert _temporaries(tmp_path) == []
    if model.exists():  # the signal came after the model file was complete: it must be exact
        # (during the interpreter's teardown a signal kills the process: -2 is the shell's 130)
        assert proc.returncode in (0, 130, -signal.SIGINT, -signal.SIGTERM), err
        _assert_same_run(model, reference)
        _OUTCOMES[f"{sig} {where}"] = f"finished before the signal (status {proc.returncode})"
        return
    # A Ctrl-C may also end in the process dying of SIGINT after its clean stop (-2, which a
    # shell reports as 130, the POSIX way to say "interrupted"; as test_fault_cli accepts):
    # seen once in CI, the run folder kept with its --resume hint and no temporaries.
    interrupted = (130, -signal.SIGINT) if sig == "SIGINT" else (130,)
    assert proc.returncode in interrupted, err
    if (work / "checkpoint.pt").is_file():
        assert "--resume" in err, err
    _OUTCOMES[f"{sig} {where}"] = _continue(dataset, model, reference)


def _losses_safe(log_csv: Path) -> list[tuple[str, ...]]:
    try:
        return _losses(log_csv)
    except (OSError, KeyError):
        return []


def test_signal_outcomes_are_reported(capsys: pytest.CaptureFixture[str]) -> None:
    """Say how many interrupted runs were resumed and how many had to start again."""
    counts = {k: list(_OUTCOMES.values()).count(k) for k in sorted(set(_OUTCOMES.values()))}
    with capsys.disabled():
        print(f"\nfault suite: {len(_OUTCOMES)} signalled runs: {counts}")
        for case, outcome in _OUTCOMES.items():
            print(f"  {case}: {outcome}")
    if len(_OUTCOMES) == len(_SIGNAL_CASES):
        assert counts.get("resumed", 0) >= 2  # checkpoint-1 and log-2 always resume


# ------------------------------------------------------------------------ a full disk
def _full_disk(name: str, nth: int) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Make the ``nth`` write of file ``name`` (or of its temporary) fail with ENOSPC.

    The returned decorator wraps a writer called as ``write(obj, path, ...)``
    (``torch.save``, ``Figure.savefig``, ``write_training_log``); a temporary file is
    left half written, as a full disk leaves it.
    """
    calls = {"n": 0}

    def wrap(write: Callable[..., Any]) -> Callable[..., Any]:
        def failing(obj: Any, target: Any, *args: Any, **kwargs: Any) -> Any:
            named = isinstance(target, (str, os.PathLike))
            path = Path(target if named else str(getattr(target, "name", target)))  # or a file
            temporary = path.name.startswith(f".{name}.") and ".tmp" in path.name
            if temporary or path.name == name:
                calls["n"] += 1
                if calls["n"] == nth:
                    if temporary:
                        path.write_bytes(b"half a file")
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            return write(obj, target, *args, **kwargs)

        return failing

    return wrap


#: (file, which write of it fails, the epoch of the checkpoint left: 0 for none).
_DISK_CASES = [
    ("checkpoint.pt", 1, 0),
    ("checkpoint.pt", 3, 2),
    ("log.csv", 2, 2),
    ("loss.png", 4, 4),
    ("m.pt", 1, 4),
]


@pytest.mark.parametrize(("name", "nth", "kept"), _DISK_CASES)
def test_full_disk_then_resume_is_exact(
    name: str,
    nth: int,
    kept: int,
    dataset: Path,
    reference: Reference,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import matplotlib.figure

    import trailblazer.models.files as files
    import trailblazer.training.run as run
    from trailblazer.models.files import load_checkpoint

    fail = _full_disk(name, nth)
    if name == "loss.png":
        monkeypatch.setattr(
            matplotlib.figure.Figure, "savefig", fail(matplotlib.figure.Figure.savefig)
        )
    elif name == "log.csv":
        monkeypatch.setattr(run, "write_training_log", fail(files.write_training_log))
    else:
        monkeypatch.setattr(torch, "save", fail(torch.save))
    model = tmp_path / "m.pt"
    work = tmp_path / "m.pt.train"
    target = model if name == "m.pt" else work / name
    assert main(_train_argv(dataset, model)) == 2
    err = capsys.readouterr().err
    assert f"{target}: cannot write the file: the disk is full" in err, err
    assert "Traceback" not in err
    assert not model.exists() and _temporaries(tmp_path) == []
    if kept:
        assert load_checkpoint(work / "checkpoint.pt")["epoch"] == kept
        assert f"epoch {kept} of 4: run the same command with --resume" in err, err
    else:
        assert list(tmp_path.iterdir()) == []  # nothing of the run is left
    monkeypatch.undo()
    assert _continue(dataset, model, reference) == ("resumed" if kept else "restarted")


def _limited(limit: int) -> Callable[[], None]:
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


#: A file size limit below a checkpoint's size (~600 kB) and above the log's and figure's.
_FSIZE = 300_000


def test_file_size_limit_keeps_the_last_checkpoint(
    dataset: Path, reference: Reference, tmp_path: Path
) -> None:
    model = tmp_path / "m.pt"
    ckpt = tmp_path / "m.pt.train" / "checkpoint.pt"
    assert main(_train_argv(dataset, model, "--time-budget", "0.001")) == 0  # epoch 1 only
    before = ckpt.read_bytes()
    assert len(before) > _FSIZE
    proc = _start(_train_argv(dataset, model, "--resume"), preexec_fn=_limited(_FSIZE))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    assert f"{ckpt}: cannot write the file: the file size limit was reached" in err, err
    assert "epoch 1 of 4: run the same command with --resume" in err
    assert "Traceback" not in err
    assert ckpt.read_bytes() == before  # the checkpoint of epoch 1, intact
    assert not model.exists() and _temporaries(tmp_path) == []
    assert _continue(dataset, model, reference) == "resumed"


def test_file_size_limit_on_the_first_checkpoint_leaves_nothing(
    dataset: Path, tmp_path: Path
) -> None:
    model = tmp_path / "m.pt"
    proc = _start(_train_argv(dataset, model), preexec_fn=_limited(_FSIZE))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    assert "checkpoint.pt: cannot write the file: the file size limit was reached" in err, err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
