"""Raster scans: the desired positions of two axes on one sample clock, and where each sample belongs in the image.

A frame is ``lines`` image lines followed by ``flyback_lines`` lines in which the slow axis returns
to the first line; it repeats, so the frame is the common period of both axes. Line j occupies
samples ``[j P, (j + 1) P)`` of the frame, P = fs / line rate (a whole, even number):

- **fast axis (x)**: a triangle from the left edge of the scan to the right one and back, once per
  line: the first half of the line is the *trace* (x rising), the second the *retrace*. Shapes:
  ``'triangle'`` (linear ramps, constant speed: every pixel gets the same number of samples) or
  ``'smoothed'``, the paper's triangle filtered to its first odd harmonics
  (:class:`~piezo_feedforward.trajectories.FilteredTriangle`, Sec. 3.1), shifted by a quarter of a
  line so that it starts at the left edge.
- **slow axis (y)**: ``'staircase'``, one level per line, held while the line is scanned, moving to
  the next level around the turn at the left edge; or ``'ramp'``, a constant speed of one line
  spacing per line. The flyback is a smooth curve back to the first line.

Why the staircase's steps are smoothed: a step has an unbounded slope. The optimal inverse
(eqs. 6-8) of a tube whose gain rolls off above its resonance (213 Hz) asks for an input growing
with frequency, so a sharp step becomes a spike that the amplifier's voltage and current limits
clip, and even the DC-gain input rings the lightly damped mode for ~100 ms, many lines. A raised
cosine over ``step_fraction`` of a line has a finite slope (pi/2 x line spacing / step time) and a
spectrum that falls as 1/f^3 above 1 / (step time).

Pixels: the scan's rectangle (``scan_size_um`` centred on ``offset_um``) is cut into
``pixels_per_line`` x ``lines`` pixels; pixel (j, i) is centred at
``(x_left + (i + 1/2) dx, y_bottom + (j + 1/2) dy)``. A sample belongs to the line its time says,
to the pixel its *desired* x lies in, and to the trace or the retrace by its half of the line: the
image an open-loop microscope forms (:meth:`RasterScan.index`). Every function of the sample index
is stateless, as the other trajectories: any block is reproducible, and negative indices are the
previous frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from piezo_feedforward.trajectories import (
    DEFAULT_SAMPLE_RATE_HZ,
    FilteredTriangle,
    Trajectory,
    _check_finite,
    _check_rate,
    _integer_period,
    _raised,
)

__all__ = ["FAST_SHAPES", "RASTER_KINDS", "SLOW_SHAPES", "RasterAxis", "RasterFastAxis", "RasterIndex", "RasterScan",
           "RasterSlowAxis", "raster_axis"]

FAST_SHAPES = ("triangle", "smoothed")
SLOW_SHAPES = ("staircase", "ramp")
#: The generator's trajectory kinds: one axis each of the same :class:`RasterScan`.
RASTER_KINDS = ("raster_fast", "raster_slow")


def _positive_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _axis_pair(name: str, value) -> tuple[float, float]:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (2,))
    return _check_finite(f"{name}[0]", arr[0]), _check_finite(f"{name}[1]", arr[1])


@dataclasses.dataclass(frozen=True)
class RasterIndex:
    """Where samples belong in the image (arrays of one length).

    Attributes
    ----------
    line : ndarray of int64
        Image line 0 .. lines-1, or -1 in the flyback.
    pixel : ndarray of int64
        Pixel 0 .. pixels_per_line-1 that the sample's desired x lies in.
    retrace : ndarray of bool
        True in the second half of a line (x falling), False in the trace.

    """

    line: np.ndarray
    pixel: np.ndarray
    retrace: np.ndarray


class RasterFastAxis(Trajectory):
    """The fast axis of :class:`RasterScan`: one triangle (trace, retrace) per line, left edge at each line's start.

    Period: one line (``period_samples = line_samples``). Build it through :class:`RasterScan`.
    """

    def __init__(self, line_samples: int, scan_size_um: float, offset_um: float, shape: str, harmonics: int,
                 sample_rate_hz: float):
        self.sample_rate_hz = sample_rate_hz
        self.period_samples = line_samples
        self.shape = shape
        self.left_um = offset_um - scan_size_um / 2
        self.scan_size_um = scan_size_um
        self._smoothed = None
        if shape == "smoothed":
            self._smoothed = FilteredTriangle(sample_rate_hz / line_samples, scan_size_um / 2, offset_um, harmonics,
                                              sample_rate_hz)
            self.max_frequency_hz = self._smoothed.max_frequency_hz
        else:
            # A sharp triangle has every odd harmonic; its spectrum falls as 1/k^2.
            self.max_frequency_hz = sample_rate_hz / 2

    def _at(self, idx):
        if self._smoothed is not None:
            # FilteredTriangle starts at its offset, rising: a quarter of a period later it is at
            # its maximum, a quarter earlier at its minimum, where a line starts.
            if not len(idx):
                return np.zeros(0)
            return self._smoothed.samples(int(idx[0]) - self.period_samples // 4, len(idx))
        phase = np.mod(idx, self.period_samples) / self.period_samples
        return self.left_um + self.scan_size_um * (1.0 - np.abs(1.0 - 2.0 * phase))


class RasterSlowAxis(Trajectory):
    """The slow axis of :class:`RasterScan`: a staircase or a ramp over the lines, then the flyback.

    Period: one frame. Build it through :class:`RasterScan`. In line units u = n / P of the frame:

    - staircase: level j on line j; the step into line j is a raised cosine over
      u in [j - s/2, j + s/2] (s = ``step_fraction``), centred on the turn at the left edge;
    - ramp: y = y_bottom + dy u (line j's centre, u = j + 1/2, at its pixel row's centre);
    - flyback (u from ``lines`` to the frame's end): a raised cosine from the last line's level to
      the first (staircase), or the cubic Hermite curve that joins the ramp's end to its start
      with the ramp's slope at both ends (no kink; it overshoots the scan's edges by about
      dy F^2 / (12 lines), 0.04 dy for 128 lines and F = 8 flyback lines).

    """

    def __init__(self, scan: RasterScan):
        self.sample_rate_hz = scan.sample_rate_hz
        self.period_samples = scan.frame_samples
        self.shape = scan.slow_shape
        self._scan = scan
        if self.shape == "staircase":
            self.max_frequency_hz = scan.line_rate_hz / scan.step_fraction
        else:
            self.max_frequency_hz = scan.line_rate_hz / scan.flyback_lines

    def _at(self, idx):
        s = self._scan
        u = np.mod(idx, s.frame_samples) / s.line_samples
        dy = s.pixel_size_um[1]
        bottom = s.offset_um[1] - s.scan_size_um[1] / 2
        t = np.clip((u - s.lines) / s.flyback_lines, 0.0, 1.0)
        if self.shape == "ramp":
            top = bottom + dy * s.lines
            slope = dy * s.flyback_lines   # the ramp's slope, per unit of t
            h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
            h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
            fly = h00 * top + h10 * slope + h01 * bottom + h11 * slope
            return np.where(u < s.lines, bottom + dy * u, fly)
        k = np.floor(u)
        frac = u - k
        half = s.step_fraction / 2
        level = (k - np.where(k >= 1, 1.0 - _raised((frac + half) / s.step_fraction), 0.0)
                 + np.where(k <= s.lines - 2, _raised((frac - 1.0 + half) / s.step_fraction), 0.0))
        first, last = bottom + dy / 2, bottom + dy * (s.lines - 0.5)
        fly = last + (first - last) * _raised(t)
        return np.where(u < s.lines, first + dy * level, fly)


class RasterScan:
    """Two axes of a raster scan on one sample clock (see the module notes).

    Parameters
    ----------
    lines : int
        Image lines, >= 2.
    pixels_per_line : int
        Pixels per line, >= 2. Every pixel must get at least one sample of the trace: the fast
        axis may not move more than one pixel per sample (checked).
    line_rate_hz : float
        Lines per second [Hz] (one trace and one retrace each); fs / line rate must be a whole,
        even number of samples (a multiple of 4 for ``'smoothed'``).
    scan_size_um : float or (float, float)
        Scan size (x, y) [um], > 0.
    offset_um : float or (float, float)
        Centre of the scan (x, y) [um].
    fast_shape : {'triangle', 'smoothed'}
        Linear ramps, or the paper's triangle filtered to ``harmonics`` odd harmonics (no corners:
        what Table 3 tracks; a sharp triangle's corners ring the 213 Hz mode under DC-gain input).
    slow_shape : {'staircase', 'ramp'}
        One level per line, or a constant speed.
    step_fraction : float
        Duration of a staircase step, in lines, in (0, 1).
    flyback_lines : int
        Lines of the slow axis' return to the first line, >= 1.
    harmonics : int
        Odd harmonics of the smoothed triangle (paper: 3).
    sample_rate_hz : float
        The clock both axes share [Hz].

    """

    def __init__(self, lines: int = 128, pixels_per_line: int = 128, line_rate_hz: float = 10.0,
                 scan_size_um=4.0, offset_um=0.0, fast_shape: str = "triangle", slow_shape: str = "staircase",
                 step_fraction: float = 0.05, flyback_lines: int = 8, harmonics: int = 3,
                 sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        self.sample_rate_hz = fs = _check_rate(sample_rate_hz)
        self.lines = _positive_int("lines", lines, 2)
        self.pixels_per_line = _positive_int("pixels_per_line", pixels_per_line, 2)
        self.flyback_lines = _positive_int("flyback_lines", flyback_lines, 1)
        self.line_rate_hz = _check_finite("line_rate_hz", line_rate_hz)
        if not 0 < self.line_rate_hz < fs / 2:
            raise ValueError(f"line_rate_hz must be in (0, {fs / 2}), got {line_rate_hz!r}")
        # A line must be one whole cycle (a whole-sample repeat of k > 1 lines would put the lines'
        # turns between samples, each line on its own sample grid).
        period, cycles = _integer_period(self.line_rate_hz, fs)
        multiple = 4 if fast_shape == "smoothed" else 2
        if period is None or cycles != 1 or period % multiple:
            raise ValueError(f"line_rate_hz {self.line_rate_hz} Hz gives {fs / self.line_rate_hz:g} samples per line "
                             f"at {fs} Hz: it must be a whole multiple of {multiple}")
        self.line_samples = period
        self.frame_samples = period * (self.lines + self.flyback_lines)
        self.scan_size_um = _axis_pair("scan_size_um", scan_size_um)
        if min(self.scan_size_um) <= 0:
            raise ValueError(f"scan_size_um must be > 0, got {scan_size_um!r}")
        self.offset_um = _axis_pair("offset_um", offset_um)
        if fast_shape not in FAST_SHAPES:
            raise ValueError(f"fast_shape must be one of {FAST_SHAPES}, got {fast_shape!r}")
        if slow_shape not in SLOW_SHAPES:
            raise ValueError(f"slow_shape must be one of {SLOW_SHAPES}, got {slow_shape!r}")
        self.fast_shape, self.slow_shape = fast_shape, slow_shape
        self.step_fraction = _check_finite("step_fraction", step_fraction)
        if not 0 < self.step_fraction < 1:
            raise ValueError(f"step_fraction must be in (0, 1), got {step_fraction!r}")
        self.pixel_size_um = (self.scan_size_um[0] / self.pixels_per_line, self.scan_size_um[1] / self.lines)
        self.fast = RasterFastAxis(period, self.scan_size_um[0], self.offset_um[0], fast_shape,
                                   _positive_int("harmonics", harmonics, 1), fs)
        self.slow = RasterSlowAxis(self)
        fastest = float(np.max(np.abs(np.diff(self.fast.samples(0, period + 1)))))
        if fastest > self.pixel_size_um[0] * (1 + 1e-9):
            raise ValueError(f"the fast axis moves {fastest * 1e3:.4g} nm per sample at its fastest, more than a pixel "
                             f"({self.pixel_size_um[0] * 1e3:.4g} nm): pixels would get no sample; lower "
                             f"pixels_per_line or line_rate_hz")

    @property
    def x_centres_um(self) -> np.ndarray:
        """Pixel centres along x [um]."""
        left = self.offset_um[0] - self.scan_size_um[0] / 2
        return left + (np.arange(self.pixels_per_line) + 0.5) * self.pixel_size_um[0]

    @property
    def y_centres_um(self) -> np.ndarray:
        """Line (pixel row) centres along y [um]."""
        bottom = self.offset_um[1] - self.scan_size_um[1] / 2
        return bottom + (np.arange(self.lines) + 0.5) * self.pixel_size_um[1]

    @property
    def image_samples(self) -> int:
        """Samples of the frame before the flyback."""
        return self.lines * self.line_samples

    def samples(self, first_sample: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Desired (x, y) [um] at sample indices ``first_sample .. first_sample + n - 1``."""
        return self.fast.samples(first_sample, n), self.slow.samples(first_sample, n)

    def index(self, first_sample: int, n: int) -> RasterIndex:
        """Line, pixel and trace / retrace of the samples (flyback samples have line -1)."""
        x = self.fast.samples(first_sample, n)
        idx = np.arange(int(n), dtype=np.int64) + np.int64(first_sample)
        in_frame = np.mod(idx, self.frame_samples)
        line = in_frame // self.line_samples
        line = np.where(line < self.lines, line, -1)
        retrace = np.mod(in_frame, self.line_samples) >= self.line_samples // 2
        left = self.offset_um[0] - self.scan_size_um[0] / 2
        pixel = np.clip(np.floor((x - left) / self.pixel_size_um[0]), 0, self.pixels_per_line - 1).astype(np.int64)
        return RasterIndex(line=line.astype(np.int64), pixel=pixel, retrace=retrace)


