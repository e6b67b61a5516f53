"""The block engine (``trailblazer.blocks``): serial and on Dask, its failures, and the
costmap on two local Dask workers bitwise equal to the serial run (through the CLI).

Cluster start-up here (2 cores): about 4 s; workers importing torch and loading the model
another few seconds, so the costmap runs stay on a small stack.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import dask
import numpy as np
import pytest

from trailblazer.blocks import BlockEngineError, Engine, block_windows, run_blocks
from trailblazer.cli.main import main
from trailblazer.errors import InputError, InputFileError, ResourceError
from trailblazer.grid import Window
from trailblazer.io.geotiff import read_raster
from trailblazer.site.defaults import demo_inputs

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def importable_here() -> Iterator[None]:
    """The block functions below are this module's (``tests.test_blocks_dask``): with the
    repository root on ``sys.path`` the in-process scheduler and the worker processes
    (spawned with this ``sys.path``) import it as pickle asks."""
    sys.path.insert(0, str(ROOT))
    yield
    sys.path.remove(str(ROOT))


def _label(window: Window) -> int:
    return window.row_off * 1000 + window.col_off


def _refuse_second_row(window: Window) -> int:
    if window.row_off == 2:
        raise InputFileError("stack.tif", f"cannot read block {window.row_off},{window.col_off}")
    return _label(window)


def _too_large(window: Window) -> int:
    """A MemoryError subclass raised from another exception (tblib cannot rebuild those)."""
    try:
        raise OSError("a cause only the worker has")
    except OSError as exc:
        raise ResourceError(f"block {window.row_off},{window.col_off} needs 9 GB") from exc


def _die_once(marker: str, window: Window) -> int:
    """Kill this worker the first time it runs the first block."""
    if window.row_off == 0 and window.col_off == 0 and not os.path.exists(marker):
        Path(marker).touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return _label(window)


def _always_die(window: Window) -> int:
    os.kill(os.getpid(), signal.SIGKILL)
    return 0


WINDOWS = block_windows((5, 7), 2)  # 3 x 4 blocks, the last row and column cut


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """A running local cluster of two worker processes, by its address."""
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        yield cluster.scheduler_address


def test_many_small_blocks_get_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    from trailblazer.blocks import MANY_BLOCKS

    def cells(w: Window) -> int:
        return w.height * w.width

    tiny = block_windows((70, 70), 1)  # 4,900 blocks of one cell
    with caplog.at_level("WARNING", logger="trailblazer.blocks"):
        assert sum(n for _, n in run_blocks(cells, tiny)) == 4900
    assert len(tiny) > MANY_BLOCKS and "a larger --block" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="trailblazer.blocks"):
        assert sum(n for _, n in run_blocks(cells, block_windows((70, 70), 8))) == 4900
    assert not caplog.records


def test_serial_in_order_with_progress() -> None:
    seen: list[tuple[int, int]] = []
    out = list(run_blocks(_label, WINDOWS, progress=lambda d, n: seen.append((d, n))))
    assert [w for w, _ in out] == WINDOWS and [r for _, r in out] == [_label(w) for w in WINDOWS]
    assert seen == [(i, 12) for i in range(1, 13)]
    assert WINDOWS[-1] == Window(4, 6, 1, 1)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"workers": 0}, "workers must be at least 1"),
        ({"workers": 2, "scheduler": "tcp://h:8786"}, "not both"),
        ({"max_in_flight": 0}, "max_in_flight"),
        ({"connect_timeout_s": 0}, "timeouts must be positive"),
    ],
)
def test_bad_engines_refused(kw: dict[str, Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        Engine(**kw)
    with pytest.raises(InputError, match="block size"):
        block_windows((3, 3), 0)


def test_on_a_scheduler_every_block_once(scheduler: str) -> None:
    seen: list[int] = []
    engine = Engine(scheduler=scheduler, max_in_flight=3)
    out = dict(run_blocks(_label, WINDOWS, engine, progress=lambda d, n: seen.append(d)))
    assert out == {w: _label(w) for w in WINDOWS}
    assert seen == list(range(1, 13))


def test_a_block_error_arrives_as_raised(scheduler: str) -> None:
    """InputFileError(path, problem), raised on a worker, comes back whole (class, attributes)."""
    with pytest.raises(InputFileError, match=r"stack\.tif: cannot read block 2,") as err:
        list(run_blocks(_refuse_second_row, WINDOWS, Engine(scheduler=scheduler)))
    assert err.value.path == "stack.tif" and err.value.problem.startswith("cannot read")
    with pytest.raises(ResourceError, match=r"block \d+,\d+ needs 9 GB") as too_large:
        list(run_blocks(_too_large, WINDOWS, Engine(scheduler=scheduler)))
    assert too_large.value.__cause__ is None  # the worker's cause stays there


def test_a_killed_worker_is_replaced_and_its_block_rerun(scheduler: str, tmp_path: Path) -> None:
    func = partial(_die_once, str(tmp_path / "died"))
    out = dict(run_blocks(func, WINDOWS, Engine(scheduler=scheduler)))
    assert (tmp_path / "died").exists() and out == {w: _label(w) for w in WINDOWS}


def test_a_block_that_keeps_killing_workers_fails_the_run() -> None:
    start = time.monotonic()
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        pytest.raises(BlockEngineError, match="died .*Dask gave up after re-running it"),
    ):
        list(run_blocks(_always_die, WINDOWS[:2], Engine(workers=1)))
    assert time.monotonic() - start < 30


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def not_dask() -> Iterator[str]:
    """A server that answers every connection with an HTTP error: no Dask scheduler."""
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            with conn:
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n" * 64)
                time.sleep(0.2)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    stop.set()
    thread.join()
    server.close()


def test_a_cluster_that_cannot_run_the_blocks_fails_fast() -> None:
    """A scheduler whose cluster runs nothing (here: no workers; elsewhere: workers without
    Trailblazer, which cannot unpickle the blocks): refused in start_timeout_s, no hang."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, dashboard_address=":0") as idle:
        start = time.monotonic()
        engine = Engine(scheduler=idle.scheduler_address, start_timeout_s=3)
        with pytest.raises(BlockEngineError, match="did not run a first task within 3 s"):
            list(run_blocks(_label, WINDOWS, engine))
        assert time.monotonic() - start < 10


