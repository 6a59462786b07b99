"""The raster image as it builds (pure): the height of each sample put in its pixel while the scan runs.

:class:`LiveRasterImage` is the image channel of the ``live_view`` node. It forms the image an
open-loop microscope shows (``piezo_experiments.raster.images.open_loop_image`` offline, the same
pixels): a sample belongs to the line its *time* says, to the trace or the retrace by its half of
the line, and to the pixel its *desired* x lies in; the samples of a pixel are averaged. The
geometry comes from what the graph announces:

- the fast axis' latched ``trajectory`` (``raster_fast``): the frame P_f = ``period_samples``, the
  lines and flyback lines per frame k = round(P_f f / fs), the line P = P_f / k samples, and the
  scan's x range, offset +- amplitude;
- the image's lines L (the rest of the k are the flyback) and its pixels per line, which
  the ``trajectory`` message does not carry: the view's ``image_lines`` and ``image_pixels_per_line``,
  the generator's ``raster_lines`` and ``raster_pixels_per_line``.

Sample n lies in frame floor(n / P_f), line j = (n mod P_f) // P (flyback for j >= L), retrace
where (n mod P_f) mod P >= P / 2, all on the absolute sample grid (the raster's own indexing,
stateless). Each line is restarted at its first sample of a new frame, so a pixel holds the mean
of the current frame's samples (the image of the previous frame where this one has not arrived).

A height block is placed once the raster's geometry is known and the desired stream has passed
its end (``desired_position`` comes first in a graph); blocks wait in a bounded list, and a
block whose desired x has gone (the history is bounded too) has its samples counted as
``unplaced``, never guessed.
"""

from __future__ import annotations

import base64
import collections
import math

import numpy as np

__all__ = ["DIRECTIONS", "MAX_PIXELS", "LiveRasterImage", "RasterGeometry", "raster_geometry"]

DIRECTIONS = ("trace", "retrace")
#: Pixels of an image at most (two directions of sums and counts: 32 MB; 1024 x 1024).
MAX_PIXELS = 1 << 20


class RasterGeometry:
    """Where sample n of a raster lies: its line, half and pixel (module notes).

    Parameters
    ----------
    lines, pixels_per_line : int
        The image's lines L and pixels per line.
    line_samples, frame_samples : int
        P and P_f [samples]; P_f / P - L >= 1 flyback lines.
    x_low_um, x_high_um : float
        The fast axis' scan range [um].

    """

    def __init__(self, lines: int, pixels_per_line: int, line_samples: int, frame_samples: int,
                 x_low_um: float, x_high_um: float):
        self.lines, self.pixels_per_line = int(lines), int(pixels_per_line)
        self.line_samples, self.frame_samples = int(line_samples), int(frame_samples)
        self.x_low_um, self.x_high_um = float(x_low_um), float(x_high_um)
        self.pixel_um = (self.x_high_um - self.x_low_um) / self.pixels_per_line

    def __eq__(self, other) -> bool:
        return isinstance(other, RasterGeometry) and vars(self) == vars(other)

    def locate(self, first_sample: int, desired_x_um: np.ndarray):
        """Frame, line (-1 in the flyback), retrace flag and pixel of samples first_sample ...; see module notes."""
        idx = np.arange(len(desired_x_um), dtype=np.int64) + np.int64(first_sample)
        frame = np.floor_divide(idx, self.frame_samples)
        in_frame = idx - frame * self.frame_samples
        line = in_frame // self.line_samples
        line = np.where(line < self.lines, line, -1)
        retrace = in_frame % self.line_samples >= self.line_samples // 2
        finite = np.isfinite(desired_x_um)
        # As RasterScan.index: the pixel the desired x lies in, the scan's edges clipped to its end pixels.
        pixel = np.floor((np.where(finite, desired_x_um, self.x_low_um) - self.x_low_um) / self.pixel_um)
        pixel = np.where(finite, np.clip(pixel, 0, self.pixels_per_line - 1), -1).astype(np.int64)
        return frame, line, retrace, pixel


