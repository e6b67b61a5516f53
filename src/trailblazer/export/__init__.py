"""Exports a robot's tools read: route GeoJSON/GPKG/CSV/KML/GPX, COG costmaps, Nav2/ROS maps,
pictures and the HTML map (:func:`~trailblazer.export.bundle.export_all` writes them all)."""
