"""Raster scans of a sample, offline and pure: images, their metrics, Gwyddion files.

- :mod:`.images`: the open-loop image (pixels where the trajectory said the tip was), the
  measured-position reconstruction (Ziegler et al., 2013) and the true sample on the same grid;
- :mod:`.metrics`: pitch error, linearity error per axis, trace-retrace offset, rms height error,
  from the grating's edges found at half depth;
- :mod:`.gwy`: writing (and reading back) images as Gwyddion ``.gwy`` files;
- :mod:`.offline`: a two-axis raster through the graph's signal chain without ROS
  (``piezo_bringup.offline_chain``, one chain per axis), height read at the tip's true position.
"""
