"""The driver's work, pure (numpy and threads; no rclpy, no nidaqmx): blocks in, one AO stream out, AI back.

:class:`DriverCore` is what ``daq_driver`` runs. Per axis, each ``amplifier_input`` block passes one
``piezo_waveform`` :class:`~piezo_waveform.BlockIntake` (sequence checks, reported; NaN/Inf held at
the last finite value) into a :class:`BlockAssembler`, which aligns the axes by sample index. An I/O
thread (:class:`StreamEngine`) drives a :class:`DeviceIO` (the ``nidaqmx`` tasks of
:mod:`piezo_daq.daqmx_io`, or a fake in tests):

- **Start.** Once every axis has ``prefill_blocks`` contiguous blocks from one index ``s``, they are
  written, AI (on the AO sample clock, started by the AO start trigger) and AO are started: sample
  index ``s + k`` is AO tick ``k`` and AI tick ``k``. AI sample n therefore reflects AO up to n - 1.
- **Steady state, real time** (``realtime: true``). One write, then one read, per block: the FIFO
  keeps ``prefill_blocks`` ahead of the clock. The block for index w is written when every axis has
  it, or at its deadline (when the FIFO is down to half its depth, from a clock estimate re-anchored
  at every read). The clock runs on wall time and nothing is written in the past: at the deadline,
  axes without data hold their last value and their late samples are dropped when they come; if no
  axis has the block, every output holds one block and the stream *slips* (index w is written next
  time, one block later: a card clock a little faster than the source's, from its timebase or its
  crystal, costs a hold now and then instead of every block after). When the late input then comes
  in a backlog (after a stall upstream), the oldest of it is dropped, up to what the slips added, so
  the stream is back on its schedule. Holds, slips and drops are counted and reported.
- **Steady state, data-paced** (``realtime: false``, with a clock that runs on data). Write every
  block as soon as all axes have it (a missing axis holds after ``axis_timeout_s``); read what was
  written whenever there is nothing to write.
- **Measured blocks.** One ``measured_position`` block per input block, same first sample (a block
  whose head came late gives its tail), in um: gain * volts + offset. Held stretches give none.
- **Safety.** Every written sample lies within +-``ao_range_v`` (clipped, counted) and is finite.
  Stopping (deactivate) appends a raised-cosine ramp to zero over ``stop_ramp_s`` (within the slew
  limit, ``ramp_step_v`` per sample), measures it, and stops with zeros still queued.
- **Faults** (:class:`DeviceFault`): underflow, input overflow, a stalled clock, a device error: stop,
  ramp to zero from the value the output holds (a finite generation), end; a lost connection: end.
  What was measured before is published; partial blocks too.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
from piezo_model.stop_ramp import raised_cosine_to_zero
from piezo_model.stop_ramp import stop_ramp_samples as _stop_ramp_samples
from piezo_waveform import ERROR, OK, WARN, BlockIntake, BlockSequencer, hold_last_finite

from piezo_daq.parameters import DriverSettings

__all__ = ["AxisQueue", "BlockAssembler", "DeviceClock", "DeviceFault", "DeviceIO", "DriverCore", "MeasuredStream",
           "StreamEngine", "clip_block", "ramp_to_zero"]

Report = Callable[[str, str, int, int], None]
Emit = Callable[[int, int, np.ndarray], None]


# ------------------------------------------------------------------------------------ device seam
class DeviceFault(Exception):
    """The device failed; what to do depends on ``kind``.

    Attributes
    ----------
    kind : str
        ``ao_underflow``, ``ai_overflow``, ``clock_stalled``, ``device_error`` or ``connection_lost``.
    detail : str
        What happened, in words (the DAQmx or gRPC message).
    alive : bool
        The device (its server) still answers: stop and ramp it to zero.
    code : int
        The DAQmx status code, or 0.
    samples_read : int
        For a read: samples per channel that arrived before the failure (they are in the buffer).

    """

    def __init__(self, kind: str, detail: str, alive: bool, code: int = 0, samples_read: int = 0):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail
        self.alive = alive
        self.code = code
        self.samples_read = samples_read


class DeviceIO(Protocol):
    """One AO task and one AI task on its clock (:class:`piezo_daq.daqmx_io.DaqmxDevice`). Raises DeviceFault."""

    rate_hz: float  # the sample clock rate the card really runs

    def start(self, prefill: np.ndarray) -> None:
        """Write ``(n_channels, n)`` volts, arm AI on the AO start trigger, start AO."""

    def write(self, block: np.ndarray) -> None: ...

    def read(self, out: np.ndarray, n: int) -> int:
        """Read ``n`` samples per channel into ``out[:, :n]`` (volts)."""

    def generated(self) -> int | None:
        """Samples per channel put out since the start (None if unknown)."""

    def stop(self) -> None: ...

    def ramp(self, ramp: np.ndarray) -> None:
        """With the tasks stopped: generate ``ramp`` once (finite) and wait until it is out."""


# ------------------------------------------------------------------------------------ pure helpers
def clip_block(block: np.ndarray, range_v: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip ``(n_axes, n)`` volts to +-range; returns (clipped, per-axis count of clipped samples)."""
    over = np.abs(block) > range_v
    counts = over.sum(axis=1)
    if counts.any():
        block = np.clip(block, -range_v, range_v)
    return block, counts


