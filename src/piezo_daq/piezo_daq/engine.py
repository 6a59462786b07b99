"""The I/O thread's body: start on the prefill, write and read blocks, stop with a ramp, or end on a fault.

Pure (numpy and threads; no rclpy, no nidaqmx). :class:`StreamEngine` runs on one
:class:`~piezo_daq.device_seam.DeviceIO`; how it paces the steady state (real time or data-paced) is
:mod:`piezo_daq.streaming`, mixed in. The behaviour is described in :mod:`piezo_daq.driver_core`.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable

import numpy as np
from piezo_waveform import ERROR, OK, WARN, hold_last_finite

from piezo_daq.assembly import BlockAssembler
from piezo_daq.clocks import DeviceClock, HostClock
from piezo_daq.device_seam import DeviceFault, DeviceIO
from piezo_daq.measured import HeightInput, MeasuredStream
from piezo_daq.output_guard import clip_block, ramp_to_zero
from piezo_daq.parameters import DriverSettings
from piezo_daq.streaming import PacedStreaming, RealTimeStreaming

__all__ = ["Emit", "EmitHeight", "Report", "StreamEngine"]

Report = Callable[[str, str, int, int], None]
Emit = Callable[[int, int, np.ndarray], None]
EmitHeight = Callable[[int, np.ndarray], None]


class StreamEngine(RealTimeStreaming, PacedStreaming):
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
    clock : HostClock, optional
        The host's time and waits (tests pass a simulated one).
    emit_height : callable, optional
        ``emit_height(first_sample, height_um)`` for every height block (with a ``height_channel``): one
        per block written with an index, labelled as the measured blocks are (from the I/O thread).

    """

    def __init__(self, settings: DriverSettings, device: DeviceIO, assembler: BlockAssembler, emit: Emit,
                 report: Report, state: Callable[[str, str], None] | None = None,
                 clock: HostClock | None = None, emit_height: EmitHeight | None = None):
        self.s = settings
        self.dev = device
        self.asm = assembler
        self.emit = emit
        self.report = report
        self.on_state = state or (lambda name, detail: None)
        self.host_clock = clock or HostClock()
        self.now = self.host_clock.now
        n = settings.n_axes
        self.streams = [MeasuredStream() for _ in range(n)]
        self.height = HeightInput(settings.height_gain_um_per_v, settings.height_offset_um,
                                  settings.height_range_v) if settings.has_height else None
        self.emit_height = emit_height or (lambda first, height_um: None)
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
        self._buf = np.zeros((settings.n_ai, settings.block_size))  # a row per AI channel: sensors, then height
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
                self.host_clock.wait(self.asm.cond, 0.1)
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
        if self.height is not None:
            self.height.stream.wrote_block(first, n)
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

    def _read(self, n: int) -> None:
        """Read ``n`` ticks, publish what is complete (a partial read before a fault too)."""
        buf = self._buf if n <= self._buf.shape[1] else np.zeros((self.s.n_ai, n))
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
        n_axes = self.s.n_axes
        um = volts[:n_axes] * self.s.sensor_gain_um_per_v + self.s.sensor_offset_um
        pos, k = 0, volts.shape[1]
        nonfinite = railed = 0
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
                if self.height is not None:
                    # The same ticks as the sensors' samples above, so the same indices: height[n] is the
                    # reading taken at the tick of measured_position[n].
                    height_um, bad, over = self.height.convert(volts[n_axes, pos:pos + take])
                    nonfinite, railed = nonfinite + bad, railed + over
                    for f, samples in self.height.stream.read(index + offset, height_um):
                        self._emit_height(f, samples)
            self.ticks_read += take
            pos += take
            if self.ticks_read >= tick0 + m:
                self.tick_map.popleft()
        if nonfinite:
            self.report("height_nonfinite", f"{nonfinite} non-finite height readings held at the last finite one "
                        f"({self.height.nonfinite} so far)", WARN, nonfinite)
        if railed:
            self.report("height_out_of_range", f"{railed} height readings at or beyond +-{self.s.height_range_v:g} V "
                        f"(height_range_v: the converter's rail) limited to it ({self.height.out_of_range} so far)",
                        WARN, railed)

    def _emit_height(self, first: int, height_um: np.ndarray) -> None:
        self.emit_height(first, height_um)
        self.stats["height_blocks"] += 1

    # ------------------------------------------------------------------ steady state
    def _stream(self) -> None:
        """The steady state until a stop or a re-anchor: real time or data-paced (:mod:`piezo_daq.streaming`)."""
        if self.s.realtime:
            self._stream_realtime()
        else:
            self._stream_paced()

    def _stopping(self) -> bool:
        return self.stop_event.is_set() or self.reanchor_event.is_set()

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
            if self.height is not None:
                self.height.stream.wrote_ramp(self.write_pos, b)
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
        if self.height is not None:
            for f, samples in self.height.stream.flush():
                self._emit_height(f, samples)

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
