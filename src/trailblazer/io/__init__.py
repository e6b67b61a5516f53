"""File formats: readers and writers of LAS/LAZ, DEMs, imagery, OSM, GPX, GeoTIFF, GeoJSON
and waypoints; arrays and grid-tagged rasters in and out, nothing else."""