def raster_geometry(kind: str, sample_rate: float, frequency_hz: float, period_samples: int,
                    amplitude_um: float, offset_um: float, lines: int, pixels_per_line: int) -> RasterGeometry:
    """The geometry of a ``raster_fast`` trajectory (the fields of ``TrajectoryInfo``); ValueError if none fits.

    Raises
    ------
    ValueError
        With the reason: not a fast raster axis, more than :data:`MAX_PIXELS`, no finite period,
        a line that is not a whole number of samples, or fewer lines per frame than ``lines`` + 1
        flyback line.

    """
    if kind != "raster_fast":
        raise ValueError(f"the trajectory is {kind!r}, not a raster's fast axis (raster_fast): no image")
    if int(lines) * int(pixels_per_line) > MAX_PIXELS:
        raise ValueError(f"an image of {lines} x {pixels_per_line} pixels is more than the view keeps ({MAX_PIXELS})")
    if not (math.isfinite(sample_rate) and math.isfinite(frequency_hz) and period_samples > 0 and frequency_hz > 0
            and sample_rate > 0):
        raise ValueError("the raster_fast trajectory announces no period: no image")
    cycles = round(period_samples * frequency_hz / sample_rate)
    if cycles < 2 or period_samples % cycles:
        raise ValueError(f"a frame of {period_samples} samples at {frequency_hz} lines/s does not hold whole lines")
    if cycles - int(lines) < 1:
        raise ValueError(f"the frame holds {cycles} lines, not image_lines {lines} + at least one flyback line: "
                         "set image_lines to the generator's raster_lines")
    if not (math.isfinite(amplitude_um) and amplitude_um > 0 and math.isfinite(offset_um)):
        raise ValueError(f"the raster's x range {offset_um} +- {amplitude_um} um is not a range")
    return RasterGeometry(lines, pixels_per_line, period_samples // cycles, period_samples,
                          offset_um - amplitude_um, offset_um + amplitude_um)


