"""Images of a raster scan (pure): open loop, measured-position reconstruction, and the truth on the same grid.

Every image has the raster's pixel grid (``piezo_feedforward.raster.RasterScan``): row j is line j
(y increasing with j), column i pixel i (x increasing), pixel centres ``scan.x_centres_um`` and
``scan.y_centres_um``. Flyback samples (line -1) never enter an image; the trace and the retrace
make separate images.

- :func:`open_loop_image`: what an open-loop microscope shows. Each sample's height goes to the
  pixel the *trajectory* said the tip was at (its line by time, its pixel by the desired x) and the
  samples of a pixel are averaged. The raster guarantees every pixel at least one sample.
- :func:`measured_image`: the sensor-based reconstruction of Ziegler et al. (Nanotechnology 24,
  335703, 2013): each sample placed where the position *sensors* saw it, the scattered data gridded
  onto the pixel grid. Two steps: (1) the samples are binned by their measured position into the
  pixel grid plus a ring of one pixel around it (samples beyond the ring go into it), and each
  occupied bin gives one point, its samples' mean measured position (x, y) and mean height: this
  averages the sensor noise of the samples a bin holds (tens at 10 Hz) without moving them to the
  bin's centre; (2) those points are interpolated linearly onto the pixel centres
  (``scipy.interpolate.LinearNDInterpolator``, what ``griddata(method='linear')`` runs: Delaunay
  triangles, here in pixel units). A pixel centre outside the
  points' convex hull (a corner the tip never reached) is NaN; NaN pixels are left out of every
  metric and written masked to ``.gwy`` files.
- :func:`truth_image`: the true sample on the same grid, as this raster renders it: the sample's
  height at the *desired* positions, binned like the open-loop image. It is the image of a perfect
  positioner with a noise-free, infinitely fast z loop, so a perfect scan equals it pixel for pixel.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.interpolate
import scipy.spatial

__all__ = ["DIRECTIONS", "Image", "measured_image", "open_loop_image", "truth_image"]

DIRECTIONS = ("trace", "retrace")


@dataclasses.dataclass
class Image:
    """One image of a raster scan.

    Attributes
    ----------
    height_um : ndarray, shape (lines, pixels_per_line)
        Height [um]; NaN where the image has no data.
    x_centres_um, y_centres_um : ndarray
        Pixel centres [um].
    direction : {'trace', 'retrace'}
    kind : {'open_loop', 'measured', 'truth'}
    samples_per_pixel : ndarray of int, shape like ``height_um``
        Samples averaged into each pixel (open loop, truth) or into each bin (measured).

    """

    height_um: np.ndarray
    x_centres_um: np.ndarray
    y_centres_um: np.ndarray
    direction: str
    kind: str
    samples_per_pixel: np.ndarray

    @property
    def pixel_um(self) -> tuple[float, float]:
        """Pixel size (dx, dy) [um]."""
        return (float(self.x_centres_um[1] - self.x_centres_um[0]), float(self.y_centres_um[1] - self.y_centres_um[0]))

    @property
    def size_um(self) -> tuple[float, float]:
        """Physical size (x, y) of the image [um]: pixels x pixel size."""
        dx, dy = self.pixel_um
        return (dx * len(self.x_centres_um), dy * len(self.y_centres_um))

    @property
    def corner_um(self) -> tuple[float, float]:
        """Lower corner (x, y) of the first pixel [um]."""
        dx, dy = self.pixel_um
        return (float(self.x_centres_um[0] - dx / 2), float(self.y_centres_um[0] - dy / 2))


def _selected(index, direction: str) -> np.ndarray:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    return (index.line >= 0) & (index.retrace == (direction == "retrace"))


def _check_lengths(index, *arrays) -> None:
    n = len(index.line)
    for a in arrays:
        if np.shape(a) != (n,):
            raise ValueError(f"every stream must hold {n} samples like the index, got shape {np.shape(a)}")


def open_loop_image(scan, index, height_um, direction: str, kind: str = "open_loop") -> Image:
    """Mean height per pixel, the pixel given by the trajectory (see the module notes).

    Parameters
    ----------
    scan : piezo_feedforward.raster.RasterScan
        The raster (its pixel grid).
    index : piezo_feedforward.raster.RasterIndex
        Where each sample belongs (``scan.index`` of the same samples).
    height_um : array_like
        The topography of each sample [um].
    direction : {'trace', 'retrace'}
        Which half of the lines.
    kind : str
        The image's ``kind``.

    """
    h = np.asarray(height_um, dtype=float)
    _check_lengths(index, h)
    sel = _selected(index, direction)
    shape = (scan.lines, scan.pixels_per_line)
    flat = index.line[sel] * scan.pixels_per_line + index.pixel[sel]
    counts = np.bincount(flat, minlength=shape[0] * shape[1])
    sums = np.bincount(flat, weights=h[sel], minlength=shape[0] * shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        image = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return Image(image.reshape(shape), scan.x_centres_um, scan.y_centres_um, direction, kind, counts.reshape(shape))


def truth_image(scan, index, x_desired_um, y_desired_um, sample, direction: str) -> Image:
    """The sample's height at the desired positions, binned like the open-loop image."""
    _check_lengths(index, np.asarray(x_desired_um), np.asarray(y_desired_um))
    return open_loop_image(scan, index, sample.height_um(x_desired_um, y_desired_um), direction, kind="truth")