def ramp_to_zero(start_v: np.ndarray, step_v: float, block: int, stop_ramp_samples: int = 1) -> np.ndarray:
    """Raised cosines from ``start_v`` (per axis) to exactly 0 (:mod:`piezo_model.stop_ramp`), in whole blocks.

    All axes take the same ``stop_ramp_samples`` samples, more if the largest start needs them to keep
    every step within ``step_v``; then zeros to the block's end. At least one block, so that even an
    output at rest is confirmed at 0.
    """
    start = np.asarray(start_v, dtype=float).reshape(-1)
    peak = float(np.max(np.abs(start))) if start.size else 0.0
    n = _stop_ramp_samples(peak, stop_ramp_samples, step_v if step_v > 0 else math.inf)
    total = block * max(1, math.ceil(n / block))
    return raised_cosine_to_zero(start, n, count=total)


class DeviceClock:
    """Where the card's sample clock is, estimated from the host's clock: a lower bound, re-anchored by reads.

    A read that returned data up to tick ``t_k`` at time ``t`` proves the clock was at least there; between
    reads the estimate advances at the nominal rate. The estimate never runs behind a proven position,
    so a deadline computed from it is early rather than late.
    """

    def __init__(self, rate_hz: float):
        self.rate = float(rate_hz)
        self.tick = 0.0
        self.t = 0.0

    def started(self, tick: int, t: float) -> None:
        self.tick, self.t = float(tick), float(t)

    def estimate(self, t: float) -> float:
        return self.tick + (t - self.t) * self.rate

    def observed(self, tick: int, t: float) -> None:
        if tick > self.estimate(t):
            self.tick, self.t = float(tick), float(t)

    def time_of(self, tick: float) -> float:
        return self.t + (tick - self.tick) / self.rate


# ------------------------------------------------------------------------------------- alignment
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


# ----------------------------------------------------------------------------------- measurements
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


