"""Block engine: run one function on each window of a grid, serially or on a Dask cluster.

A large raster job (a costmap of a 10⁸-cell site) is cut into square blocks of cells
(:func:`block_windows`); a picklable function computes one block from its
:class:`~trailblazer.grid.Window` and :func:`run_blocks` yields ``(window, result)`` as
the results come, so the caller writes each one and forgets it. Memory stays bounded:
at most ``max_in_flight`` blocks are submitted and not yet handed over.

Engines (:class:`Engine`)
-------------------------
* **serial** (the default): in this process, in row-major order.
* **local cluster** (``workers=N``): :class:`distributed.LocalCluster` with ``N`` worker
  processes of one thread each, started for the run and closed after it.
* **scheduler** (``scheduler="tcp://host:8786"``): an existing ``dask scheduler`` with
  workers on any number of machines; the same function runs there, so whatever it reads
  (files, models) must be at the same paths on every machine.

Dask is imported inside the functions that use it, so importing this module (and every
command that does) costs nothing. A function shipped to workers should load its large
inputs (a model file) itself, once per process, rather than carry them in each task.

Failures
--------
A block function's own error (a :class:`~trailblazer.errors.TrailblazerError`) reaches
the caller as it was raised. A worker that dies (killed, out of memory) has its block
re-run on another worker by Dask; a block that killed
``distributed.scheduler.allowed-failures`` workers (Dask's default: 3) fails the run with
:class:`BlockEngineError`. A scheduler that does not answer within
``connect_timeout_s`` (or answers but is no Dask scheduler) is an
:class:`~trailblazer.errors.InputError`, raised before any block runs.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import uuid
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from trailblazer.errors import InputError, TrailblazerError
from trailblazer.grid import Window

__all__ = ["BlockEngineError", "Engine", "Progress", "block_windows", "run_blocks"]

log = logging.getLogger(__name__)

T = TypeVar("T")
#: More blocks than this, of fewer cells each than :data:`SMALL_BLOCK_CELLS` on average,
#: get a warning: each block's fixed work (its reads, its halo, a task) then outweighs its
#: cells (``--block 1`` on a 300² grid ran for minutes in silence).
MANY_BLOCKS = 4096
SMALL_BLOCK_CELLS = 64 * 64

#: ``progress(blocks_done, blocks_total)``, called after each block is handed over.
Progress = Callable[[int, int], None]


class BlockEngineError(TrailblazerError, RuntimeError):
    """A block run failed for a reason outside the block function (workers lost)."""


@dataclass(frozen=True)
class Engine:
    """Where blocks run.

    Parameters
    ----------
    workers : int, optional
        Start a local Dask cluster of this many single-threaded worker processes.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) to send blocks to.
    connect_timeout_s : float
        How long to wait for ``scheduler`` to answer, seconds.
    max_in_flight : int, optional
        Blocks submitted and not yet handed to the caller (default: twice the workers'
        threads), which bounds the memory the results hold.
    start_timeout_s : float
        How long the cluster may take to accept the block function before the first block
        (its scheduler and a worker unpickle it, importing Trailblazer), seconds.

    Neither ``workers`` nor ``scheduler``: serial, in this process.
    """

    workers: int | None = None
    scheduler: str | None = None
    connect_timeout_s: float = 10.0
    max_in_flight: int | None = None
    start_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        if self.workers is not None and self.scheduler is not None:
            raise InputError(
                "give either a number of local workers or a scheduler address, not both"
            )
        if self.workers is not None and self.workers < 1:
            raise InputError(f"workers must be at least 1, got {self.workers}")
        if self.max_in_flight is not None and self.max_in_flight < 1:
            raise InputError(f"max_in_flight must be at least 1, got {self.max_in_flight}")
        if not (self.connect_timeout_s > 0 and self.start_timeout_s > 0):
            raise InputError(
                f"timeouts must be positive, got {self.connect_timeout_s}, {self.start_timeout_s}"
            )

    @property
    def serial(self) -> bool:
        """True when blocks run in this process."""
        return self.workers is None and self.scheduler is None


def block_windows(shape: tuple[int, int], block: int) -> list[Window]:
    """Windows of ``block × block`` cells covering a grid of ``shape``, row-major.

    The last row and column of windows are cut at the grid's edge.

    Raises
    ------
    InputError
        If ``block`` is not positive.

    Examples
    --------
    >>> [(w.row_off, w.col_off, w.height, w.width) for w in block_windows((3, 5), 2)]
    [(0, 0, 2, 2), (0, 2, 2, 2), (0, 4, 2, 1), (2, 0, 1, 2), (2, 2, 1, 2), (2, 4, 1, 1)]
    """
    if block < 1:
        raise InputError(f"block size must be at least 1 cell, got {block}")
    rows, cols = shape
    return [
        Window(r, c, min(block, rows - r), min(block, cols - c))
        for r in range(0, rows, block)
        for c in range(0, cols, block)
    ]


def run_blocks(
    func: Callable[[Window], T],
    windows: Sequence[Window],
    engine: Engine | None = None,
    *,
    progress: Progress | None = None,
) -> Generator[tuple[Window, T], None, None]:
    """``(window, func(window))`` for every window, in the order the results come.

    Parameters
    ----------
    func : callable
        ``func(window) -> result``; picklable (a module-level function or a
        :func:`functools.partial` of one) for a Dask engine.
    windows : sequence of Window
    engine : Engine, optional
        Serial (default), a local cluster or a scheduler.
    progress : callable, optional
        ``progress(done, total)`` after each result.

    Yields
    ------
    (Window, result)
        Serially in the order of ``windows``; on Dask in completion order.

    Raises
    ------
    InputError
        If the scheduler does not answer (or is no Dask scheduler).
    BlockEngineError
        If workers died on a block more often than Dask allows, or the cluster was lost.
    """
    engine = engine or Engine()
    _warn_small_blocks(windows)
    if engine.serial:
        yield from _serial(func, windows, progress)
    else:
        yield from _on_dask(func, windows, engine, progress)


def _warn_small_blocks(windows: Sequence[Window]) -> None:
    """Log a warning when there are many blocks of few cells (see :data:`MANY_BLOCKS`)."""
    if len(windows) <= MANY_BLOCKS:
        return
    cells = sum(w.height * w.width for w in windows) / len(windows)
    if cells < SMALL_BLOCK_CELLS:
        log.warning(
            "%d blocks of %.0f cells on average: each block's fixed work outweighs its cells, "
            "so this runs slowly; a larger --block (e.g. 512 or 1024) is much faster",
            len(windows),
            cells,
        )


def _serial(
    func: Callable[[Window], T], windows: Sequence[Window], progress: Progress | None
) -> Iterator[tuple[Window, T]]:
    for done, window in enumerate(windows, start=1):
        result = func(window)
        if progress is not None:
            progress(done, len(windows))
        yield window, result


def _distributed() -> Any:
    """:mod:`distributed`, imported on first use (untyped: its calls are ``Any``)."""
    import distributed

    return distributed


@contextlib.contextmanager
def _client(engine: Engine) -> Iterator[Any]:
    """A Dask client for ``engine`` (a local cluster is started and closed with it)."""
    dd = _distributed()
    with _quiet_dask():
        yield from _opened_client(dd, engine)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's loggers at WARNING inside (its INFO lines name every worker start and stop)."""
    loggers = [logging.getLogger(n) for n in ("distributed", "dask")]
    before = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(lg.getEffectiveLevel(), logging.WARNING))
    try:
        yield
    finally:
        for lg, level in zip(loggers, before, strict=True):
            lg.setLevel(level)


