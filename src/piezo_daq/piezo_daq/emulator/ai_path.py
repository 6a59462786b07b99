"""The emulator's AI path: starting an acquisition, the backend's AI samples into the buffer, buffered reads.

Mixed into :class:`~piezo_daq.emulator.device.DeviceModel` (its lock, clock and ``advance`` are
used here); pure (numpy and nidaqmx's constants).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from nidaqmx.constants import OverwriteMode
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.errors import ClientGone, DaqmxStatus
from piezo_daq.emulator.tasks import Device, Task, norm_name, quantize_rows
from piezo_daq.emulator.thermocouple import scale_rows

__all__ = ["AIPath"]


class AIPath:
    """DAQmx's AI semantics over a :class:`DeviceModel`'s devices and tasks (module notes)."""

    def _acquire_own(self, dev: Device, ai: Task, n: int) -> None:
        if n > 0:
            self._deliver_ai(ai, self._observe(dev, n))

    def _observe(self, dev: Device, n: int) -> np.ndarray:
        observe = getattr(dev.backend, "observe", None)
        if observe is not None:
            return self._checked(dev, observe(dev.held_ao.copy(), n), n)
        return self._backend(dev, np.repeat(dev.held_ao[:, None], n, axis=1))

    def _checked(self, dev: Device, out, n: int) -> np.ndarray:
        out = np.asarray(out, dtype=np.float64)
        if out.shape != (dev.spec.n_ai, n):
            raise RuntimeError(f"backend of {dev.spec.name} returned shape {out.shape}, expected {(dev.spec.n_ai, n)}")
        return out

    def _backend(self, dev: Device, dev_ao: np.ndarray) -> np.ndarray:
        return self._checked(dev, dev.backend.process(dev_ao), dev_ao.shape[1])

    def _deliver_ai(self, ai: Task, dev_ai: np.ndarray) -> None:
        if ai.acq_stopped or ai.ai_buf is None:
            return
        data = dev_ai[[ch.index for ch in ai.channels]]  # fancy index: a copy
        end = ai.acquisition_end()
        if end < math.inf:
            data = data[:, :max(0, int(end) - ai.acquired)]
        scale_rows(quantize_rows(data, ai.channels), ai.channels)
        cap = ai.ai_buf.shape[1]
        m = data.shape[1]
        # Waiting for a reference trigger, the buffer is the card's pretrigger ring: it overwrites itself.
        ring = ai.ref_line and ai.ref_end is None
        if ai.overwrite == OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value and not ring:
            free = cap - (ai.acquired - ai.read_pos)
            if m > free:
                data, m = data[:, :free], free
                ai.acq_stopped = True
                ai.error = DaqmxStatus(DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE, f"Buffer size (per channel): {cap}",
                                       task_name=ai.name)
        if m > cap:  # overwrite mode (or the pretrigger ring): only the newest cap samples survive
            data = data[:, -cap:]
            ai.acquired += m - cap
            m = cap
        start = ai.acquired % cap
        first = min(m, cap - start)
        ai.ai_buf[:, start:start + first] = data[:, :first]
        if m > first:
            ai.ai_buf[:, :m - first] = data[:, first:]
        ai.acquired += m
        if ai.acquired >= end and ai.retriggerable and ai.trig_line:
            self._rearm(ai)  # the record is in: wait for the next start trigger
        elif ai.acquired >= end:
            ai.acq_stopped = True
            ai.done = True

    def _samples_wait(self, ai: Task, need: int) -> float:
        """Wall seconds until ``need`` more AI samples can exist (inf: not by the clock alone)."""
        if ai.armed:  # only the trigger starts the clock: a periodic PFI edge, or a call (which notifies)
            return math.inf if ai.trig_at is None else self.clock.wall_until(ai.trig_at)
        if self.clock.paced:
            return math.inf  # only a write (which notifies) makes new samples
        if ai.ai_clock == "own":
            return self.clock.wall_until(ai.own_t0 + (ai.acquired + need) / ai.actual_rate)
        eng = ai.devices[0].ao_engine
        if eng is None or not eng.active or ai.first_tick is None:
            return math.inf
        # The generation may underflow before; waking up early is harmless.
        return self.clock.wall_until(eng.t0 + (ai.first_tick + ai.acquired + need) / eng.rate)

    def _start_ai(self, task: Task, dev: Device) -> None:
        if dev.ai_task is not None and dev.ai_task is not task:
            raise DaqmxStatus(DAQmxErrors.PAL_RESOURCE_RESERVED,
                              f"AI timing engine of {dev.spec.name} is in use by task {dev.ai_task.name!r}.",
                              task_name=task.name)
        d = norm_name(dev.spec.name)
        src = norm_name(task.clk_src)
        if not task.hw_timed or src in ("", "onboardclock", f"{d}/ai/sampleclocktimebase"):
            task.ai_clock = "own"
        elif src == f"{d}/ao/sampleclock":
            task.ai_clock = "ao"
        else:
            raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                              f"[emulator] sample clock source {task.clk_src!r} is not emulated; use '' (onboard) or "
                              f"'/{dev.spec.name}/ao/SampleClock'.", task_name=task.name)
        line = self._trigger_line(task, dev)
        ref_line = self._ref_trigger_line(task, dev)
        n = len(task.channels)
        max_rate = dev.spec.ai_max_single_chan_rate if n == 1 else dev.spec.ai_max_multi_chan_rate / n
        eng = dev.ao_engine
        eff_rate = eng.rate if (task.ai_clock == "ao" and eng is not None) else task.rate
        if task.hw_timed and eff_rate > max_rate * (1 + 1e-9):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: SampClk.Rate\nRequested Value: {eff_rate}\n"
                              f"Maximum Value: {max_rate} ({n} channels)", task_name=task.name)
        task.ai_buf = np.zeros((n, task.ai_capacity()))
        task.acquired = 0
        task.read_pos = 0
        task.acq_stopped = False
        task.first_tick = None
        task.ref_line, task.ref_at, task.ref_end = ref_line, None, None
        task.start_utc, task.start_dev, task.first_sample_dev = time.time(), self.clock.now(), None
        if line is not None:
            self._arm(task, dev, line)  # AI on the AO clock armed on ao/StartTrigger: the AO start fires it
        else:  # the clock starts now (AI on the AO clock: at its next edge, or the AO's first)
            try:
                self._ai_clock_starts(task, dev, task.start_dev, raising=True)
            except DaqmxStatus:
                task.ai_buf = None
                raise
        dev.ai_task = task

    def read(self, task: Task, n: int, timeout: float,
             is_active: Callable[[], bool] | None = None) -> tuple[np.ndarray, int, int]:
        """Read ``n`` samples per channel (``n < 0``: all available); returns (data, k, status).

        ``status`` is 0, or -200284 (timeout) with the ``k < n`` samples there were, as NI's server
        answers a read that timed out: a successful call whose status field carries the code.
        """
        if task.kind != "ai":
            raise DaqmxStatus(DAQmxErrors.READ_NO_INPUT_CHANS_IN_TASK, samps_read=0, task_name=task.name)
        if not task.hw_timed:  # on-demand: one conversion per request
            k = max(1, n)
            dev = task.devices[0]
            chans = task.read_chans or task.channels
            return scale_rows(quantize_rows(self._observe(dev, k)[[c.index for c in chans]], chans), chans), k, 0
        self.start_for_read(task)
        self.advance()
        if n < 0:  # DAQmx_Val_Auto: all available (continuous) / all (finite)
            first = task.ref_end - task.samps_per_chan if (task.ref_line and task.ref_end is not None) else 0
            n = (task.ai_available() if (task.continuous or task.read_all_avail or task.retriggerable)
                 else task.samps_per_chan - (task.read_pos - first))
        if self.clock.paced and task.ai_clock == "own" and not (task.acq_stopped or task.armed or self.clock.frozen):
            self._acquire_own(task.devices[0], task, n - task.ai_available())
        deadline = math.inf if timeout < 0 else time.monotonic() + timeout
        while True:
            if task.error is not None:  # e.g. -200279: reported at once, the task is dead
                raise task.error.with_counts(samps_read=0)
            avail = task.ai_available()
            if task.overwrite == OverwriteMode.OVERWRITE_UNREAD_SAMPLES.value and avail > task.ai_buf.shape[1]:
                raise DaqmxStatus(DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE, samps_read=0, task_name=task.name)
            if avail >= n or (not task.continuous and task.acq_stopped):
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            if is_active is not None and not is_active():
                raise ClientGone("client cancelled")
            wait = self._samples_wait(task, n - avail)
            self.cond.wait(min(wait + 1e-4, remaining, 0.1))
            self.advance()
        k = min(n, task.ai_available())
        cap = task.ai_buf.shape[1]
        start = task.read_pos % cap  # the ring's unread samples: one slice, or two where it wraps
        head = min(k, cap - start)
        data = task.ai_buf[:, start:start + head]
        data = np.concatenate([data, task.ai_buf[:, :k - head]], axis=1) if k > head else data.copy()
        if task.read_chans is not None:
            data = data[[task.channels.index(c) for c in task.read_chans]]
        task.read_pos += k
        status = 0 if k == n else DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE.value
        return data, k, status

    def sample_rate(self, task: Task) -> float:
        """The rate an AI task's samples come at (its own clock's, or the AO generation's it is clocked by)."""
        eng = task.devices[0].ao_engine if task.devices else None
        return eng.rate if (task.ai_clock == "ao" and eng is not None) else task.actual_rate

    def sample_utc(self, task: Task, index: int) -> tuple[float, float] | None:
        """Host time of AI sample ``index`` of this run: (POSIX s at the start, s since); None: not clocked yet.

        The host's clock at the start plus the device time since, as DAQmx stamps a waveform's t0 from the
        start (or trigger) time and the sample clock; in two parts, so that the time between two samples
        keeps the sample clock's precision.
        """
        if task.first_sample_dev is None:
            if task.ai_clock == "own":
                task.first_sample_dev = task.own_t0
            else:
                eng = task.devices[0].ao_engine
                if eng is None or task.first_tick is None:
                    return None
                task.first_sample_dev = eng.t0 + task.first_tick / eng.rate
        dev_t = task.first_sample_dev + index / self.sample_rate(task)
        return task.start_utc, (dev_t - task.start_dev) / self.clock.scale

    def force_overflow(self, device: str = "Dev1") -> None:
        """End the running acquisition of ``device`` now with an input overflow (-200279), as a reader too slow."""
        with self.cond:
            self.advance()
            ai = self.device(device).ai_task
            if ai is None or not ai.running:
                raise RuntimeError(f"no AI acquisition running on {device}")
            ai.acq_stopped = True
            ai.error = DaqmxStatus(DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE, "Forced (fault injection).",
                                   task_name=ai.name)
            self._emit_events(ai)
            self.cond.notify_all()
