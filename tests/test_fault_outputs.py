"""Outputs are transactions (fault suite): signals, full disks and leftovers never cost a site
its previous good outputs.

The site is the shipped demo site at a coarse resolution (a run takes seconds). ``trailblazer
run`` is started as a subprocess through the real entry point and

* interrupted by SIGINT, SIGTERM (and once SIGKILL) after a seeded random delay, or a seeded
  moment after ``exports: running``: the outputs must be the previous set or the new set, each
  file whole (never partial, never missing), no temporary file left (after SIGKILL: none after
  the re-run), and the re-run must finish with the same outputs as an uninterrupted run;
* run under a file size limit (``ulimit -f``, as ``RLIMIT_FSIZE``) that makes an export fail:
  exit status 2, one line naming the file and the cause, no traceback, the previous exports
  byte-identical and no temporary file left.

The first tests check the pieces in-process: write failures become ``OutputWriteError``
(ENOSPC, EFBIG, EROFS, EACCES, GDAL's silent truncation), stale temporaries of dead processes
are removed and those of live ones kept, and SIGTERM removes a writer's temporary.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import random
import re
import resource
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import trailblazer.io.atomic as atomic
from trailblazer.errors import InputFileError, OutputWriteError
from trailblazer.export.bundle import write_costmap_cog
from trailblazer.grid import GridSpec
from trailblazer.io.atomic import (
    _TMP_RE,
    StagedOutputs,
    atomic_path,
    remove_stale_temporaries,
    staged_folder,
)
from trailblazer.raster import Raster
from trailblazer.site.pipeline import init_site, run_site

pytestmark = pytest.mark.fault

#: Resolutions of the site's previous run (A) and of the interrupted one (B): every file differs.
RES_A, RES_B = 150.0, 120.0
CLI = [sys.executable, "-m", "trailblazer"]
#: One core for the subprocesses (torch, numba): the suite is sized for one.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
_TMP_NAME = re.compile(r"^\..+\.tmp(\..*)?$")


def _temporaries(folder: Path) -> list[Path]:
    """Every temporary file or staging folder (``.NAME.*.tmp*``) under ``folder``."""
    return sorted(p for p in folder.rglob(".*") if _TMP_NAME.match(p.name))


def _limit_fsize(limit: int) -> None:
    _, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))


# ------------------------------------------------------------------------ write failures
def _costmap(n: int = 300) -> Raster:
    g = GridSpec.from_bounds((500000, 5500000, 500000 + 10 * n, 5500000 + 10 * n), 10, 32632)
    data = np.random.default_rng(0).uniform(1, 50, (n, n)).astype(np.float32)
    return Raster(data, g, ("cost",))


def test_gdal_truncation_under_file_size_limit_is_an_error(tmp_path: Path) -> None:
    """GDAL only logs a failed write (EFBIG) and leaves a truncated file: never renamed in."""
    target = tmp_path / "costmap.tif"
    target.write_bytes(b"previous")
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    _limit_fsize(20_000)
    try:
        with pytest.raises(OutputWriteError, match="file size limit") as exc:
            write_costmap_cog(_costmap(), target, overwrite=True)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert "costmap.tif" in str(exc.value) and "ulimit -f" in str(exc.value)
    assert exc.value.errno == errno.EFBIG
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["costmap.tif"]


@pytest.mark.parametrize("threads", ["1", "ALL_CPUS"])
@pytest.mark.parametrize(
    ("n", "limit", "blocks"),
    [
        (1000, 1_000_000, False),  # the overviews' temporary reaches it (GDAL deletes that)
        (1000, 3_000_000, False),  # the COG itself
        (2000, 14_000_000, False),
        (1000, 1_000_000, True),  # the staged tiles reach it
        (2000, 8_000_000, True),
        (2000, 17_000_000, True),  # the COG copy of the tiles
    ],
)
def test_file_size_limit_is_named_wherever_gdal_hits_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, threads: str, n: int, limit: int, blocks: bool
) -> None:
    """A COG written past ``ulimit -f`` is an OutputWriteError naming the limit, however GDAL
    reports it (a raw read or write error, or nothing, with compression threads) and whatever
    file it was in, from memory or block by block; the previous file stays."""
    import trailblazer.io.geotiff as gt
    from trailblazer.grid import Window

    monkeypatch.setenv("GDAL_NUM_THREADS", threads)
    target = tmp_path / "costmap.tif"
    target.write_bytes(b"previous")
    r = _costmap(n)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    _limit_fsize(limit)
    try:
        with pytest.raises(OutputWriteError, match="file size limit") as exc:
            if not blocks:
                write_costmap_cog(r, target, overwrite=True)
            with gt.write_blocks(target, r.grid, ["cost"], dtype="float32", overwrite=True) as w:
                for r0 in range(0, n, 256):
                    w(Window(r0, 0, min(256, n - r0), n), r.data[:, r0 : r0 + 256])
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert exc.value.errno == errno.EFBIG and str(limit) in str(exc.value)
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["costmap.tif"]


@pytest.mark.parametrize(
    ("code", "words"),
    [
        (errno.ENOSPC, "disk is full"),
        (errno.EFBIG, "file size limit"),
        (errno.EROFS, "read-only"),
        (errno.EACCES, "permission was denied"),
    ],
)
def test_write_errors_name_the_file_and_cause(tmp_path: Path, code: int, words: str) -> None:
    target = tmp_path / "route.kml"
    with pytest.raises(OutputWriteError, match=words) as exc:
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise OSError(code, os.strerror(code))
    msg = str(exc.value)
    assert msg.startswith(f"{target}: cannot write the file") and "To fix it" in msg
    assert "See previous exception" not in msg and list(tmp_path.iterdir()) == []


def test_gdal_style_failure_on_a_full_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """ "Write failed. See previous exception" (no errno) on a full disk names the cause."""
    real = os.statvfs

    class Full:
        def __init__(self, st: Any) -> None:
            self.f_blocks, self.f_flag = st.f_blocks, st.f_flag
            self.f_bfree = self.f_bavail = 0

    monkeypatch.setattr(os, "statvfs", lambda p: Full(real(p)))
    with pytest.raises(OutputWriteError, match="disk is full") as exc:
        with atomic_path(tmp_path / "features.tif") as tmp:
            tmp.write_bytes(b"x")
            raise RuntimeError("Write failed. See previous exception")
    assert "features.tif" in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_read_only_folder_at_temporary_creation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(*a: Any, **k: Any) -> Any:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(atomic, "_create_file", refuse)
    with pytest.raises(OutputWriteError, match="read-only"):
        with atomic_path(tmp_path / "map.html"):
            pass


def test_other_errors_are_not_write_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="a bug"):
        with atomic_path(tmp_path / "x.txt") as tmp:
            tmp.write_text("x")
            raise ValueError("a bug")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------ temporaries
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporaries_removed_live_ones_kept(tmp_path: Path) -> None:
    dead = tmp_path / f".out.tif.{_dead_pid()}-{atomic._HOST}-abcdefgh.tmp.tif"
    dead_aux = Path(f"{dead}.aux.xml")
    staging = tmp_path / f".exports.{_dead_pid()}-{atomic._HOST}-abcdefgh.tmp"
    live = tmp_path / f".out.tif.{os.getppid()}-{atomic._HOST}-abcdefgh.tmp.tif"
    mine = tmp_path / f".out.tif.{os.getpid()}-{atomic._HOST}-abcdefgh.tmp.tif"
    other_host = tmp_path / f".out.tif.{_dead_pid()}-00000000-abcdefgh.tmp.tif"
    legacy = tmp_path / ".costmap.tif.k2j3l4m5.tmp.tif"
    unknown_legacy = tmp_path / ".notes.txt.k2j3l4m5.tmp.txt"
    for p in (dead, dead_aux, live, mine, other_host, legacy, unknown_legacy):
        p.write_bytes(b"x" * 100)
    staging.mkdir()
    (staging / "route.kml").write_text("half")
    old = time.time() - 3600
    os.utime(legacy, (old, old))
    os.utime(unknown_legacy, (old, old))
    removed = remove_stale_temporaries(tmp_path, {"costmap.tif"})
    assert sorted(removed) == sorted([dead, dead_aux, staging, legacy])
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert kept == sorted(p.name for p in (live, mine, other_host, unknown_legacy))


def test_atomic_write_sweeps_its_folder(tmp_path: Path) -> None:
    """A write into a folder removes a killed process's leftovers there (once per process)."""
    dead = tmp_path / f".route.kml.{_dead_pid()}-{atomic._HOST}-abcdefgh.tmp.kml"
    dead.write_text("x" * 1000)
    legacy = tmp_path / ".route.csv.abcdefgh.tmp.csv"
    legacy.write_text("x")
    old = time.time() - 3600
    os.utime(legacy, (old, old))
    with atomic_path(tmp_path / "route.csv") as tmp:
        tmp.write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["route.csv"]


