"""Measured blocks: the AI samples read back for each written input block, one measured block per input block.

Pure (numpy only). :class:`MeasuredStream` is one axis' record of what was written from which input
block, matched with the AI samples as they are read. :class:`HeightInput` is the height channel's:
volts to micrometres, with its bad readings held or limited and counted, and a stream of its own
with one block per block written (the height is read at every tick that carries an index, held
stretches of an axis included).
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
from piezo_waveform import hold_last_finite

__all__ = ["RAIL_FRACTION", "HeightInput", "MeasuredStream"]

#: A reading at or beyond this fraction of the range is at the converter's rail: the positive full scale of a
#: 16-bit converter is one code (2^-15 of the range) below the range, the negative full scale is the range.
RAIL_FRACTION = 1.0 - 2.0 ** -15


@dataclasses.dataclass
class _Run:
    first: int
    end: int
    origin_end: int
    closed: bool


class MeasuredStream:
    """One axis' written stretches and the AI samples read for them: one measured block per input block.

    A run is a contiguous written stretch from one input block (or one ramp block). It is emitted when
    every sample of it has been read and it is closed (its input block is written to its end, or
    something else follows it). Samples read for held stretches are dropped (counted by the engine).
    """

    def __init__(self):
        self.runs: collections.deque[_Run] = collections.deque()
        self.buf = np.zeros(0)
        self.buf_first = 0
        self.read_end: int | None = None

    def _close_last(self) -> None:
        if self.runs:
            self.runs[-1].closed = True

    def wrote(self, pieces: list[tuple[int, int, int]], first: int, n: int) -> None:
        """Block ``[first, first + n)`` was written with these present pieces (the rest held)."""
        pos = first
        for a, m, origin_end in pieces:
            if a > pos:
                self._close_last()  # a held stretch before this piece
            last = self.runs[-1] if self.runs else None
            if last is not None and not last.closed and last.end == a and last.origin_end == origin_end:
                last.end = a + m
            else:
                self._close_last()
                self.runs.append(_Run(a, a + m, origin_end, False))
            if self.runs[-1].end >= origin_end:
                self.runs[-1].closed = True
            pos = a + m
        if pos < first + n:
            self._close_last()

    def wrote_ramp(self, first: int, n: int) -> None:
        self.wrote_block(first, n)

    def wrote_block(self, first: int, n: int) -> None:
        """Block ``[first, first + n)`` was written whole and is measured as one block (a ramp block; the height)."""
        self._close_last()
        self.runs.append(_Run(first, first + n, first + n, True))

    def read(self, first: int, data: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """AI samples (already in um) for ``[first, first + len)``; returns the measured blocks now complete.

        Reads come in index order; after indices that were never written (input dropped to catch up) the
        next read starts further on, and the buffer starts again there.
        """
        if not len(self.buf) or int(first) != self.buf_first + len(self.buf):
            self.buf, self.buf_first = np.array(data, dtype=float), int(first)
        else:
            self.buf = np.concatenate([self.buf, data])
        self.read_end = self.buf_first + len(self.buf)
        out = []
        while self.runs and self.runs[0].closed and self.runs[0].end <= self.read_end:
            r = self.runs.popleft()
            if r.first >= self.buf_first:
                out.append((r.first, self.buf[r.first - self.buf_first:r.end - self.buf_first].copy()))
        keep_from = self.runs[0].first if self.runs else self.read_end
        keep_from = max(self.buf_first, min(keep_from, self.read_end))
        self.buf = self.buf[keep_from - self.buf_first:]
        self.buf_first = keep_from
        return out

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """The read part of every unfinished run, as (shorter) blocks; everything is forgotten."""
        out = []
        if self.read_end is not None:
            for r in self.runs:
                a, b = max(r.first, self.buf_first), min(r.end, self.read_end)
                if a < b:
                    out.append((a, self.buf[a - self.buf_first:b - self.buf_first].copy()))
        self.runs.clear()
        self.buf = np.zeros(0)
        self.read_end = None
        return out


class HeightInput:
    """The height channel: AI volts -> height [um] (gain * volts + offset), and its measured blocks.

    The height never reaches an actuator, but its readers build images from it, so a bad reading is
    treated as every other input's (README, "Bad input"): a non-finite sample is held at the last
    finite one, a reading at or beyond the range (``RAIL_FRACTION``: the converter at its rail, or a
    server sending nonsense) is limited to the range; both are counted for the engine to report.

    Parameters
    ----------
    gain_um_per_v, offset_um : float
        The scaling: height = gain * volts + offset.
    range_v : float
        The channel's range +-this [V].

    """

    def __init__(self, gain_um_per_v: float, offset_um: float, range_v: float):
        self.gain = float(gain_um_per_v)
        self.offset = float(offset_um)
        self.range_v = float(range_v)
        self.stream = MeasuredStream()
        self.last_finite_v = 0.0
        self.nonfinite = 0
        self.out_of_range = 0

    def convert(self, volts: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Volts of consecutive ticks -> (height [um], samples held as non-finite, samples at the rail)."""
        v, replaced, self.last_finite_v = hold_last_finite(volts, self.last_finite_v)
        railed = (v >= self.range_v * RAIL_FRACTION) | (v <= -self.range_v)
        over = int(np.count_nonzero(railed))
        if over:
            v = np.clip(v, -self.range_v, self.range_v)
        self.nonfinite += replaced
        self.out_of_range += over
        return v * self.gain + self.offset, replaced, over
