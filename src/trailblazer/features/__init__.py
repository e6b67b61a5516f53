"""Feature grids: per-cell layers from points, DEMs, imagery and OSM (arrays in, arrays out)."""