_TERM_CHILD = textwrap.dedent(
    """
    import sys, time
    from trailblazer.io.atomic import StagedOutputs, atomic_path
    with StagedOutputs(sys.argv[1], "exports") as stage:
        with atomic_path(stage.path / "big.tif") as tmp:
            tmp.write_bytes(b"x" * 1000)
            print("ready", flush=True)
            time.sleep(60)
    """
)


def test_sigterm_removes_the_writers_temporaries(tmp_path: Path) -> None:
    """Without any handler of the application's, SIGTERM still removes the temporaries."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _TERM_CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    assert len(_temporaries(tmp_path)) == 2  # the staging folder and the file in it
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == -signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def test_staged_outputs_swap_only_on_commit(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "b.txt").write_text("old b")
    with pytest.raises(KeyboardInterrupt):
        with StagedOutputs(tmp_path, "exports") as stage:
            (stage.path / "a.txt").write_text("new a")
            raise KeyboardInterrupt
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {
        "a.txt": "old a",
        "b.txt": "old b",
    }
    seen: list[str] = []
    with StagedOutputs(tmp_path, "exports") as stage:
        for n in ("a", "b"):
            (stage.path / f"{n}.txt").write_text(f"new {n}")
        stage.commit(
            {n: stage.path / f"{n}.txt" for n in ("a", "b")},
            then=lambda final: seen.extend(sorted(final)),
        )
    assert seen == ["a", "b"]
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {
        "a.txt": "new a",
        "b.txt": "new b",
    }


def _contents(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.iterdir() if p.is_file()}


def test_staged_outputs_commit_is_all_or_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A rename that fails half-way through the set puts the files already moved back."""
    for n in ("a", "b"):
        (tmp_path / f"{n}.txt").write_text(f"old {n}")
    real_replace = os.replace

    def full_disk_at_c(src: Any, dst: Any) -> None:
        if Path(dst).name == "c.txt":
            raise OSError(errno.ENOSPC, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full_disk_at_c)
    with pytest.raises(OutputWriteError, match="c.txt: cannot write the file: the disk is full"):
        with StagedOutputs(tmp_path, "exports") as stage:
            for n in ("a", "b", "c"):  # a and b replace files, c would be new
                (stage.path / f"{n}.txt").write_text(f"new {n}")
            stage.commit({n: stage.path / f"{n}.txt" for n in ("a", "b", "c")})
    monkeypatch.undo()
    assert _contents(tmp_path) == {"a.txt": "old a", "b.txt": "old b"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_staged_outputs_refuse_a_folder_in_place_of_an_output(tmp_path: Path) -> None:
    """A folder where one of the files goes: nothing is moved, and the message names it."""
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "b.kml").mkdir()
    with pytest.raises(OutputWriteError, match=r"b\.kml: a folder stands where this output"):
        with StagedOutputs(tmp_path, "exports") as stage:
            for name in ("a.txt", "b.kml"):
                (stage.path / name).write_text("new")
            stage.commit({name: stage.path / name for name in ("a.txt", "b.kml")})
    assert _contents(tmp_path) == {"a.txt": "old a"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.kml"]


def test_check_output_refuses_a_folder_where_the_file_goes(tmp_path: Path) -> None:
    # train -o DIR --overwrite trained for the whole run, then failed naming a temporary
    from trailblazer.io.atomic import check_output

    folder = tmp_path / "model.pt"
    folder.mkdir()
    for overwrite in (False, True):
        with pytest.raises(InputFileError, match="is a folder, not a file to write"):
            check_output(folder, overwrite)
    assert folder.is_dir()


def test_staged_outputs_put_back_when_then_fails(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("old a")

    def broken_state(final: dict[str, Path]) -> None:
        raise OSError(errno.EIO, "Input/output error")

    with pytest.raises(OutputWriteError, match="cannot replace it"):
        with StagedOutputs(tmp_path, "exports") as stage:
            for n in ("a", "b"):
                (stage.path / f"{n}.txt").write_text(f"new {n}")
            stage.commit({n: stage.path / f"{n}.txt" for n in ("a", "b")}, then=broken_state)
    assert _contents(tmp_path) == {"a.txt": "old a"}


# ------------------------------------------------------------------------ the real CLI
def _digest(p: Path) -> str:
    """Content hash; a GeoPackage's by its rows with GDAL's write timestamps masked."""
    if p.suffix != ".gpkg":
        return hashlib.sha256(p.read_bytes()).hexdigest()
    con = sqlite3.connect(f"file:{p}?mode=ro&immutable=1", uri=True)
    try:
        dump = "\n".join(con.iterdump())
    finally:
        con.close()
    dump = re.sub(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?Z", "<time>", dump)
    return hashlib.sha256(dump.encode()).hexdigest()


def _snapshot(site: Path) -> dict[str, str]:
    """Digest of every output of a site (exports and stage files; not the state's paths)."""
    out = site / "out"
    files = [p for p in out.iterdir() if p.is_file()]
    files += [p for p in (out / ".trailblazer").iterdir() if p.is_file() and p.suffix != ".json"]
    return {str(p.relative_to(out)): _digest(p) for p in files if not _TMP_NAME.match(p.name)}


def _exports(snap: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in snap.items() if not k.startswith(".trailblazer")}


def _set_resolution(site: Path, res: float) -> None:
    cfg = site / "site.toml"
    cfg.write_text(re.sub(r"(?m)^resolution = .*$", f"resolution = {res}", cfg.read_text()))


def _state_is_true(site: Path) -> None:
    """Every stage the state records has exactly the files, with the hashes, it says."""
    from trailblazer.site.state import file_digest, load_state, recorded_path

    state_file = site / "out" / ".trailblazer" / "state.json"
    for stage, rec in load_state(state_file).items():
        for k, path in rec["outputs"].items():
            digest = file_digest(recorded_path(path, state_file))
            assert digest == rec["hashes"][k], f"state of {stage} lies about {k}"


class Site:
    """The test site: its previous outputs (A), the uninterrupted new run's (B), counters."""

    def __init__(self, root: Path) -> None:
        self.path = root / "site"
        self.saved = root / "saved_a"
        self.ref = root / "ref_b"
        self.counts = {"cases": 0, "partial": 0, "destroyed": 0, "leftover": 0}
        self.statuses: list[tuple[str, int]] = []
        init_site(self.path)
        _set_resolution(self.path, RES_A)
        run_site(self.path)
        self.a = _snapshot(self.path)
        shutil.copytree(self.path, self.saved)
        init_site(self.ref)
        _set_resolution(self.ref, RES_B)
        t0 = time.perf_counter()
        proc = subprocess.run([*CLI, "run", str(self.ref)], capture_output=True, text=True, env=ENV)
        self.seconds = time.perf_counter() - t0
        assert proc.returncode == 0, proc.stderr
        self.b = _snapshot(self.ref)
        assert set(self.a) == set(self.b)
        same = {k for k in self.a if self.a[k] == self.b[k]}
        assert same <= {"route_waypoints.csv"}, same  # the waypoints may not move

    def reset(self) -> None:
        """The site as after its previous run, configured for the new one (B)."""
        shutil.rmtree(self.path)
        shutil.copytree(self.saved, self.path)
        _set_resolution(self.path, RES_B)

    def check_outputs(self, whole_set: bool) -> None:
        """Every output is A's or B's (exports: all A's or all B's when ``whole_set``)."""
        now = _snapshot(self.path)
        partial = [k for k, v in now.items() if v not in (self.a.get(k), self.b.get(k))]
        destroyed = [k for k in self.a if k not in now] + partial
        self.counts["partial"] += len(partial)
        self.counts["destroyed"] += len(destroyed)
        assert not partial and not destroyed, (partial, destroyed)
        if whole_set:
            assert _exports(now) in (_exports(self.a), _exports(self.b))
        _state_is_true(self.path)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Any:
    s = Site(tmp_path_factory.mktemp("fault_outputs"))
    yield s
    print(f"\nfault_outputs: {json.dumps(s.counts)}; statuses {s.statuses}; run {s.seconds:.1f} s")


def _interrupt(
    proc: subprocess.Popen[str], sig: signal.Signals, delay: float, after: str | None
) -> str:
    """Send ``sig`` ``delay`` seconds after start (or after the stderr line ``after``)."""
    assert proc.stderr is not None
    seen = ""
    if after is not None:
        for line in proc.stderr:
            seen += line
            if after in line:
                break
    time.sleep(delay)
    proc.send_signal(sig)
    _, rest = proc.communicate(timeout=120)
    return seen + rest


CASES = [
    (signal.SIGINT, None, 1),
    (signal.SIGINT, "exports: running", 2),
    (signal.SIGINT, None, 3),
    (signal.SIGTERM, None, 4),
    (signal.SIGTERM, "exports: running", 5),
    (signal.SIGTERM, None, 6),
    (signal.SIGKILL, "exports: running", 7),
]


@pytest.mark.slow
@pytest.mark.xdist_group("fault_outputs")  # the CLI cases share one site: one worker
@pytest.mark.parametrize(
    ("sig", "after", "seed"),
    CASES,
    ids=[f"{signal.Signals(s).name}-{a.split(':')[0] if a else 'random'}-{n}" for s, a, n in CASES],
)
def test_signal_keeps_previous_outputs(
    site: Site, sig: signal.Signals, after: str | None, seed: int
) -> None:
    rng = random.Random(seed)
    delay = rng.uniform(0, 1.2) if after else rng.uniform(0.5, 0.9 * site.seconds)
    site.reset()
    site.counts["cases"] += 1
    proc = subprocess.Popen(
        [*CLI, "run", str(site.path)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env=ENV,
    )
    err = _interrupt(proc, sig, delay, after)
    site.statuses.append((signal.Signals(sig).name, proc.returncode))
    if proc.returncode != 0:  # else it finished before the signal: B's outputs
        interrupted: dict[int, tuple[int, ...]] = {
            signal.SIGINT: (130, -signal.SIGINT),  # 130 from the CLI, -2 while it starts
            signal.SIGTERM: (130, -signal.SIGTERM, 128 + signal.SIGTERM),
            signal.SIGKILL: (-signal.SIGKILL,),
        }
        want = interrupted[sig]
        assert proc.returncode in want, err
        assert "Traceback" not in err, err
    site.check_outputs(whole_set=sig != signal.SIGKILL)
    left = _temporaries(site.path)
    if sig != signal.SIGKILL:
        site.counts["leftover"] += len(left)
        assert left == [], left
    rerun = subprocess.run([*CLI, "run", str(site.path)], capture_output=True, text=True, env=ENV)
    assert rerun.returncode == 0, rerun.stderr
    left = _temporaries(site.path)
    site.counts["leftover"] += len(left)
    assert left == [], left
    assert _snapshot(site.path) == site.b


@pytest.mark.slow
@pytest.mark.xdist_group("fault_outputs")
@pytest.mark.parametrize("which", ["first-big-export", "largest-export"])
def test_file_size_limit_during_exports(site: Site, which: str) -> None:
    """``ulimit -f`` that lets the stages through and fails an export: exit 2, A's exports."""
    sizes = {k: (site.ref / "out" / k).stat().st_size for k in site.b}
    stage_max = max(v for k, v in sizes.items() if k.startswith(".trailblazer"))
    stage_max = max(stage_max, (site.ref / "out" / ".trailblazer" / "state.json").stat().st_size)
    export_sizes = sorted(v for k, v in sizes.items() if not k.startswith(".trailblazer"))
    limit = stage_max + 4096 if which == "first-big-export" else export_sizes[-1] - 1
    assert stage_max < limit < export_sizes[-1]
    site.reset()
    site.counts["cases"] += 1
    proc = subprocess.run(
        [*CLI, "run", str(site.path)],
        capture_output=True,
        text=True,
        env=ENV,
        preexec_fn=lambda: _limit_fsize(limit),
    )
    site.statuses.append((f"ulimit-f {limit}", proc.returncode))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("trailblazer: error:")]
    assert len(lines) == 1 and "file size limit" in lines[0], proc.stderr
    failed = re.search(r"error: (\S+): cannot write", lines[0])
    assert failed and Path(failed[1]).name in {Path(k).name for k in site.b}, lines[0]
    now = _snapshot(site.path)
    assert _exports(now) == _exports(site.a)
    site.check_outputs(whole_set=True)
    left = _temporaries(site.path)
    site.counts["leftover"] += len(left)
    assert left == [], left


def test_an_interrupt_right_after_a_temporary_is_created_leaves_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A signal that comes while a temporary is being created is delivered right after it
    (its handler raising at the next bytecode); the temporary's name is held before it
    exists, so the clean-up still finds it (it was left behind in a signal test)."""
    real_create, real_mkdir = atomic._create_file, Path.mkdir

    def create_then_interrupt(path: Path) -> None:
        real_create(path)
        raise KeyboardInterrupt

    def mkdir_then_interrupt(self: Path, *args: Any, **kwargs: Any) -> None:
        real_mkdir(self, *args, **kwargs)
        if self.name.endswith(".tmp"):
            raise KeyboardInterrupt

    monkeypatch.setattr(atomic, "_create_file", create_then_interrupt)
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "out.txt"):
        pytest.fail("the block must not run")
    monkeypatch.setattr(Path, "mkdir", mkdir_then_interrupt)
    with pytest.raises(KeyboardInterrupt), StagedOutputs(tmp_path / "dest", "exports"):
        pytest.fail("the block must not run")
    with pytest.raises(KeyboardInterrupt), staged_folder(tmp_path / "set"):
        pytest.fail("the block must not run")
    monkeypatch.undo()
    assert [p.name for p in tmp_path.rglob("*")] == ["dest"]
    assert not any(str(tmp_path) in p for p in atomic._tracked)


def test_staged_folder_replaces_the_folder_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "set"
    target.mkdir()
    (target / "old.txt").write_text("old")
    for failure in (KeyboardInterrupt(), OSError(errno.EIO, "boom")):
        with pytest.raises(type(failure)), staged_folder(target) as stage:
            (stage / "new.txt").write_text("new")
            raise failure
        assert [p.name for p in tmp_path.iterdir()] == ["set"]
        assert [p.name for p in target.iterdir()] == ["old.txt"]
    with staged_folder(target) as stage:
        assert stage.parent == tmp_path and stage.name.startswith(".set.")
        (stage / "new.txt").write_text("new")
        assert target.exists()  # the old folder stays until the block is done
    assert [p.name for p in tmp_path.iterdir()] == ["set"]
    assert [p.name for p in target.iterdir()] == ["new.txt"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o777 & ~umask  # not the staging folder's 0700
    assert not any(str(tmp_path) in p for p in atomic._tracked)
    with staged_folder(tmp_path / "fresh") as stage:  # no folder there before
        (stage / "a").write_text("a")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fresh", "set"]


def test_staged_folder_keeps_the_old_folder_when_the_swap_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "set"
    target.mkdir()
    (target / "old.txt").write_text("old")
    real_replace = os.replace

    def full_disk(src: Any, dst: Any) -> None:
        if Path(src).name.startswith(".set."):
            raise OSError(errno.ENOSPC, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(OutputWriteError, match="disk is full"), staged_folder(target) as stage:
        (stage / "new.txt").write_text("new")
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["set"]
    assert [p.name for p in target.iterdir()] == ["old.txt"]


@pytest.mark.parametrize("name", ["a" * 240 + ".tif", "é" * 120 + ".gpkg", "b" * 250 + ".tif"])
def test_a_long_legal_name_is_written(tmp_path: Path, name: str) -> None:
    """A name of 223-255 bytes is legal, but its temporary was not ("File name too long",
    naming the temporary): the temporary's copy of the name is cut, leaving room for GDAL's
    and SQLite's sidecars, and it is still a temporary the clean-up knows."""
    target = tmp_path / name
    with atomic_path(target, overwrite=False) as tmp:
        assert len(tmp.name.encode()) <= 255 - len("-journal")
        m = _TMP_RE.match(tmp.name)
        assert m is not None and int(m["pid"]) == os.getpid()
        assert tmp.suffix == target.suffix
        tmp.write_bytes(b"x")
    assert target.read_bytes() == b"x"
    assert [p.name for p in tmp_path.iterdir()] == [name]
