"""Trailblazer: off-road costmaps and long-range routes from open overhead data.

Import the parts you need (``trailblazer.grid``, ``trailblazer.raster``,
``trailblazer.io``, ``trailblazer.features``, ``trailblazer.planning``, ...);
importing the package itself loads nothing heavy.
"""

__version__ = "0.1.0"
