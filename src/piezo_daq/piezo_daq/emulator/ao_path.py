"""The emulator's AO path: starting a generation, buffered writes, generating ticks, and the underflow.

Mixed into :class:`~piezo_daq.emulator.device.DeviceModel` (its lock, clock and ``advance`` are
used here); pure (numpy and nidaqmx's constants).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import numpy as np
from nidaqmx.constants import RegenerationMode
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.errors import ClientGone, DaqmxStatus
from piezo_daq.emulator.tasks import AOGeneration, Device, Task, norm_name, quantize_rows

__all__ = ["AOPath"]

_log = logging.getLogger("piezo_daq.emulator")


class AOPath:
    """DAQmx's AO semantics over a :class:`DeviceModel`'s devices and tasks (module notes)."""

    def _run_ticks(self, dev: Device, eng: AOGeneration, task_ao: np.ndarray) -> None:
        n = task_ao.shape[1]
        dev_ao = np.repeat(dev.held_ao[:, None], n, axis=1)
        dev_ao[eng.rows] = task_ao
        ai_volts = self._backend(dev, dev_ao)
        dev.held_ao = dev_ao[:, -1].copy()
        ai = dev.ai_task
        if ai is not None and ai.running and ai.ai_clock == "ao" and ai.first_tick is not None:
            offset = max(0, ai.first_tick - eng.generated)
            if offset < n:
                self._deliver_ai(ai, ai_volts[:, offset:])
        eng.generated += n

    def _underflow(self, eng: AOGeneration, code: int, why: str) -> None:
        eng.active = False
        self.underflows += 1
        eng.task.error = DaqmxStatus(code, f"Generation stopped at sample {eng.generated} ({why}).",
                                     task_name=eng.task.name)
        _log.warning("AO underflow on %s at sample %d (%s)", eng.device.spec.name, eng.generated, why)

    def _start_ao(self, task: Task, dev: Device) -> None:
        if not task.hw_timed:
            return  # on-demand: writes update the outputs at once
        if dev.ao_engine is not None and dev.ao_engine.task is not task:
            raise DaqmxStatus(DAQmxErrors.PAL_RESOURCE_RESERVED,
                              f"AO sample clock timing engine of {dev.spec.name} is in use by task "
                              f"{dev.ao_engine.task.name!r}.", task_name=task.name)
        line = self._trigger_line(task, dev)
        if norm_name(task.clk_src) not in ("", "onboardclock"):
            raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                              f"[emulator] AO sample clock source {task.clk_src!r} is not emulated (use the onboard "
                              "clock).", task_name=task.name)
        if task.rate > dev.spec.ao_max_rate or task.rate <= dev.spec.ao_min_rate:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: SampClk.Rate\nRequested Value: {task.rate}\n"
                              f"Maximum Value: {dev.spec.ao_max_rate}", task_name=task.name)
        if task.pending:
            data = np.concatenate(task.pending, axis=1)
        elif (task.regen_buffer is not None and task.regen_buffer.shape[0] == len(task.channels)
              and task.regen_mode == RegenerationMode.ALLOW_REGENERATION.value):
            data = task.regen_buffer  # restarted without a new write: the card regenerates its buffer again
        else:
            data = np.zeros((len(task.channels), 0))
        if data.shape[1] == 0:
            raise DaqmxStatus(DAQmxErrors.OUTPUT_BUFFER_EMPTY, task_name=task.name)
        cap = max(task.out_buf_size or max(task.samps_per_chan, data.shape[1]), data.shape[1])
        task.pending = []
        task.regen_buffer = None
        start = getattr(dev.backend, "start", None)
        if start is not None:
            start(task.actual_rate)  # before t0: a backend that rebuilds its model does not cost ticks
        eng = AOGeneration(task, dev, data, cap, self.clock.now())
        task.engine = eng
        dev.ao_engine = eng
        if line is not None:
            eng.armed = True
            self._arm(task, dev, line)
        else:
            self._ao_clock_starts(task, dev, eng.t0)  # and with it what waits on the AO start trigger

    def write(self, task: Task, data: np.ndarray, auto_start: bool, timeout: float,
              is_active: Callable[[], bool] | None = None) -> int:
        """Write ``(n_chans, n)`` volts; blocks until there is space (or ``timeout``), as DAQmx does."""
        n = data.shape[1]
        for i, ch in enumerate(task.channels):
            row = data[i]
            if row.size and (not np.all(np.isfinite(row)) or row.min() < ch.min_val - 1e-9
                             or row.max() > ch.max_val + 1e-9):
                raise DaqmxStatus(DAQmxErrors.INVALID_AO_DATA_WRITE,
                                  f"Channel Name: {ch.name}\nMinimum: {ch.min_val}\nMaximum: {ch.max_val}\n"
                                  f"Values written: {row.min():.6g} .. {row.max():.6g}",
                                  samps_written=0, task_name=task.name)
        data = quantize_rows(np.array(data, dtype=np.float64), task.channels)
        if not task.hw_timed:  # on-demand: update the outputs now
            if n:
                for i, ch in enumerate(task.channels):
                    ch.device.held_ao[ch.index] = data[i, -1]
            return n
        self.advance()
        if task.error is not None:
            raise task.error.with_counts(samps_written=0)
        if not task.running:
            task.pending.append(data.copy())
            if auto_start:
                self.start_task(task)
            return n
        eng = task.engine  # with regeneration too: the write replaces generated samples (AOGeneration.space)
        deadline = math.inf if timeout < 0 else time.monotonic() + timeout
        while True:
            if task.error is not None:
                raise task.error.with_counts(samps_written=0)
            if not eng.active:  # finite generation finished
                raise DaqmxStatus(DAQmxErrors.SAMPLES_WILL_NEVER_BE_GENERATED, samps_written=0, task_name=task.name)
            space = eng.room()
            if space >= n:
                eng.put(data)
                if self.clock.paced:
                    self.advance()
                self.cond.notify_all()
                return n
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if space > 0:
                    eng.put(data[:, :space])
                raise DaqmxStatus(DAQmxErrors.SAMPLES_CAN_NOT_YET_BE_WRITTEN,
                                  f"Samples requested: {n}\nSpace available in buffer: {space}",
                                  samps_written=max(0, space), task_name=task.name)
            if is_active is not None and not is_active():
                raise ClientGone("client cancelled")
            wait = self.clock.wall_until(eng.t0 + (eng.generated + (n - space)) / eng.rate)
            self.cond.wait(min(wait + 1e-4, remaining, 0.1))
            self.advance()

    def force_underflow(self, device: str = "Dev1", code: int | None = None) -> None:
        """Stop the running AO generation of ``device`` now with an underflow (default -200290)."""
        with self.cond:
            self.advance()
            eng = self.device(device).ao_engine
            if eng is None or not eng.active:
                raise RuntimeError(f"no AO generation running on {device}")
            self._underflow(eng, code or DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES, "forced")
            self._emit_events(eng.task)
            self.cond.notify_all()

    def generated(self, device: str = "Dev1") -> int:
        """Samples per channel the running AO generation of ``device`` has put out (0 if none runs)."""
        with self.lock:
            self.advance()
            eng = self.device(device).ao_engine
            return eng.generated if eng else 0

    def held_output(self, device: str = "Dev1") -> np.ndarray:
        """The volts every AO channel of ``device`` puts out now."""
        with self.lock:
            self.advance()
            return self.device(device).held_ao.copy()
