"""Cut the small real demo site shipped in ``src/trailblazer/data/demo/``.

The site is a 7 × 5.5 km piece of North Bayreuth (Germany): SRTM 3" elevation and
the OpenStreetMap extract of ``../shared/data`` (see that folder's README for the
sources). Run from the repository root::

    .venv/bin/python tools/make_demo_data.py ../shared/data

It writes ``bayreuth_dem.tif`` (int16 metres, EPSG:4326, the SRTM window) and
``bayreuth.osm.gz`` (every way with a node in the box, every multipolygon relation with
such a way (land cover, water), and all nodes/ways they reference).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import osmium
import rasterio
from rasterio.crs import CRS
from rasterio.merge import merge

BBOX = (11.50, 49.98, 11.60, 50.03)  # lon/lat
MARGIN = 0.01  # degrees of DEM beyond the box, so reprojection has data at the edges
OUT = Path(__file__).resolve().parents[1] / "src" / "trailblazer" / "data" / "demo"


def _on_pixel_edges(
    bounds: tuple[float, float, float, float], transform: rasterio.Affine
) -> tuple[float, float, float, float]:
    """``bounds`` widened to the source's pixel edges.

    SRTM samples lie on whole arc-seconds, so the pixel edges are half a sample off the
    whole degrees; bounds off those edges made ``merge`` resample by nearest neighbour and
    move every height by half a sample (46 m north, 30 m west here).
    """
    rx, ry = transform.a, -transform.e
    x0, y0 = transform.c, transform.f
    left = x0 + np.floor(round((bounds[0] - x0) / rx, 6)) * rx
    right = x0 + np.ceil(round((bounds[2] - x0) / rx, 6)) * rx
    top = y0 - np.floor(round((y0 - bounds[3]) / ry, 6)) * ry
    bottom = y0 - np.ceil(round((y0 - bounds[1]) / ry, 6)) * ry
    return float(left), float(bottom), float(right), float(top)


def cut_dem(shared: Path) -> None:
    names = ("N49E011", "N50E011")
    sources = [rasterio.open(f"/vsizip/{shared}/dem/srtm3/{n}.hgt.zip/{n}.hgt") for n in names]
    bounds = _on_pixel_edges(
        (BBOX[0] - MARGIN, BBOX[1] - MARGIN, BBOX[2] + MARGIN, BBOX[3] + MARGIN),
        sources[0].transform,
    )
    data, transform = merge(sources, bounds=bounds)
    data = data[0]
    profile = sources[0].profile | {
        "driver": "GTiff",
        "height": data.shape[0],
        "width": data.shape[1],
        "transform": transform,
        "compress": "deflate",
        "predictor": 2,
        # WGS 84 + EGM96 height: the SRTM datum travels with the file.
        "crs": CRS.from_user_input("EPSG:4326+5773"),
    }
    for s in sources:
        s.close()
    with rasterio.open(OUT / "bayreuth_dem.tif", "w", **profile) as dst:
        dst.write(data, 1)
        dst.update_tags(1, UNITS="metre")
        dst.units = ("metre",)
        dst.update_tags(
            SOURCE="SRTM 3 arc-second N49E011 + N50E011 (public domain), via "
            "graphhopper/graphhopper core/files",
            VERTICAL_DATUM="EGM96",
        )
    print("DEM", data.shape, int(np.min(data)), int(np.max(data)))


def cut_osm(shared: Path) -> None:
    src = str(shared / "osm" / "north-bayreuth.osm.gz")
    keep_ways: set[int] = set()
    for o in osmium.FileProcessor(src, osmium.osm.NODE | osmium.osm.WAY).with_locations():
        if o.is_way() and any(
            n.location.valid() and BBOX[0] <= n.lon <= BBOX[2] and BBOX[1] <= n.lat <= BBOX[3]
            for n in o.nodes
        ):
            keep_ways.add(o.id)
    out = OUT / "bayreuth.osm.gz"
    out.unlink(missing_ok=True)
    with osmium.BackReferenceWriter(str(out), src, remove_tags=False) as writer:
        for o in osmium.FileProcessor(src, osmium.osm.WAY | osmium.osm.RELATION):
            if o.is_way() and o.id in keep_ways:
                writer.add(o)
            elif (
                o.is_relation()
                and o.tags.get("type") == "multipolygon"
                and any(m.type == "w" and m.ref in keep_ways for m in o.members)
            ):
                writer.add(o)
    print("OSM", len(keep_ways), "ways", out.stat().st_size, "bytes")


if __name__ == "__main__":
    shared = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data")
    OUT.mkdir(parents=True, exist_ok=True)
    cut_dem(shared)
    cut_osm(shared)