def _opened_client(dd: Any, engine: Engine) -> Iterator[Any]:
    if engine.scheduler is None:
        with (
            dd.LocalCluster(
                n_workers=engine.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # its HTTP server on a free port, never 8787
                # CRITICAL, not ERROR: a worker's last heartbeat can race the cluster's
                # shutdown and log a CommClosedError traceback after a good run
                # (dask/distributed#7105, open); a failing block reaches the client as its
                # exception, a dead worker as KilledWorker, so nothing of use is hidden
                silence_logs=logging.CRITICAL,
            ) as cluster,
            dd.Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = _connect(dd, engine.scheduler, engine.connect_timeout_s)
    except InputError:
        raise
    except Exception as exc:  # OSError, ValueError, garbage from a non-Dask server
        raise InputError(
            f"dask scheduler {engine.scheduler!r} did not answer within "
            f"{engine.connect_timeout_s:g} s ({type(exc).__name__}: {exc}): check the address "
            "(tcp://HOST:8786) and that `dask scheduler` runs there, or use --workers N for "
            "a local cluster"
        ) from None
    with client:
        yield client


#: Seconds past the connect timeout a scheduler's handshake may take before it is given up.
_HANDSHAKE_GRACE_S = 2.0


def _connect(dd: Any, address: str, timeout_s: float) -> Any:
    """``distributed.Client(address)``, given up after ``timeout_s`` plus a grace.

    Written by hand because distributed's own ``timeout`` bounds the connection, not a
    server that accepts it and never answers the handshake (an HTTP server, the
    dashboard's port 8787 given for the scheduler's 8786): the client waited without
    limit. The attempt runs on a daemon thread, so a connection left hanging there never
    holds the process.

    Raises
    ------
    InputError
        If no client is made in time.
    Exception
        What ``distributed.Client`` raised.
    """
    box: dict[str, Any] = {}

    def make() -> None:
        try:
            box["client"] = dd.Client(address, timeout=timeout_s)
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=make, name="trailblazer-dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + _HANDSHAKE_GRACE_S)
    if thread.is_alive():
        raise InputError(
            f"dask scheduler {address!r} took the connection but did not answer as a Dask "
            f"scheduler within {timeout_s + _HANDSHAKE_GRACE_S:g} s: check the address "
            "(a scheduler listens on tcp://HOST:8786; 8787 is its dashboard), or use "
            "--workers N for a local cluster"
        )
    if "error" in box:
        raise box["error"]
    return box["client"]


def _on_dask(
    func: Callable[[Window], T],
    windows: Sequence[Window],
    engine: Engine,
    progress: Progress | None,
) -> Iterator[tuple[Window, T]]:
    """Run the blocks on Dask, at most ``max_in_flight`` submitted and not yet yielded."""
    with _client(engine) as client:
        _check_cluster_runs(client, func, engine)
        threads = max(1, sum(client.nthreads().values()))
        limit = engine.max_in_flight or 2 * threads
        log.info("running %d blocks on %d Dask worker threads", len(windows), threads)
        todo = iter(enumerate(windows))
        where: dict[Any, Window] = {}
        run = uuid.uuid4().hex[:12]

        def submit() -> Any:
            i, window = next(todo)
            fut = client.submit(_call, func, window, key=f"block-{run}-{i}", pure=False)
            where[fut] = window
            return fut

        first = [submit() for _ in range(min(limit, len(windows)))]
        done = 0
        for fut in (queue := _distributed().as_completed(first)):
            window = where.pop(fut)
            result = _result(fut, window)
            fut.release()
            done += 1
            if progress is not None:
                progress(done, len(windows))
            if done + len(where) < len(windows):
                queue.add(submit())
            yield window, result


def _call(func: Callable[[Window], T], window: Window) -> T | TrailblazerError:
    """``func(window)`` on a worker, its TrailblazerError returned for the caller to raise.

    A TrailblazerError pickles with its class, message and attributes, so the caller raises
    the error as the block function raised it; its traceback and the exceptions it was
    raised from stay on the worker (they may be of classes the caller cannot unpickle).
    """
    try:
        return func(window)
    except TrailblazerError as exc:
        exc.__cause__ = exc.__context__ = None
        return exc.with_traceback(None)


def _accepts(func: Callable[[Window], Any]) -> bool:
    """True: a worker could unpickle ``func`` (it is this task's argument)."""
    return True


def _check_cluster_runs(client: Any, func: Callable[[Window], Any], engine: Engine) -> None:
    """Send ``func`` once to the cluster before any block, so that a cluster that cannot
    unpickle it (no Trailblazer, another version, a module only the caller has) fails the
    run in ``start_timeout_s`` with a message: otherwise Dask logs the error on the
    scheduler or worker and the blocks wait forever.

    Raises
    ------
    BlockEngineError
        If the probe does not come back in time, or fails.
    """
    probe = client.submit(_accepts, func, pure=False)
    try:
        probe.result(timeout=engine.start_timeout_s)
    except Exception as exc:
        raise BlockEngineError(
            f"the Dask cluster did not run a first task within {engine.start_timeout_s:g} s "
            f"({type(exc).__name__}: {exc}): its scheduler and workers need Trailblazer (the "
            "same version) and the same files at the same paths; see their logs"
        ) from None
    finally:
        probe.release()


def _result(fut: Any, window: Window) -> Any:
    """The block's result; a lost worker or cluster becomes :class:`BlockEngineError`."""
    dd = _distributed()
    try:
        result = fut.result()
    except dd.KilledWorker as exc:
        raise BlockEngineError(
            f"the Dask workers running the block at row {window.row_off}, col "
            f"{window.col_off} died ({exc}); Dask gave up after re-running it: look at the "
            "workers' logs (out of memory?) and run again"
        ) from None
    except (dd.CancelledError, OSError) as exc:
        raise BlockEngineError(
            f"lost the Dask cluster while running the block at row {window.row_off}, col "
            f"{window.col_off} ({type(exc).__name__}: {exc}); check the scheduler and run again"
        ) from None
    if isinstance(result, TrailblazerError):
        raise result
    return result
