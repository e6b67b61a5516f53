"""The CLI's error contract under bad usage, interrupts and bugs (fault suite).

Every command and subcommand is driven through the real entry point with an unknown option,
with its required options missing, and with a non-number for each numeric option: each must
exit 2 with a one-line message and no traceback. Ctrl-C and SIGTERM exit 130 and leave a
previous output in place; an unexpected exception exits 1 with the report line.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer.main

from trailblazer.cli import main as cli_main
from trailblazer.cli.main import app, main
from trailblazer.interrupts import held_interrupts

pytestmark = pytest.mark.fault


def _commands() -> Iterator[tuple[list[str], Any]]:
    def walk(c: Any, path: list[str]) -> Iterator[tuple[list[str], Any]]:
        if hasattr(c, "commands"):
            for name, sub in sorted(c.commands.items()):
                yield from walk(sub, [*path, name])
        else:
            yield path, c

    yield from walk(typer.main.get_command(app), [])


COMMANDS = list(_commands())
NUMERIC = [
    (path, p.opts[0])
    for path, c in COMMANDS
    for p in c.params
    if getattr(p, "opts", None)
    and p.opts[0].startswith("--")
    and not p.is_flag
    and p.bare_type() in ("int", "float")
]


def _ids(cases: list[Any]) -> list[str]:
    return [" ".join(c[0] if isinstance(c, tuple) else c) for c in cases]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


def test_every_command_is_covered() -> None:
    names = {" ".join(p) for p, _ in COMMANDS}
    assert {"features", "plan", "run", "train", "train-site", "export all", "sim generate"} <= names
    assert len(NUMERIC) >= 20


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=_ids([p for p, _ in COMMANDS]))
def test_unknown_option(path: list[str], cmd: Any, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run([*path, "--no-such-option"], capsys)
    assert rc == 2
    assert "No such option" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=_ids([p for p, _ in COMMANDS]))
def test_missing_required(path: list[str], cmd: Any, capsys: pytest.CaptureFixture[str]) -> None:
    if not any(p.required for p in cmd.params):
        pytest.skip("no required parameter")
    rc, err = _run(path, capsys)
    assert rc == 2
    assert "Missing" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(("path", "opt"), NUMERIC, ids=[f"{' '.join(p)} {o}" for p, o in NUMERIC])
def test_not_a_number(path: list[str], opt: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run([*path, opt, "abc"], capsys)
    assert rc == 2
    assert "Traceback" not in err
    assert "Invalid value" in err or "Missing" in err or "abc" in err


def test_unknown_command(capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(["no-such-command"], capsys)
    assert rc == 2
    assert "No such command" in err


def test_help_is_success(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "--help"]) == 0
    assert "--costmap" in capsys.readouterr().out


def test_internal_error_exit_1_with_report(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def boom(argv: list[str] | None) -> int:
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(cli_main, "_run", boom)
    rc = main(["models", "list"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Traceback" in err and "ZeroDivisionError" in err
    assert "Please report it" in err


def test_interrupt_exit_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def interrupted(argv: list[str] | None) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main, "_run", interrupted)
    assert main(["models", "list"]) == 130
    assert "interrupted" in capsys.readouterr().err


def test_an_error_raised_from_an_interrupt_is_an_interrupt(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A SIGTERM in an extension's initialisation surfaces as ImportError from the
    KeyboardInterrupt (seen in a signal test: matplotlib's ft2font); that is exit 130, no bug."""

    def interrupted_import(argv: list[str] | None) -> int:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(cli_main, "_run", interrupted_import)
    assert main(["models", "list"]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err and "Please report" not in err


def _as_from_a_shell() -> None:
    """Child set-up: Ctrl-C at its default, as a shell starts a command.

    A pytest-xdist worker may run with SIGINT ignored, and a child inherits that: Python then
    installs no KeyboardInterrupt handler and the test's Ctrl-C would be lost.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sim_cmd(out: Path, *extra: str) -> list[str]:
    base = [sys.executable, "-m", "trailblazer", "sim", "generate", "--count", "3000"]
    return [*base, "--size", "64", "--seed", "0", "--workers", "2", "-o", str(out), *extra]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_keeps_previous_output(tmp_path: Path, sig: signal.Signals) -> None:
    """A signal mid-run: exit 130, the previous dataset untouched, no staging folder left."""
    out = tmp_path / "sim"
    out.mkdir()
    (out / "previous.txt").write_text("previous good output\n")
    (out / "manifest.json").write_text("{}")  # --overwrite replaces only a dataset folder
    proc = subprocess.Popen(
        _sim_cmd(out, "--overwrite"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # the whole group gets the signal, as from a terminal
        preexec_fn=_as_from_a_shell,
    )
    time.sleep(4.0)
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "previous.txt"]
    assert (out / "previous.txt").read_text() == "previous good output\n"
    assert [p.name for p in tmp_path.iterdir()] == ["sim"]


def test_sim_too_large_refused_up_front(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "big"
    t0 = time.perf_counter()
    rc = main(["sim", "generate", "--count", "2", "--size", "100000", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "100000 × 100000" in err and "GiB" in err and "--size" in err
    assert not out.exists()
    assert time.perf_counter() - t0 < 30  # refused, not attempted


def test_sim_failure_leaves_no_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import trailblazer.sim.files as sim_files

    def fail(*args: Any, **kwargs: Any) -> Any:
        raise OSError(28, "No space left on device", str(tmp_path / "sim" / "shard_00000.npz"))

    monkeypatch.setattr(sim_files, "write_shard", fail)
    out = tmp_path / "sim"
    rc = main(["sim", "generate", "--count", "2", "--size", "16", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "No space left on device" in err
    assert list(tmp_path.iterdir()) == []


def test_non_utf8_file_name(tmp_path: Path) -> None:
    """A file name in another encoding: exit 2 naming it, not a traceback from GDAL."""
    name = os.fsdecode(b"\xffdem.tif")
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "trailblazer",
            "features",
            "--dem",
            str(tmp_path / name),
            "--resolution",
            "100",
            "-o",
            str(tmp_path / "out.tif"),
        ],
        capture_output=True,
        text=True,
        errors="replace",
        timeout=120,
        check=False,
    )
    assert res.returncode == 2
    assert "not valid UTF-8" in res.stderr and "\\xffdem.tif" in res.stderr
    assert "Traceback" not in res.stderr


def _features_cmd(out: Path) -> list[str]:
    from trailblazer.site.defaults import demo_inputs

    files = demo_inputs()
    base = [sys.executable, "-m", "trailblazer", "features", "--dem", str(files["dem"])]
    return [*base, "--osm", str(files["osm"]), "--resolution", "15", "-o", str(out), "--overwrite"]


@pytest.mark.slow
def test_features_interrupted_at_random_points_then_rerun(tmp_path: Path) -> None:
    """SIGINT/SIGTERM while ``features`` runs: exit 130, the previous stack untouched, no
    temporary file; the re-run then writes the same stack as an uninterrupted run. A signal
    after the new stack is in place (its last steps, the interpreter's exit) leaves the new
    stack, whole; never a part of one."""
    import random

    ref = tmp_path / "ref.tif"
    t0 = time.monotonic()
    subprocess.run(_features_cmd(ref), check=True, capture_output=True, timeout=300)
    span = time.monotonic() - t0
    out = tmp_path / "out" / "stack.tif"
    out.parent.mkdir()
    out.write_bytes(b"previous stack")
    rng = random.Random(int(os.environ.get("TRAILBLAZER_FAULT_SEED", "0")))
    interrupted = 0
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGTERM):
        proc = subprocess.Popen(
            _features_cmd(out),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            preexec_fn=_as_from_a_shell,
        )
        time.sleep(rng.uniform(0.1, 0.75) * span)  # (a run takes 3-4 s here)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
        assert [p.name for p in out.parent.iterdir()] == ["stack.tif"]
        done = out.read_bytes() != b"previous stack"  # the signal came after the new stack was in
        if proc.returncode != 0:
            # -2: CPython re-raises a SIGINT at exit; -15: a SIGTERM in the interpreter's exit,
            # once the CLI's handler is gone (seen on a loaded machine), only after the stack
            allowed = (130, -signal.SIGINT, *((-signal.SIGTERM,) if done else ()))
            assert proc.returncode in allowed, err
            assert "Traceback" not in err
        if done:
            assert out.read_bytes() == ref.read_bytes()
            out.write_bytes(b"previous stack")
            continue
        assert proc.returncode != 0
        interrupted += 1
    assert interrupted >= 2
    subprocess.run(_features_cmd(out), check=True, capture_output=True, timeout=300)
    assert out.read_bytes() == ref.read_bytes()


@pytest.mark.parametrize("guarded", [True, False])
def test_signal_during_a_heavy_import_waits_for_it(tmp_path, monkeypatch, guarded):
    """A Ctrl-C landing inside the first import of torch (C++ initialisers) aborted `run`
    (exit -6, or -2 with no message). The CLI holds SIGINT/SIGTERM while such a package loads:
    its code runs to the end, then the interrupt comes. Unguarded (the oracle), the same
    signal breaks the import in the middle."""
    name = f"tb_heavy_{int(guarded)}"
    marker = tmp_path / "loaded"
    (tmp_path / f"{name}.py").write_text(
        "import os, signal, time\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(0.2)\n"
        f"open({str(marker)!r}, 'w').close()\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli_main, "_UNINTERRUPTIBLE_IMPORTS", frozenset({name}))
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    guard = cli_main._DeferSignalsWhileImporting()
    if guarded:
        sys.meta_path.insert(0, guard)
    try:
        with pytest.raises(KeyboardInterrupt):
            __import__(name)
            time.sleep(0.2)  # an interrupt is raised at the next bytecode at the latest
    finally:
        if guarded:
            sys.meta_path.remove(guard)
        signal.signal(signal.SIGINT, old)
        sys.modules.pop(name, None)
    assert marker.exists() is guarded


class _InitialiserLoader(importlib.abc.Loader):
    """A loader whose ``create_module`` is a C initialiser's stand-in: a signal comes in the
    middle of it, and it records whether it ran to its end."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> Any:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
        self.marker.touch()
        return None

    def exec_module(self, module: Any) -> None:
        pass


@pytest.mark.parametrize("guarded", [True, False])
def test_signal_during_an_extension_initialiser_waits_for_it(tmp_path, monkeypatch, guarded):
    """An extension module initialises in its loader's ``create_module`` (matplotlib's
    ``ft2font``, interrupted there, left objects that the C exit handlers freed without the
    GIL: exit -6 after a clean stop). The CLI holds the signal there too, for submodules of
    the listed packages; unguarded (the oracle), the initialiser is broken in the middle."""
    name = "tb_pkg.ext"
    marker = tmp_path / "initialised"
    spec = importlib.machinery.ModuleSpec(name, _InitialiserLoader(marker))
    monkeypatch.setattr(importlib.machinery.PathFinder, "find_spec", lambda *a, **k: spec)
    monkeypatch.setattr(cli_main, "_UNINTERRUPTIBLE_IMPORTS", frozenset({"tb_pkg"}))
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    guard = cli_main._DeferSignalsWhileImporting()
    try:
        with pytest.raises(KeyboardInterrupt):
            if guarded:
                found = guard.find_spec(name, None)
                assert found is not None and found.loader is not None
                found.loader.create_module(found)
            else:
                spec.loader.create_module(spec)  # type: ignore[union-attr]
            time.sleep(0.2)  # an interrupt is raised at the next bytecode at the latest
    finally:
        signal.signal(signal.SIGINT, old)
    assert marker.exists() is guarded


def test_matplotlib_submodules_load_with_signals_held():
    """``ft2font`` is imported as ``matplotlib.ft2font``: every module of the listed packages
    is held, not only the top-level name (the first picture imports it long after
    ``matplotlib`` itself)."""
    assert cli_main._uninterruptible("matplotlib.ft2font")
    assert cli_main._uninterruptible("torch._C")
    assert not cli_main._uninterruptible("matplotlibx")
    assert not cli_main._uninterruptible("numpy")


@pytest.mark.parametrize("nth", [1, 2, 3, 4])
def test_a_signal_pending_while_handlers_are_swapped_leaves_none_swapped(monkeypatch, nth):
    """``signal.signal`` first runs the handlers of signals already received: a Ctrl-C
    pending at the ``nth`` swap of a hold (two to set, two to restore) raises there, before
    that swap. The hold still puts every handler back, and the interrupt comes."""
    real = signal.signal
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    calls: list[int] = []
    body: list[bool] = []

    def pending_at_nth(signum: int, handler: Any) -> Any:
        calls.append(signum)
        if len(calls) == nth:
            raise KeyboardInterrupt  # the pending signal's handler ran, nothing swapped
        return real(signum, handler)

    monkeypatch.setattr(signal, "signal", pending_at_nth)
    with pytest.raises(KeyboardInterrupt), held_interrupts():
        body.append(True)
    monkeypatch.undo()
    assert {s: signal.getsignal(s) for s in before} == before
    assert body == ([] if nth <= 2 else [True])  # a signal from before the block stops it


_EXEC_INTERRUPTED = """
import os, signal, sys
from trailblazer.interrupts import forget_unhandled_interrupt
def stop(signum, frame):
    raise KeyboardInterrupt
signal.signal(signal.SIGTERM, stop)
try:  # as when a SIGTERM lands while an import makes a dataclass's methods
    exec("import os, signal\\nos.kill(os.getpid(), signal.SIGTERM)\\nfor i in range(99): pass")
except KeyboardInterrupt:
    pass
if sys.argv[1:] == ["forget"]:
    forget_unhandled_interrupt()
sys.exit(130)
"""


def test_an_interrupt_caught_from_exec_code_exits_130(tmp_path: Path) -> None:
    """CPython records a KeyboardInterrupt that left code run by exec of a string, and under
    ``python -m`` ends the process by SIGINT (-2) although the program caught it and exits
    130: `run`'s SIGTERM fault test saw -2 with empty stderr (5 of 60 SIGTERMs in the first
    second; typer also hid the interrupt as a silent Exit(130)). forget_unhandled_interrupt,
    called on every interrupted exit, clears the record."""
    (tmp_path / "exec_interrupted.py").write_text(_EXEC_INTERRUPTED)

    def status(*args: str) -> int:
        cmd = [sys.executable, "-m", "exec_interrupted", *args]
        return subprocess.run(cmd, cwd=tmp_path, capture_output=True, timeout=60).returncode

    assert status("forget") == 130
    assert status() in (-signal.SIGINT, 130)  # -2 on CPython 3.11: the record this clears
