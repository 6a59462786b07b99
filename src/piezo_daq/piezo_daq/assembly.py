"""Input queues per axis and the block assembly that aligns the axes by sample index (pure: numpy, threads).

:class:`AxisQueue` keeps one axis' accepted input as sorted, non-overlapping segments;
:class:`BlockAssembler` holds one queue per axis and the write position of the running stream, so
the I/O thread can take the block at an index from every axis at once (missing samples masked).
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

__all__ = ["AxisQueue", "BlockAssembler"]


@dataclasses.dataclass
class _Segment:
    first: int
    data: np.ndarray
    origin_end: int  # end index of the accepted input block this came from

    @property
    def end(self) -> int:
        return self.first + len(self.data)


class AxisQueue:
    """Queued input of one axis: sorted, non-overlapping segments by sample index."""

    def __init__(self):
        self.segments: list[_Segment] = []

    @property
    def samples(self) -> int:
        return sum(len(s.data) for s in self.segments)

    def clear(self) -> int:
        n = self.samples
        self.segments = []
        return n

    def insert(self, first: int, data: np.ndarray) -> int:
        """Queue a block (parts already queued are kept, the new overlap dropped); returns samples queued."""
        pieces = [(first, data)]
        for seg in self.segments:
            nxt = []
            for a, d in pieces:
                b = a + len(d)
                if b <= seg.first or a >= seg.end:
                    nxt.append((a, d))
                    continue
                if a < seg.first:
                    nxt.append((a, d[:seg.first - a]))
                if b > seg.end:
                    nxt.append((seg.end, d[seg.end - a:]))
            pieces = nxt
        end = first + len(data)
        for a, d in pieces:
            self.segments.append(_Segment(a, np.array(d, dtype=float), end))
        self.segments.sort(key=lambda s: s.first)
        return sum(len(d) for _, d in pieces)

    def drop_before(self, index: int) -> int:
        """Drop queued samples before ``index`` (they are late); returns how many."""
        dropped = 0
        keep = []
        for s in self.segments:
            if s.end <= index:
                dropped += len(s.data)
            elif s.first < index:
                dropped += index - s.first
                keep.append(_Segment(index, s.data[index - s.first:], s.origin_end))
            else:
                keep.append(s)
        self.segments = keep
        return dropped

    def runs(self) -> list[tuple[int, int]]:
        """Contiguous queued stretches ``[(first, end), ...]``."""
        out: list[list[int]] = []
        for s in self.segments:
            if out and out[-1][1] == s.first:
                out[-1][1] = s.end
            else:
                out.append([s.first, s.end])
        return [(a, b) for a, b in out]

    def covers(self, first: int, n: int) -> bool:
        return any(a <= first and first + n <= b for a, b in self.runs())

    def touches(self, first: int, n: int) -> bool:
        return any(s.first < first + n and s.end > first for s in self.segments)

    def take(self, first: int, n: int) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, int]]]:
        """Samples ``[first, first + n)``: values (NaN where missing), present mask, pieces ``(first, n, origin_end)``.

        What overlaps ``[first, first + n)`` leaves the queue; segments wholly before ``first`` stay (only
        a stream that restarted at lower indices has any: they are its first blocks).
        """
        end = first + n
        values = np.full(n, np.nan)
        present = np.zeros(n, dtype=bool)
        pieces = []
        keep = []
        for s in self.segments:
            a, b = max(s.first, first), min(s.end, end)
            if a < b:
                values[a - first:b - first] = s.data[a - s.first:b - s.first]
                present[a - first:b - first] = True
                pieces.append((a, b - a, s.origin_end))
            if s.end <= first:
                keep.append(s)
                continue
            if s.first < first:  # the head before the taken range stays (see above)
                keep.append(_Segment(s.first, s.data[:first - s.first], s.origin_end))
            if s.end > end:
                keep.append(s if s.first >= end else _Segment(end, s.data[end - s.first:], s.origin_end))
        self.segments = keep
        return values, present, pieces


class BlockAssembler:
    """The axes' queues, aligned by sample index, with the write position of the running stream.

    Thread-safe: the subscriptions push, the I/O thread takes; :attr:`cond` wakes it.
    """

    def __init__(self, n_axes: int, capacity_samples: int, horizon_samples: int):
        self.queues = [AxisQueue() for _ in range(n_axes)]
        self.capacity = int(capacity_samples)
        self.horizon = int(horizon_samples)
        self.cond = threading.Condition()
        self.write_pos: int | None = None  # next index to write; None before the stream starts
        self.active = False  # between begin() and clear(): takes move the write position

    def push(self, axis: int, first: int, data: np.ndarray) -> tuple[str, int]:
        """Queue one accepted block; returns (verdict, samples affected).

        Verdicts: ``queued``, ``late`` (a count < len(data): the head was dropped, the tail queued),
        ``far_ahead`` and ``overflow`` (dropped).
        """
        with self.cond:
            q = self.queues[axis]
            first, n = int(first), len(data)
            late = 0
            if self.write_pos is not None:
                if first + n <= self.write_pos:
                    return "late", n
                if first < self.write_pos:
                    late = self.write_pos - first
                    data, first = data[late:], self.write_pos
                if first > self.write_pos + self.horizon:
                    return "far_ahead", len(data)
            if q.samples + len(data) > self.capacity:
                return "overflow", len(data)
            q.insert(first, data)
            self.cond.notify_all()
            return ("late", late) if late else ("queued", len(data))

    def start_index(self, n: int) -> int | None:
        """The first index from which every axis has ``n`` contiguous samples (None: not yet)."""
        with self.cond:
            common = None
            for q in self.queues:
                runs = q.runs()
                if common is None:
                    common = runs
                    continue
                common = [(max(a, c), min(b, d)) for a, b in common for c, d in runs if max(a, c) < min(b, d)]
            for a, b in common or []:
                if b - a >= n:
                    return a
            return None

    def drop_before(self, index: int) -> list[int]:
        with self.cond:
            return [q.drop_before(index) for q in self.queues]

    def ready(self, first: int, n: int) -> list[bool]:
        """Per axis: does it have every sample of ``[first, first + n)``."""
        with self.cond:
            return [q.covers(first, n) for q in self.queues]

    def touched(self, first: int, n: int) -> bool:
        with self.cond:
            return any(q.touches(first, n) for q in self.queues)

    def ready_blocks(self, first: int, n: int, most: int) -> int:
        """How many whole blocks of ``n`` from ``first`` every axis has, contiguous (at most ``most``)."""
        with self.cond:
            k = 0
            while k < most and all(q.covers(first + k * n, n) for q in self.queues):
                k += 1
            return k

    def skip_to(self, index: int) -> None:
        """Move the write position forward to ``index``; what was queued before it is dropped."""
        with self.cond:
            for q in self.queues:
                q.drop_before(index)
            if self.active:
                self.write_pos = int(index)

    def take(self, first: int, n: int):
        """Every axis' samples of ``[first, first + n)`` (see :meth:`AxisQueue.take`); moves the write position."""
        with self.cond:
            out = [q.take(first, n) for q in self.queues]
            if self.active:
                self.write_pos = first + n
            return out

    def begin(self, first: int) -> None:
        """The stream starts at ``first``: from now on, input before the write position is late."""
        with self.cond:
            self.active = True
            self.write_pos = int(first)

    def clear(self, axis: int | None = None) -> int:
        """Forget queued input (of one axis, or all and the write position); returns samples dropped."""
        with self.cond:
            if axis is not None:
                return self.queues[axis].clear()
            self.write_pos = None
            self.active = False
            n = sum(q.clear() for q in self.queues)
            self.cond.notify_all()
            return n

    def wake(self) -> None:
        with self.cond:
            self.cond.notify_all()