def test_a_scheduler_that_does_not_answer_fails_fast(not_dask: str) -> None:
    for address in (f"tcp://127.0.0.1:{_free_port()}", not_dask, "no-port"):
        start = time.monotonic()
        with pytest.raises(InputError, match="did not answer within 2 s.*--workers N"):
            list(run_blocks(_label, WINDOWS, Engine(scheduler=address, connect_timeout_s=2)))
        assert time.monotonic() - start < 8, address


@pytest.fixture
def silent() -> Iterator[str]:
    """A server that takes every connection and never sends a byte (an HTTP server waiting
    for a request does that to Dask's handshake)."""
    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except TimeoutError:
                continue

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    stop.set()
    thread.join()
    for conn in held:
        conn.close()
    server.close()


def test_a_server_that_never_answers_the_handshake_fails_fast(silent: str) -> None:
    """distributed.Client waited without limit (a field test's costmap ran 12 minutes on
    an HTTP server's port with --connect-timeout 3). Run in a process of its own, as the
    command runs: the abandoned attempt's thread ends with it."""
    code = (
        "import sys, time\n"
        "from trailblazer.blocks import Engine, run_blocks\n"
        "from trailblazer.errors import InputError\n"
        "from trailblazer.grid import Window\n"
        "t = time.monotonic()\n"
        "try:\n"
        f"    list(run_blocks(str, [Window(0, 0, 1, 1)], Engine(scheduler={silent!r}, "
        "connect_timeout_s=2)))\n"
        "except InputError as exc:\n"
        "    print(round(time.monotonic() - t, 1), exc)\n"
        "    sys.exit(2)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    took, _, message = proc.stdout.partition(" ")
    assert "did not answer as a Dask scheduler within 4 s" in message
    assert float(took) < 10


# ------------------------------------------------------------------- the costmap on Dask
@pytest.fixture(scope="module")
def stack30(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo stack at 30 m (237 × 270 cells)."""
    out = tmp_path_factory.mktemp("stack") / "s30.tif"
    files = demo_inputs()
    argv = ["features", "--dem", str(files["dem"]), "--osm", str(files["osm"])]
    assert main([*argv, "--resolution", "30", "-o", str(out)]) == 0
    return out


def test_costmap_on_two_workers_is_bitwise_the_serial_one(stack30: Path, tmp_path: Path) -> None:
    """10 s here when the machine is idle (35 s under load): mostly the workers' start."""
    argv = ["costmap", "-f", str(stack30), "--block", "128", "--tile", "64", "--overlap", "16"]
    assert main([*argv, "-o", str(tmp_path / "serial.tif"), "--threads", "1"]) == 0
    start = time.monotonic()
    assert main([*argv, "-o", str(tmp_path / "dask.tif"), "--workers", "2"]) == 0
    took = time.monotonic() - start
    serial, dask_ = (read_raster(tmp_path / f).band("cost") for f in ("serial.tif", "dask.tif"))
    assert np.isinf(serial).any() and np.isfinite(serial).any()
    np.testing.assert_array_equal(dask_, serial)
    assert took < 60
    assert sorted(os.listdir(tmp_path)) == ["dask.tif", "serial.tif"]


def test_cli_bad_scheduler_exits_2_fast(
    stack30: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c.tif"
    address = f"tcp://127.0.0.1:{_free_port()}"
    start = time.monotonic()
    argv = ["costmap", "-f", str(stack30), "-o", str(out), "--scheduler", address]
    assert main([*argv, "--connect-timeout", "2"]) == 2
    assert time.monotonic() - start < 10
    err = capsys.readouterr().err
    assert f"dask scheduler '{address}' did not answer within 2 s" in err and "Traceback" not in err
    assert not out.exists() and os.listdir(tmp_path) == []


def test_no_dask_and_no_torch_at_import() -> None:
    code = (
        "import sys; import trailblazer.blocks, trailblazer.models.predict, trailblazer.cli.main; "
        "from trailblazer.cli.main import main; main(['costmap', '--help']); "
        "heavy = [m for m in ('dask', 'distributed', 'torch') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


@pytest.mark.slow
def test_run_on_two_workers_gives_the_serial_site(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``trailblazer run --workers 2``: the costmap and route of the serial run, and the
    engine is not part of any stage's key (a serial rerun skips every stage)."""
    import json

    serial, dasked = tmp_path / "serial", tmp_path / "dask"
    for folder in (serial, dasked):
        assert main(["site", "init", str(folder)]) == 0
    assert main(["run", str(serial)]) == 0
    assert main(["run", str(dasked), "--workers", "2"]) == 0
    a, b = (read_raster(f / "out" / "costmap.tif").band("cost") for f in (serial, dasked))
    assert np.array_equal(np.isinf(a), np.isinf(b))
    # torch sums in another order on more threads: equal to float32 rounding
    np.testing.assert_allclose(b[np.isfinite(b)], a[np.isfinite(a)], rtol=1e-5)
    ra, rb = (json.loads((f / "out" / "route.geojson").read_text()) for f in (serial, dasked))
    assert rb["features"][0]["geometry"] == ra["features"][0]["geometry"]
    capsys.readouterr()
    assert main(["run", str(dasked), "--json"]) == 0  # serial now: nothing to run again
    summary = json.loads(capsys.readouterr().out)
    assert summary["ran"] == [] and set(summary["skipped"]) == {
        "features",
        "costmap",
        "route",
        "exports",
    }