def measured_image(scan, index, x_measured_um, y_measured_um, height_um, direction: str) -> Image:
    """Samples placed at their measured positions, binned, then gridded linearly (see the module notes)."""
    x, y, h = (np.asarray(a, dtype=float) for a in (x_measured_um, y_measured_um, height_um))
    _check_lengths(index, x, y, h)
    sel = _selected(index, direction) & np.isfinite(x) & np.isfinite(y) & np.isfinite(h)
    nx, ny = scan.pixels_per_line, scan.lines
    dx, dy = scan.pixel_size_um
    # Positions in pixel units: pixel centres at 0, 1, ... (Delaunay triangles do not mind
    # rectangular pixels then).
    u = (x[sel] - scan.x_centres_um[0]) / dx
    v = (y[sel] - scan.y_centres_um[0]) / dy
    bu = np.clip(np.floor(u + 0.5), -1, nx).astype(np.int64) + 1   # bins 0 .. nx + 1 (the ring)
    bv = np.clip(np.floor(v + 0.5), -1, ny).astype(np.int64) + 1
    flat = bv * (nx + 2) + bu
    size = (nx + 2) * (ny + 2)
    counts = np.bincount(flat, minlength=size)
    occupied = counts > 0
    n = counts[occupied]
    mean_u = np.bincount(flat, weights=u, minlength=size)[occupied] / n
    mean_v = np.bincount(flat, weights=v, minlength=size)[occupied] / n
    mean_h = np.bincount(flat, weights=h[sel], minlength=size)[occupied] / n
    grid_u, grid_v = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    # Pull the pixel centres by 1e-9 of their distance towards the image's centre before the look-up:
    # when the points form a regular grid (a perfect scan), centres fall exactly on triangle edges,
    # where scipy's simplex search falls back to brute force (100x slower), and centres on the hull's
    # edge would be outside by rounding. The values move by at most 1e-7 pixel's worth of slope.
    pull = 1e-9
    grid_u += pull * ((nx - 1) / 2 - grid_u)
    grid_v += pull * ((ny - 1) / 2 - grid_v)
    try:
        linear = scipy.interpolate.LinearNDInterpolator(np.column_stack([mean_u, mean_v]), mean_h)
        image = linear(grid_u, grid_v)
    except (scipy.spatial.QhullError, ValueError):
        image = np.full((ny, nx), np.nan)   # fewer than 3 points, or all on one line: nothing to grid
    per_pixel = counts.reshape(ny + 2, nx + 2)[1:-1, 1:-1]
    return Image(image, scan.x_centres_um, scan.y_centres_um, direction, "measured", per_pixel)