class RasterAxis(Trajectory):
    """One axis of a :class:`RasterScan` as a trajectory of its own, periodic over the whole frame.

    What the ``trajectory_generator`` plays for ``trajectory: raster_fast`` (x) or ``raster_slow``
    (y): two generators given the same raster and the same ``start_sample`` put out the scan's two
    axes at every sample index. Both announce the frame as their period (the fast axis repeats
    every line too, a divisor of the frame), so the period grid of both axes is the frame's:
    ``cycles_per_period`` is the frame's lines (image and flyback) for the fast axis, 1 for the slow.

    Parameters
    ----------
    scan : RasterScan
        The raster.
    kind : {'raster_fast', 'raster_slow'}
        Which axis.

    """

    def __init__(self, scan: RasterScan, kind: str):
        if kind not in RASTER_KINDS:
            raise ValueError(f"kind must be one of {RASTER_KINDS}, got {kind!r}")
        self.scan, self.kind = scan, kind
        fast = kind == "raster_fast"
        self._axis = scan.fast if fast else scan.slow
        axis = 0 if fast else 1
        self.sample_rate_hz = scan.sample_rate_hz
        self.period_samples = scan.frame_samples
        self.cycles_per_period = scan.lines + scan.flyback_lines if fast else 1
        self.max_frequency_hz = self._axis.max_frequency_hz
        self.amplitude_um = scan.scan_size_um[axis] / 2
        self.offset_um = scan.offset_um[axis]

    def _at(self, idx):
        return self._axis._at(idx)


def raster_axis(kind: str, scan_size_um: float, offset_um: float, **raster) -> RasterAxis:
    """One axis of a raster from that axis's own scan size and offset (what one generator knows).

    Parameters
    ----------
    kind : {'raster_fast', 'raster_slow'}
        The fast (x) or the slow (y) axis.
    scan_size_um, offset_um : float
        This axis's scan size and centre [um].
    **raster
        The other :class:`RasterScan` arguments, the same on both axes.

    Notes
    -----
    Every check of :class:`RasterScan` depends on the raster's shared arguments only (the fast
    axis' speed per pixel is independent of its scan size), so both axes refuse the same rasters;
    and each axis of ``RasterScan(scan_size_um=(sx, sy), offset_um=(ox, oy))`` uses only its own
    size and offset, so the axes built here equal that scan's sample for sample.

    """
    scan = RasterScan(scan_size_um=(scan_size_um, scan_size_um), offset_um=(offset_um, offset_um), **raster)
    return RasterAxis(scan, kind)
