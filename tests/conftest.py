"""Shared fixtures. ``shared_data`` is the one way tests reach ../shared/data.

``write_geotiff`` writes a test's own small or odd GeoTIFF; ``make_route`` builds a route
GeoJSON document; ``check_read_errors`` checks that a reader refuses a missing and a garbage
file, naming it. The fault suites share
``no_hang`` (a per-case hang guard) and the hypothesis profile ``"fault"``
(``settings(settings.get_profile("fault"), max_examples=n)``).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from hypothesis import HealthCheck, settings
from pyproj import Geod

from trailblazer.resources import find_shared_data

#: The fault suites' hypothesis settings: no deadline, reproducible, fixtures allowed.
settings.register_profile(
    "fault",
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real public data folder: skip without it, fail without it under CI."""
    p = find_shared_data()
    if p is None:
        msg = (
            "shared real data not found (set TRAILBLAZER_DATA or place shared/data beside "
            "the checkout)"
        )
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + " — CI must have it")
        pytest.skip(msg)
    return p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@contextlib.contextmanager
def _no_hang(seconds: int = 20) -> Iterator[None]:
    """Fail (TimeoutError) when the block runs longer than ``seconds``."""

    def alarm(signum: int, frame: Any) -> None:
        raise TimeoutError(f"case ran longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="session")
def no_hang() -> Callable[..., contextlib.AbstractContextManager[None]]:
    """The fault suites' hang guard: ``with no_hang(): ...`` fails a case running over 20 s."""
    return _no_hang


#: Dataset properties :func:`_write_geotiff` sets after writing (not options of ``open``).
_SET_AFTER = ("scales", "offsets", "colorinterp")


def _write_geotiff(path: Path, data: np.ndarray, **profile: Any) -> Path:
    """Write ``data`` (bands, rows, cols) as a GeoTIFF at ``path``.

    Size, band count and dtype come from ``data``; ``profile`` holds the rest (``crs``,
    ``transform``, ``nodata``, ``photometric``...) and ``scales``, ``offsets`` and
    ``colorinterp``, set once the data is written.
    """
    after = {k: profile.pop(k) for k in _SET_AFTER if k in profile}
    count, height, width = data.shape
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=width,
        height=height,
        count=count,
        dtype=data.dtype.name,
        **profile,
    ) as ds:
        ds.write(data)
        for key, value in after.items():
            setattr(ds, key, value)
    return path


@pytest.fixture(scope="session")
def write_geotiff() -> Callable[..., Path]:
    """:func:`_write_geotiff`: ``write_geotiff(path, data, crs=..., transform=...)``."""
    return _write_geotiff


_GEOD = Geod(ellps="WGS84")


def _feature(kind: str, geometry: str, coordinates: Any, **properties: Any) -> dict[str, Any]:
    return {
        "type": "Feature",
        "properties": {"kind": kind, **properties},
        "geometry": {"type": geometry, "coordinates": coordinates},
    }


def _make_route(waypoints: Sequence[tuple[float, float]], n: int = 12) -> dict[str, Any]:
    """A route FeatureCollection of straight legs between lon/lat waypoints.

    As Trailblazer writes one: the route line, each leg (``n`` points, its geodesic
    length, cost ``1000 + index``), then the waypoints.
    """
    legs = []
    for a, b in itertools.pairwise(waypoints):
        t = np.linspace(0.0, 1.0, n)
        legs.append([[a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s] for s in t])
    line = legs[0] + [p for leg in legs[1:] for p in leg[1:]]
    lengths = [float(_GEOD.line_length([p[0] for p in g], [p[1] for p in g])) for g in legs]
    feats = [_feature("route", "LineString", line, cost=4321.5, length_m=sum(lengths))]
    feats += [
        _feature("leg", "LineString", g, index=i, cost=1000.0 + i, length_m=length)
        for i, (g, length) in enumerate(zip(legs, lengths, strict=True))
    ]
    feats += [_feature("waypoint", "Point", list(w), index=i) for i, w in enumerate(waypoints)]
    return {"type": "FeatureCollection", "features": feats}


def _check_read_errors(
    read: Callable[[Path], object],
    folder: Path,
    suffix: str,
    garbage: str,
    missing: str | None = None,
) -> None:
    """``read`` refuses a missing file and one holding ``garbage``, each with an
    InputFileError naming the file (``missing``: a pattern the first message matches instead).
    """
    from trailblazer.errors import InputFileError

    absent = folder / f"missing{suffix}"
    with pytest.raises(InputFileError, match=missing or absent.name):
        read(absent)
    bad = folder / f"bad{suffix}"
    bad.write_text(garbage)
    with pytest.raises(InputFileError, match=bad.name):
        read(bad)


@pytest.fixture(scope="session")
def check_read_errors() -> Callable[..., None]:
    """:func:`_check_read_errors`: ``check_read_errors(read, tmp_path, ".tif", "not a tiff")``."""
    return _check_read_errors


@pytest.fixture(scope="session")
def make_route() -> Callable[..., dict[str, Any]]:
    """:func:`_make_route`: ``make_route(waypoints, n=12)``, a route GeoJSON document."""
    return _make_route


@pytest.fixture(scope="session")
def demo_built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo site, built once per test worker (``trailblazer demo``'s folder)."""
    from trailblazer.site.demo import run_demo

    out = tmp_path_factory.mktemp("demo_built") / "demo_out"
    run_demo(out)
    return out


@pytest.fixture
def demo_site(demo_built: Path, tmp_path: Path) -> Path:
    """A test's own copy of the built demo site (its state pointing at its own files)."""
    import shutil

    copy = tmp_path / "demo_out"
    shutil.copytree(demo_built, copy)
    state = copy / ".trailblazer" / "state.json"
    state.write_text(state.read_text().replace(str(demo_built), str(copy)))
    return copy


@pytest.fixture(scope="session")
def chromium() -> str:
    """Debian's chromium for the browser tests: skip without it, fail without it under CI."""
    import shutil

    exe = shutil.which("chromium") or (
        "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
    )
    if exe is None:
        msg = "chromium not installed (apt-get install -y chromium; make test installs it)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + " — CI must have it")
        pytest.skip(msg)
    return exe


@pytest.fixture(scope="session")
def chromium_flags() -> list[str]:
    """Flags for headless Debian chromium here: no sandbox (root), no GPU, no background
    network (the machine's closed network refuses it), no first-run or sync."""
    return [
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--no-first-run",
        "--disable-sync",
    ]