class LiveRasterImage:
    """Height blocks in, the trace and retrace images of the current frame out (module notes).

    Parameters
    ----------
    max_pending_blocks : int
        Height blocks kept while they wait for their desired x; beyond, the oldest is placed with
        what is known (the rest of its samples counted ``unplaced``).

    Attributes
    ----------
    placed, unplaced, flyback : int
        Height samples put in a pixel (some since replaced by a newer frame's); without a known
        desired x; of the flyback (no pixel).
    last_sample : int or None
        The last height sample taken in (placed or not).
    gap_samples : int
        Height samples skipped by the stream (a block starting beyond the previous one's end).
    changed : bool
        A pixel changed since :meth:`message` was last called.

    """

    def __init__(self, max_pending_blocks: int = 256):
        self.max_pending_blocks = int(max_pending_blocks)
        self.geometry: RasterGeometry | None = None
        self.pending: collections.deque = collections.deque()
        self.placed = self.unplaced = self.flyback = 0
        self.changed = False
        self.last_sample: int | None = None
        self.sample_rate_hz = 0.0
        self.gap_samples = 0
        self._next: int | None = None

    def set_geometry(self, geometry: RasterGeometry | None) -> None:
        """A new raster (or None: no image); the image restarts empty when the geometry changes."""
        if geometry == self.geometry:
            return
        self.geometry = geometry
        self.changed = True
        if geometry is None:
            return
        shape = (2, geometry.lines, geometry.pixels_per_line)
        self._sum = np.zeros(shape)
        self._count = np.zeros(shape, dtype=np.int64)
        self._frame = np.full((2, geometry.lines), np.iinfo(np.int64).min, dtype=np.int64)

    def add_height(self, first_sample: int, height_um, sample_rate_hz: float, desired_x, desired_end: int) -> int:
        """Queue one height block and place every block whose desired x has come; returns samples placed.

        ``desired_x(first, n)`` gives the desired x [um] of samples first .. first + n - 1, NaN where
        the history has none (the view's :class:`~piezo_bringup.live_view.SampleHistory` ``take``);
        ``desired_end`` is the end of the desired stream so far (its next sample).
        """
        self.sample_rate_hz = float(sample_rate_hz)
        first = int(first_sample)
        if self._next is not None and first > self._next:
            self.gap_samples += first - self._next
        self._next = first + len(height_um)
        self.pending.append((first, np.asarray(height_um, dtype=np.float64)))
        return self.place_ready(desired_x, desired_end)

    def place_ready(self, desired_x, desired_end: int) -> int:
        """Place the waiting blocks in order while the desired stream has passed their end; samples placed."""
        placed = 0
        while self.pending:
            first, height = self.pending[0]
            # Before the raster's geometry (the latched trajectory may come after the first blocks) or
            # before their desired x, blocks wait; past the bound the oldest goes on with what is known.
            waiting = self.geometry is None or first + len(height) > desired_end
            if waiting and len(self.pending) <= self.max_pending_blocks:
                break
            self.pending.popleft()
            placed += self._place(first, height, desired_x(first, len(height)))
        return placed

    def _place(self, first: int, height: np.ndarray, desired_x: np.ndarray) -> int:
        if self.geometry is None:
            self.unplaced += int(np.count_nonzero(np.isfinite(height)))
            return 0
        self.last_sample = first + len(height) - 1
        frame, line, retrace, pixel = self.geometry.locate(first, desired_x)
        ok = np.isfinite(height)
        self.flyback += int(np.count_nonzero(ok & (line < 0)))
        unknown = ok & (line >= 0) & (pixel < 0)
        self.unplaced += int(np.count_nonzero(unknown))
        use = ok & (line >= 0) & (pixel >= 0)
        if not use.any():
            return 0
        d, j, i, f, h = retrace[use].astype(np.int64), line[use], pixel[use], frame[use], height[use]
        # A line met in a newer frame than the one it holds starts again empty.
        for dj in np.unique(d * self.geometry.lines + j):
            di, jj = divmod(int(dj), self.geometry.lines)
            newest = int(f[(d == di) & (j == jj)].max())
            if newest > self._frame[di, jj]:
                self._frame[di, jj] = newest
                self._sum[di, jj] = 0.0
                self._count[di, jj] = 0
        # Samples of an older frame than the line now holds were placed and are replaced already (a run
        # of blocks that spans the frame's end): the image is as if they had come block by block.
        current = f == self._frame[d, j]
        np.add.at(self._sum, (d[current], j[current], i[current]), h[current])
        np.add.at(self._count, (d[current], j[current], i[current]), 1)
        self.placed += len(h)
        self.changed = True
        return len(h)

    def height_um(self, direction: str) -> np.ndarray:
        """The image [um], shape (lines, pixels_per_line), line 0 first; NaN where no sample fell."""
        if self.geometry is None:
            return np.empty((0, 0))
        k = DIRECTIONS.index(direction)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self._count[k] > 0, self._sum[k] / np.maximum(self._count[k], 1), np.nan)

    def message(self, direction: str) -> dict:
        """The image as a ``foxglove.RawImage`` (JSON, ``32FC1``) with the heights' range (see below).

        RawImage's ``32FC1`` is brightness from 0 (black) to 1 (white): pixel values are
        (h - h_min) / (h_max - h_min) over the image's own range, NaN where no sample fell, so the
        height of a pixel is ``height_min_um + value * (height_max_um - height_min_um)`` (float32).
        Row 0 of the data is the *last* line (y up, as a microscope shows it). Besides RawImage's
        fields: ``direction``, ``lines``, ``x_low_um``, ``x_high_um``, the counters and ``last_sample``.
        """
        self.changed = False
        g = self.geometry
        h = self.height_um(direction)
        finite = np.isfinite(h)
        lo = float(h[finite].min()) if finite.any() else 0.0
        hi = float(h[finite].max()) if finite.any() else 0.0
        span = hi - lo if hi > lo else 1.0
        values = np.where(finite, (h - lo) / span, np.nan)[::-1].astype("<f4")
        n = self.last_sample if self.last_sample is not None else 0
        t_ns = int(round(n / self.sample_rate_hz * 1e9)) if self.sample_rate_hz else 0
        return {"timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
                "frame_id": "raster", "width": g.pixels_per_line, "height": g.lines, "encoding": "32FC1",
                "step": 4 * g.pixels_per_line, "data": base64.b64encode(values.tobytes()).decode("ascii"),
                "direction": direction, "height_min_um": lo, "height_max_um": hi,
                "x_low_um": g.x_low_um, "x_high_um": g.x_high_um, "last_sample": int(n),
                "pixels_filled": int(np.count_nonzero(finite)), "placed_samples": self.placed,
                "unplaced_samples": self.unplaced}