# ----------------------------------------------------------------------------------------- engine
class StreamEngine:
    """The I/O thread's body: start, stream, stop with a ramp, or handle a fault (module notes).

    Two positions are kept apart: the input's sample *index* (``write_pos``, what blocks are labelled
    with) and the card's *ticks* (``ticks_written``, ``ticks_read``). They advance together, except
    where a real-time stream slips (a hold written when no axis had its block: ticks without an index)
    or skips (input dropped to bound the latency: indices without ticks). :attr:`tick_map` records
    which ticks carry which indices, so every AI sample is labelled with the index whose output it
    was taken at.

    Parameters
    ----------
    settings : DriverSettings
    device : DeviceIO
    assembler : BlockAssembler
    emit : callable
        ``emit(axis, first_sample, position_um)`` for every measured block (from the I/O thread).
    report : callable
        ``report(kind, detail, level, count)`` (from the I/O thread).
    state : callable, optional
        ``state(name, detail)`` when the engine's state changes (``waiting``, ``running``, ``stopped``, ``fault``).
    clock : callable
        Monotonic time [s] (tests pass their own).

    """

    def __init__(self, settings: DriverSettings, device: DeviceIO, assembler: BlockAssembler, emit: Emit,
                 report: Report, state: Callable[[str, str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.s = settings
        self.dev = device
        self.asm = assembler
        self.emit = emit
        self.report = report
        self.on_state = state or (lambda name, detail: None)
        self.now = clock
        n = settings.n_axes
        self.streams = [MeasuredStream() for _ in range(n)]
        self.last_written = np.zeros(n)
        self.history: collections.deque = collections.deque(maxlen=settings.prefill_blocks + 8)  # (tick, block)
        self.stop_event = threading.Event()
        self.reanchor_event = threading.Event()
        self.outcome: DeviceFault | None = None
        self.state = "idle"
        self.stats = collections.Counter()
        self.held = np.zeros(n, dtype=np.int64)  # samples per axis written as a hold (input missing)
        self.hold_log: collections.deque = collections.deque(maxlen=10_000)  # (index, axis, samples) of each hold
        self.cycles: collections.deque = collections.deque(maxlen=64)  # (write start, write end, read end) [s]
        self.clipped = np.zeros(n, dtype=np.int64)
        self.start_index: int | None = None
        self.write_pos = 0  # next input index to write
        self.ticks_written = 0
        self.ticks_read = 0
        self.tick_map: collections.deque = collections.deque()  # [first tick, ticks, first index or None]
        self.slip_debt = 0  # ticks of latency the slips added and no skip has paid back
        self._buf = np.zeros((n, settings.block_size))
        self._holding = [False] * n
        self._clock: DeviceClock | None = None

    # ------------------------------------------------------------------ control (other threads)
    def request_stop(self) -> None:
        self.stop_event.set()
        self.asm.wake()

    def request_reanchor(self) -> None:
        self.reanchor_event.set()
        self.asm.wake()

    def _set_state(self, name: str, detail: str = "") -> None:
        self.state = name
        self.on_state(name, detail)

    # ------------------------------------------------------------------ body
    def run(self) -> None:
        """Until stopped (ramped to zero) or a fault: start, stream, re-anchor on a restarted input stream."""
        try:
            while not self.stop_event.is_set():
                if not self._start():
                    self._set_state("stopped", "before the prefill came: nothing was written")
                    return
                self._stream()
                if self.reanchor_event.is_set() and not self.stop_event.is_set():
                    self._reanchor()
                    continue
                break
            if self.start_index is not None:
                self._stop_with_ramp()
            self._set_state("stopped", "")
        except DeviceFault as fault:
            self._fault(fault)

    def _start(self) -> bool:
        """Wait for the prefill on every axis, write it, start the tasks. False if stopped first."""
        s, b = self.s, self.s.block_size
        need = s.prefill_blocks * b
        self._set_state("waiting", "")
        self.reanchor_event.clear()
        with self.asm.cond:
            while not self.stop_event.is_set():
                start = self.asm.start_index(need)
                if start is not None:
                    break
                self.asm.cond.wait(0.1)
            else:
                return False
        late = self.asm.drop_before(start)
        for axis, n in enumerate(late):
            if n:
                self.report(self._kind(axis, "late_dropped"), f"{n} samples before the first full prefill "
                            f"(sample {start}) dropped", WARN, n)
        self.asm.begin(start)
        self.write_pos = start
        self.ticks_written = self.ticks_read = self.slip_debt = 0
        self.tick_map.clear()
        self.history.clear()
        blocks = [self._take(start + k * b, b) for k in range(s.prefill_blocks)]
        prefill = np.concatenate(blocks, axis=1)
        self.start_index = start
        self.dev.start(prefill)
        self._record(prefill, start)
        self._clock = DeviceClock(self.dev.rate_hz)
        self._clock.started(0, self.now())
        self.stats["starts"] += 1
        self._set_state("running", f"started at sample {start}")
        return True

    def _kind(self, axis: int, kind: str) -> str:
        label = self.s.axes[axis].strip("/").replace("/", "_")
        return f"{label}_{kind}" if self.s.n_axes > 1 and label else kind

    def _axis_name(self, axis: int) -> str:
        return f" of {self.s.axes[axis]}" if self.s.axes[axis] else ""

    def _hold_started(self, axis: int, first: int, n: int, missing: int, why: str) -> None:
        self.held[axis] += missing
        self.stats["hold_blocks"] += 1
        self.hold_log.append((first, axis, missing))
        if not self._holding[axis]:
            self.report(self._kind(axis, "input_late"), f"amplifier_input{self._axis_name(axis)}: samples "
                        f"{first}..{first + n - 1} not there when due: {missing} {why} ({int(self.held[axis])} "
                        "held so far)", WARN, missing)

    def _take(self, first: int, n: int) -> np.ndarray:
        """The block at index ``first``, every axis: missing samples held, clipped, finite; recorded for measuring."""
        parts = self.asm.take(first, n)
        block = np.empty((self.s.n_axes, n))
        for axis, (values, present, pieces) in enumerate(parts):
            missing = n - int(np.count_nonzero(present))
            row, _, _ = hold_last_finite(values, self.last_written[axis])
            block[axis] = row
            self.streams[axis].wrote(pieces, first, n)
            if missing:
                self._hold_started(axis, first, n, missing, "held at the last value")
                self._holding[axis] = missing == n or not present[-1]
            elif self._holding[axis]:
                self._holding[axis] = False
                self.report(self._kind(axis, "input_resumed"), f"amplifier_input{self._axis_name(axis)} back at "
                            f"sample {first}", OK, 1)
        block, clipped = clip_block(block, self.s.ao_range_v)
        for axis in np.nonzero(clipped)[0]:
            self.clipped[axis] += int(clipped[axis])
            self.report(self._kind(int(axis), "ao_clipped"), f"{int(clipped[axis])} samples of block {first} beyond "
                        f"+-{self.s.ao_range_v:g} V clipped ({int(self.clipped[axis])} so far)", WARN,
                        int(clipped[axis]))
        if not np.all(np.isfinite(block)):  # cannot happen (held above); never write one anyway
            bad = ~np.isfinite(block)
            block[bad] = np.broadcast_to(self.last_written[:, None], block.shape)[bad]
            self.report("nonfinite_guard", "non-finite samples reached the writer and were held", ERROR,
                        int(bad.sum()))
        self.last_written = block[:, -1].copy()
        self.write_pos = first + n
        return block

    def _record(self, block: np.ndarray, index: int | None) -> None:
        """``block`` went into the card at the next ticks, carrying inputs from ``index`` (None: a slip)."""
        n = block.shape[1]
        self.tick_map.append([self.ticks_written, n, index])
        self.history.append((self.ticks_written, block))
        self.ticks_written += n

    def _write(self, block: np.ndarray, index: int | None) -> None:
        self.dev.write(block)
        self._record(block, index)
        self.stats["blocks_written"] += 1

    def _slip(self, index: int) -> None:
        """No axis has the block at ``index`` in time: hold every output one block; the index waits (+1 block)."""
        b = self.s.block_size
        for axis in range(self.s.n_axes):
            self._hold_started(axis, index, b, b, "held at the last value; the stream slips one block (the clock "
                               "runs on wall time: nothing is written in the past)")
            self._holding[axis] = True
            self.streams[axis].wrote([], index, 0)  # what was written before is complete
        self.stats["slips"] += 1
        self.slip_debt += b
        self._write(np.repeat(self.last_written[:, None], b, axis=1), None)

    def _read(self, n: int) -> None:
        """Read ``n`` ticks, publish what is complete (a partial read before a fault too)."""
        buf = self._buf if n <= self._buf.shape[1] else np.zeros((self.s.n_axes, n))
        try:
            k = self.dev.read(buf, n)
        except DeviceFault as fault:
            if fault.samples_read:
                self._ingest(buf[:, :fault.samples_read])
            raise
        self._ingest(buf[:, :k])
        if self._clock is not None:
            self._clock.observed(self.ticks_read, self.now())

    def _ingest(self, volts: np.ndarray) -> None:
        """AI volts for the next ticks -> um, labelled by the tick map; samples of slips are dropped."""
        um = volts * self.s.sensor_gain_um_per_v + self.s.sensor_offset_um
        pos, k = 0, volts.shape[1]
        while pos < k and self.tick_map:
            entry = self.tick_map[0]
            tick0, m, index = entry
            offset = self.ticks_read - tick0
            take = min(m - offset, k - pos)
            if index is not None:
                for axis, stream in enumerate(self.streams):
                    for f, samples in stream.read(index + offset, um[axis, pos:pos + take]):
                        self.emit(axis, f, samples)
                        self.stats["blocks_measured"] += 1
            self.ticks_read += take
            pos += take
            if self.ticks_read >= tick0 + m:
                self.tick_map.popleft()

    # ------------------------------------------------------------------ steady state
    def _stream(self) -> None:
        if self.s.realtime:
            self._stream_realtime()
        else:
            self._stream_paced()

    def _stopping(self) -> bool:
        return self.stop_event.is_set() or self.reanchor_event.is_set()

    def _stream_realtime(self) -> None:
        b = self.s.block_size
        # A block not there when the FIFO is down to half its depth (at least one block) is held: the write
        # itself and the host's scheduling need the other half.
        margin = b * max(1, self.s.prefill_blocks // 2)
        while not self._stopping():
            self._bound_latency(self.write_pos)
            w = self.write_pos
            deadline = self._clock.time_of(self.ticks_written - margin)
            with self.asm.cond:
                while not self._stopping() and not all(self.asm.ready(w, b)):
                    left = deadline - self.now()
                    if left <= 0:
                        break
                    self.asm.cond.wait(min(left, 0.05))
            if self._stopping():
                return
            t0 = self.now()
            if self.asm.touched(w, b):
                self._write(self._take(w, b), w)  # every axis, or some (the others hold)
            else:
                self._slip(w)
            t1 = self.now()
            self._read(b)
            self.cycles.append((t0, t1, self.now()))

    def _bound_latency(self, w: int) -> None:
        """After slips, when the late input comes in a backlog: drop the oldest of it to be back on schedule.

        Every slip added a block of latency (:attr:`slip_debt`); once more than ``prefill_blocks`` whole
        blocks wait beyond ``w``, the oldest of them (up to the debt) are dropped, so the stream is on the
        schedule it had before the stall. Input is never dropped otherwise: a source that leads (a
        real-time generator keeps 0.25 s ahead) keeps its lead.
        """
        if self.slip_debt <= 0:
            return
        b, keep = self.s.block_size, self.s.prefill_blocks
        queued = self.asm.ready_blocks(w, b, keep + self.slip_debt // b + 1)
        skip = min((queued - keep) * b, self.slip_debt)
        if skip <= 0:
            return
        self.asm.skip_to(w + skip)
        self.write_pos = w + skip
        self.slip_debt -= skip
        self.stats["skips"] += 1
        for axis, stream in enumerate(self.streams):
            stream.wrote([], w, 0)
            self.report(self._kind(axis, "late_dropped"), f"samples {w}..{w + skip - 1} dropped: they came after "
                        f"the stream had slipped {skip // b} block(s) for them; it is back on its schedule", WARN,
                        skip)

    def _stream_paced(self) -> None:
        b = self.s.block_size
        waiting_since = None
        while not self._stopping():
            w = self.write_pos
            ready = self.asm.ready(w, b)
            if all(ready):
                waiting_since = None
                self._write(self._take(w, b), w)
                if self.ticks_written - self.ticks_read > self.s.prefill_blocks * b:
                    self._read(b)
                continue
            if any(ready) or self.asm.touched(w, b):
                waiting_since = waiting_since if waiting_since is not None else self.now()
                if self.now() - waiting_since >= self.s.axis_timeout_s:
                    waiting_since = None
                    self._write(self._take(w, b), w)
                    continue
            unread = self.ticks_written - self.ticks_read
            if unread > 0:
                self._read(min(b, unread))
                continue
            with self.asm.cond:
                if not self._stopping() and not any(self.asm.ready(w, b)):
                    self.asm.cond.wait(0.05)

    # ------------------------------------------------------------------ stopping
    def _stop_with_ramp(self) -> None:
        """Append a ramp to zero, measure it (publishing it), stop with zeros still queued."""
        b = self.s.block_size
        self._set_state("ramping", f"from {self._volts(self.last_written)}")
        ramp = ramp_to_zero(self.last_written, self.s.ramp_step_v, b, self.s.stop_ramp_samples)
        for k in range(0, ramp.shape[1], b):
            blk = ramp[:, k:k + b]
            for stream in self.streams:
                stream.wrote_ramp(self.write_pos, b)
            self._write(blk, self.write_pos)
            self.write_pos += b
            self._read(b)
        ramp_end = self.ticks_written
        self.last_written = np.zeros(self.s.n_axes)
        zeros = np.zeros((self.s.n_axes, b))
        # AI sample n reflects AO up to n - 1: read one past the ramp's end to see the output at 0.
        while self.ticks_read <= ramp_end:
            self._write(zeros, None)
            self._read(min(b, ramp_end + 1 - self.ticks_read))
        self.dev.stop()
        self._flush()
        self.stats["ramps"] += 1
        self.start_index = None

    def _volts(self, v: np.ndarray) -> str:
        return ", ".join(f"{x:.4g} V" for x in v)

    def _reanchor(self) -> None:
        """The input stream restarted elsewhere: stop (the output holds), forget, prefill again."""
        with self.asm.cond:
            self.asm.active = False
            self.asm.write_pos = None
        self.dev.stop()
        self._flush()
        self.stats["reanchors"] += 1
        self.report("clock_reanchored", f"input restarted: the card stopped at sample {self.write_pos} holding "
                    f"{self._volts(self.last_written)} and starts again after the prefill", WARN, 1)
        self.start_index = None

    def _flush(self) -> None:
        for axis, stream in enumerate(self.streams):
            for f, samples in stream.flush():
                self.emit(axis, f, samples)
                self.stats["blocks_measured"] += 1
                self.stats["partial_blocks"] += 1

    def _held_output(self) -> np.ndarray:
        """What the output holds after the generation stopped: the last generated sample, if the card says which."""
        try:
            g = self.dev.generated()
        except DeviceFault:
            g = None
        if g is None or self.start_index is None:
            return self.last_written
        for tick0, blk in self.history:
            if tick0 <= g - 1 < tick0 + blk.shape[1]:
                return blk[:, g - 1 - tick0].copy()
        return self.last_written

    def _fault(self, fault: DeviceFault) -> None:
        self.outcome = fault
        self.stats[f"fault_{fault.kind}"] += 1
        self._flush()
        detail = fault.detail.splitlines()[0] if fault.detail else ""
        if fault.kind == "ao_underflow" and self.cycles:
            # Why the FIFO ran dry: the longest time between two writes lately, against what the FIFO holds.
            ends = [c[1] for c in self.cycles] + [self.now()]
            worst = max(b - a for a, b in zip(ends, ends[1:]))
            detail += (f" (longest time between two writes lately: {1e3 * worst:.0f} ms; the FIFO holds "
                       f"{1e3 * self.s.prefill_blocks * self.s.block_period_s:.0f} ms: the host or the server stalled)")
        if fault.alive:
            held = self._held_output()
            try:
                self.dev.stop()
                self.dev.ramp(ramp_to_zero(held, self.s.ramp_step_v, self.s.block_size, self.s.stop_ramp_samples))
                self.last_written = np.zeros(self.s.n_axes)
                after = f"output ramped from {self._volts(held)} to 0 V"
            except DeviceFault as again:
                after = f"ramp to zero failed ({again.kind}: {again.detail.splitlines()[0]}); the output holds " \
                        f"{self._volts(held)}"
        else:
            after = f"the device cannot be reached: its output holds {self._volts(self.last_written)} (the last " \
                    "written) or, if the card still runs, its FIFO's last samples until it underflows"
        self.report(fault.kind, f"{detail}; {after}; going inactive", ERROR, 1)
        self._set_state("fault", f"{fault.kind}: {after}")
        self.start_index = None

    def snapshot(self) -> dict:
        """Counters for /diagnostics (read from another thread: plain values)."""
        out = dict(self.stats)
        out.update(state=self.state, write_pos=self.write_pos, ticks_written=self.ticks_written,
                   ticks_read=self.ticks_read, held_samples=[int(x) for x in self.held],
                   clipped_samples=[int(x) for x in self.clipped],
                   last_written_v=[float(x) for x in self.last_written])
        return out


# ------------------------------------------------------------------------------------------ core
class DriverCore:
    """The driver without ROS: intakes per axis, alignment, the I/O thread and its outcome.

    Parameters
    ----------
    settings : DriverSettings
    emit : callable
        ``emit(axis, first_sample, position_um)`` (called from the I/O thread).
    report : callable
        ``report(kind, detail, level, count)`` (from any thread).
    state : callable, optional
        ``state(name, detail)`` on engine state changes (from the I/O thread).

    """

    def __init__(self, settings: DriverSettings, emit: Emit, report: Report,
                 state: Callable[[str, str], None] | None = None, clock: Callable[[], float] = time.monotonic):
        self.s = settings
        self.emit = emit
        self.report = report
        self.on_state = state
        self.clock = clock
        fs = settings.sample_rate_hz
        self.intakes = [BlockIntake(BlockSequencer(fs, {"voltage": {"V"}},
                                                   max_block_samples=settings.max_block_samples),
                                    report, stream=self._label(a)) for a in range(settings.n_axes)]
        # Up to 10 s (at least 2^22 samples: a batch generator runs up to 512 blocks ahead) of input may
        # wait per axis, and a block further ahead of the clock is taken for an absurd index, not a lead.
        horizon = max(int(10 * fs), 1 << 22)
        self.assembler = BlockAssembler(settings.n_axes, capacity_samples=horizon, horizon_samples=horizon)
        self.engine: StreamEngine | None = None
        self.thread: threading.Thread | None = None
        self.late_samples = np.zeros(settings.n_axes, dtype=np.int64)
        self.blocks_in = np.zeros(settings.n_axes, dtype=np.int64)

    def _label(self, axis: int) -> str:
        name = self.s.axes[axis].strip("/").replace("/", "_")
        return name if self.s.n_axes > 1 else ""

    # ------------------------------------------------------------------ input
    def accept(self, axis: int, first_sample: int, samples, sample_rate: float, quantity: str = "voltage",
               unit: str = "V") -> str | None:
        """One ``amplifier_input`` block of ``axis``; returns the assembler's verdict, or None if refused."""
        accepted = self.intakes[axis].accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is None:
            return None
        self.blocks_in[axis] += 1
        engine = self.engine
        if accepted.verdict.kind == "restart" and engine is not None:
            if self.assembler.write_pos is not None:
                dropped = self.assembler.clear()
                engine.request_reanchor()
                if dropped:
                    self.report("restart_discarded", f"{dropped} queued samples of the old stream dropped", WARN,
                                dropped)
            else:
                self.assembler.clear(axis)
        verdict, n = self.assembler.push(axis, accepted.first_sample, accepted.samples)
        label = self._label(axis)
        prefix = f"{label}_" if label else ""
        if verdict == "late" and n:
            self.late_samples[axis] += n
            self.report(prefix + "late_dropped", f"{n} samples of block {accepted.first_sample} arrived after their "
                        "turn and were dropped (the clock runs on wall time: nothing is written in the past; "
                        f"{int(self.late_samples[axis])} so far)", WARN, n)
        elif verdict == "far_ahead":
            self.report(prefix + "far_ahead", f"block at {accepted.first_sample} lies more than "
                        f"{self.assembler.horizon} samples beyond the clock (at {self.assembler.write_pos}): dropped",
                        ERROR, 1)
        elif verdict == "overflow":
            self.report(prefix + "queue_overflow", f"block at {accepted.first_sample} dropped: "
                        f"{self.assembler.capacity} samples of input are already queued", ERROR, 1)
        return verdict

    # ------------------------------------------------------------------ I/O thread
    def start(self, device: DeviceIO) -> None:
        """Start streaming on ``device`` (activate): the I/O thread waits for the prefill."""
        if self.thread is not None and self.thread.is_alive():
            raise RuntimeError("the driver is already streaming")
        self.assembler.clear()
        for intake in self.intakes:
            intake.reset()
        self.engine = StreamEngine(self.s, device, self.assembler, self.emit, self.report, self.on_state, self.clock)
        self.thread = threading.Thread(target=self.engine.run, name="daq_io", daemon=True)
        self.thread.start()

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def stop(self, timeout_s: float = 10.0) -> bool:
        """Stop streaming (deactivate): ramp to zero, measure it, stop the tasks. False if the thread hung."""
        if self.engine is not None:
            self.engine.request_stop()
        if self.thread is not None:
            self.thread.join(timeout_s)
            if self.thread.is_alive():
                return False
        self.thread = None
        self.assembler.clear()
        return True

    @property
    def outcome(self) -> DeviceFault | None:
        """The fault that ended the last run (None: it ended by a stop, or still runs)."""
        return self.engine.outcome if self.engine is not None else None

    def snapshot(self) -> dict:
        out = self.engine.snapshot() if self.engine is not None else {"state": "idle"}
        out["late_samples"] = [int(x) for x in self.late_samples]
        out["blocks_in"] = [int(x) for x in self.blocks_in]
        return out
