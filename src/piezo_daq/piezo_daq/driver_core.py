"""The driver without ROS: per-axis intakes into one assembler, and the I/O thread that streams it (pure).

Blocks in, one AO stream out, AI back; numpy and threads, no rclpy, no nidaqmx.

:class:`DriverCore` is what ``daq_driver`` runs. Per axis, each ``amplifier_input`` block passes one
``piezo_waveform`` :class:`~piezo_waveform.BlockIntake` (sequence checks, reported; NaN/Inf held at
the last finite value) into a :class:`~piezo_daq.assembly.BlockAssembler`, which aligns the axes by
sample index. An I/O thread (:class:`~piezo_daq.engine.StreamEngine`) drives a
:class:`~piezo_daq.device_seam.DeviceIO` (the ``nidaqmx`` tasks of :mod:`piezo_daq.daqmx_io`, or a
fake in tests). The pieces, one module each: :mod:`~piezo_daq.assembly` (queues and block assembly),
:mod:`~piezo_daq.clocks` (the host's clock and the card's), :mod:`~piezo_daq.streaming` (the real-time
and data-paced strategies), :mod:`~piezo_daq.measured` (measured blocks), :mod:`~piezo_daq.output_guard`
(clipping, the ramp to zero), :mod:`~piezo_daq.engine` (the I/O thread), :mod:`~piezo_daq.device_seam`
(the card's protocol and its faults).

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
- **Height** (``height_channel``, an AFM's z signal). One more channel of the AI task, read at the same
  ticks as the sensors: ``height[n]`` is the reading taken with ``measured_position[n]`` of every axis. One
  height block per block written with an index (held stretches of an axis included: the tip still reads
  the sample; slips give none), in um: ``height_gain_um_per_v`` * volts + ``height_offset_um``. A
  non-finite reading is held at the last finite one, one at the range's rail limited to it, both reported
  (``height_nonfinite``, ``height_out_of_range``).
- **Safety.** Every written sample lies within +-``ao_range_v`` (clipped, counted) and is finite.
  Stopping (deactivate) appends a raised-cosine ramp to zero over ``stop_ramp_s`` (within the slew
  limit, ``ramp_step_v`` per sample), measures it, and stops with zeros still queued.
- **Faults** (:class:`~piezo_daq.device_seam.DeviceFault`): underflow, input overflow, a stalled clock, a
  device error: stop, ramp to zero from the value the output holds (a finite generation), end; a lost
  connection: end.
  What was measured before is published; partial blocks too.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
from piezo_waveform import ERROR, WARN, BlockIntake, BlockSequencer

from piezo_daq.assembly import BlockAssembler
from piezo_daq.clocks import HostClock
from piezo_daq.device_seam import DeviceFault, DeviceIO
from piezo_daq.engine import Emit, EmitHeight, Report, StreamEngine
from piezo_daq.parameters import DriverSettings

__all__ = ["DriverCore"]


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
    clock : HostClock, optional
        The I/O thread's time and waits (tests pass a simulated one).
    emit_height : callable, optional
        ``emit_height(first_sample, height_um)`` for every height block (with a ``height_channel``; from the
        I/O thread).

    """

    def __init__(self, settings: DriverSettings, emit: Emit, report: Report,
                 state: Callable[[str, str], None] | None = None, clock: HostClock | None = None,
                 emit_height: EmitHeight | None = None):
        self.s = settings
        self.emit = emit
        self.emit_height = emit_height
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
        self.engine = StreamEngine(self.s, device, self.assembler, self.emit, self.report, self.on_state, self.clock,
                                   self.emit_height)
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
