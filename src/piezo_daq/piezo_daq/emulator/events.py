"""DAQmx events of the emulated cards: every N samples (acquired, transferred), done, the sample clock's signal.

Mixed into :class:`~piezo_daq.emulator.device.DeviceModel` (its lock, clock and ``advance``); pure (numpy
and nidaqmx's constants). A registration (:class:`EventRegistration`) lives on its task until it is
unregistered or the task is cleared, across stops and starts; the model *emits* its events when it
advances the task (the moment the card's driver would call the callback) and the gRPC stream takes
them in order (:mod:`~piezo_daq.emulator.servicer`). Nothing is emitted for a task that is not running,
and an explicit stop emits no done event.

What a card does where NI's gRPC protocol says nothing (the server only forwards DAQmx's callbacks):

- every N samples acquired into the buffer: one event each time the acquired count (per channel,
  since the start) passes a multiple of N; a reader that falls behind gets every event, late, in
  order (DAQmx queues them);
- every N samples transferred from the buffer: the emulated PCIe-6361 moves samples from the buffer
  into its onboard FIFO (``DeviceSpec.ao_onboard_buf``, 8191 samples) at once, so at the start the
  events for the first FIFO-full are emitted together, then one each time a generated sample makes
  room for N more; a non-regenerating task transfers no sample that was not written, a finite task
  none past its samples per channel;
- done: once per run, when a finite task has acquired or generated all its samples (status 0) or
  a task stopped on an error (status: its DAQmx code, e.g. -200290 for an underflow);
- signal events: only the sample clock (``Signal.SAMPLE_CLOCK``), one event per tick of the task's
  sample clock (per sample acquired or generated); other signals are -200987, as on a card without
  the hardware for them.
"""

from __future__ import annotations

import collections
import dataclasses
import math

from nidaqmx.constants import EveryNSamplesEventType, Signal
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.tasks import Task

__all__ = ["ACQUIRED", "DONE", "EVENT_KINDS", "SIGNAL", "TRANSFERRED", "EventPath", "EventRegistration"]

ACQUIRED = "acquired"  # every N samples acquired into the buffer (AI)
TRANSFERRED = "transferred"  # every N samples transferred from the buffer (AO)
DONE = "done"
SIGNAL = "signal"  # the sample clock's signal event
EVENT_KINDS = {EveryNSamplesEventType.ACQUIRED_INTO_BUFFER.value: ACQUIRED,
               EveryNSamplesEventType.TRANSFERRED_FROM_BUFFER.value: TRANSFERRED}

_ALREADY_REGISTERED = {ACQUIRED: DAQmxErrors.EVERY_N_SAMPS_ACQ_INTO_BUFFER_EVENT_ALREADY_REGISTERED,
                       TRANSFERRED: DAQmxErrors.EVERY_N_SAMPS_TRANSFERRED_FROM_BUFFER_EVENT_ALREADY_REGISTERED,
                       DONE: DAQmxErrors.DONE_EVENT_ALREADY_REGISTERED,
                       SIGNAL: DAQmxErrors.SIGNAL_EVENT_ALREADY_REGISTERED}
_MAX_TAKE = 4096  # events one take hands to a stream (the rest stay pending, in order)


@dataclasses.dataclass
class EventRegistration:
    """One registered event of a task: what it counts, what it emitted this run, what is not sent yet."""

    kind: str  # ACQUIRED | TRANSFERRED | DONE | SIGNAL
    n_samples: int = 1  # every N: the interval N (samples per channel); signal: 1 (every tick)
    signal_id: int = 0
    emitted: int = 0  # events emitted this run (every N: intervals passed; signal: ticks)
    pending: int = 0  # counted events (every N, signal) emitted and not yet taken
    statuses: collections.deque = dataclasses.field(default_factory=collections.deque)  # done: not yet taken
    done_emitted: bool = False
    closed: bool = False  # unregistered or its task cleared: the stream ends after the pending events

    def take(self) -> list[int]:
        """The pending events' payloads, oldest first (every N: N; done: the status; signal: its id)."""
        if self.kind == DONE:
            out = list(self.statuses)
            self.statuses.clear()
            return out
        k = min(self.pending, _MAX_TAKE)
        self.pending -= k
        return [self.signal_id if self.kind == SIGNAL else self.n_samples] * k


class EventPath:
    """DAQmx's event semantics over a :class:`DeviceModel`'s tasks (module notes)."""

    # -- registration ------------------------------------------------------------------------
    def register_event(self, task: Task, kind: str, n_samples: int = 1, signal_id: int = 0) -> EventRegistration:
        if task.running:
            raise DaqmxStatus(DAQmxErrors.CANNOT_REGISTER_DA_QMX_SOFTWARE_EVENT_WHILE_TASK_IS_RUNNING,
                              task_name=task.name)
        if kind in task.events:
            raise DaqmxStatus(_ALREADY_REGISTERED[kind], task_name=task.name)
        if kind in (ACQUIRED, TRANSFERRED):
            if n_samples <= 0:
                raise DaqmxStatus(DAQmxErrors.EVERY_N_SAMPS_EVENT_INTERVAL_ZERO_NOT_SUPPORTED, task_name=task.name)
            self._check_event_kind(task, kind)
        if kind == SIGNAL:
            if signal_id != Signal.SAMPLE_CLOCK.value:
                raise DaqmxStatus(DAQmxErrors.DA_QMX_SIGNAL_EVENT_TYPE_NOT_SUPPORTED_BY_CHAN_TYPES_OR_DEVICES_IN_TASK,
                                  f"[emulator] only the sample clock's signal event is emulated.\n"
                                  f"Requested signal: {signal_id}", task_name=task.name)
            n_samples = 1
        reg = EventRegistration(kind, n_samples=n_samples, signal_id=signal_id)
        task.events[kind] = reg
        return reg

    def unregister_event(self, task: Task, kind: str) -> None:
        if task.running:
            raise DaqmxStatus(DAQmxErrors.CANNOT_UNREGISTER_DA_QMX_SOFTWARE_EVENT_WHILE_TASK_IS_RUNNING,
                              task_name=task.name)
        reg = task.events.pop(kind, None)
        if reg is not None:
            reg.closed = True
            self.cond.notify_all()

    def _close_events(self, task: Task) -> None:
        """The task is cleared: its registrations end (their streams send what is pending, then finish)."""
        for reg in task.events.values():
            reg.closed = True
        task.events.clear()
        self.cond.notify_all()

    @staticmethod
    def _check_event_kind(task: Task, kind: str) -> None:
        if kind == ACQUIRED and task.kind == "ao":
            raise DaqmxStatus(DAQmxErrors.EVERY_N_SAMPS_ACQ_INTO_BUFFER_NOT_FOR_OUTPUT, task_name=task.name)
        if kind == TRANSFERRED and task.kind == "ai":
            raise DaqmxStatus(DAQmxErrors.EVERY_N_SAMPS_TRANSFERRED_FROM_BUFFER_NOT_FOR_INPUT, task_name=task.name)

    def _check_events_at_start(self, task: Task) -> None:
        """What DAQmx checks when a task with registered events starts (before anything runs)."""
        for kind, reg in task.events.items():
            if kind not in (ACQUIRED, TRANSFERRED):
                continue
            self._check_event_kind(task, kind)
            if not task.hw_timed:
                raise DaqmxStatus(DAQmxErrors.EVERY_N_SAMPLES_EVENT_NOT_SUPPORTED_FOR_NON_BUFFERED_TASKS,
                                  task_name=task.name)
            # The AI buffer is a DMA ring: DAQmx wants the interval to divide it.
            if kind == ACQUIRED and task.continuous and task.ai_capacity() % reg.n_samples:
                raise DaqmxStatus(DAQmxErrors.BUFFER_SIZE_NOT_MULTIPLE_OF_EVERY_N_SAMPS_EVENT_INTERVAL_WHEN_DMA,
                                  f"Buffer Size: {task.ai_capacity()}\nEvery N Samples Event Interval: "
                                  f"{reg.n_samples}", task_name=task.name)

    def _reset_events(self, task: Task) -> None:
        """A new run: counting starts again from its first sample."""
        for reg in task.events.values():
            reg.emitted = 0
            reg.done_emitted = False

    # -- emission ------------------------------------------------------------------------------
    def _task_counts(self, task: Task) -> tuple[int, int]:
        """(ticks of the task's sample clock so far this run, samples transferred from its buffer)."""
        if task.kind == "ai":
            return task.acquired, 0
        eng = task.engine
        if eng is None:
            return 0, 0
        limit = math.inf if eng.finite_n is None else eng.finite_n
        if not eng.regen:
            limit = min(limit, eng.written)
        return eng.generated, int(min(eng.generated + task.devices[0].spec.ao_onboard_buf, limit))

    def _emit_events(self, task: Task) -> None:
        if not task.running or not task.events:
            return
        ticks, transferred = self._task_counts(task)
        emitted = False
        for kind, reg in task.events.items():
            if kind == DONE:
                if not reg.done_emitted and (task.done or task.error is not None):
                    reg.statuses.append(task.error.code if task.error is not None else 0)
                    reg.done_emitted = emitted = True
                continue
            count = transferred if kind == TRANSFERRED else ticks
            total = count // reg.n_samples
            if total > reg.emitted:
                reg.pending += total - reg.emitted
                reg.emitted = total
                emitted = True
        if emitted:
            self.cond.notify_all()

    def _emit_all_events(self) -> None:
        for task in self.sessions.values():
            if task.events:
                self._emit_events(task)

    def event_wait(self, task: Task, reg: EventRegistration) -> float:
        """Wall seconds until ``reg``'s next event can be emitted by the clock alone (inf: only a call makes it)."""
        if not task.running or reg.closed:
            return math.inf
        if reg.kind == DONE:
            if task.continuous or reg.done_emitted:
                return math.inf  # an error is emitted by the call (or the advance) that finds it
            need = task.samps_per_chan
        else:
            need = (reg.emitted + 1) * reg.n_samples
        if task.kind == "ai":
            return self._samples_wait(task, max(1, need - task.acquired))
        eng = task.engine
        if eng is None or not eng.active:
            return math.inf
        if reg.kind == TRANSFERRED:
            need -= task.devices[0].spec.ao_onboard_buf
        return self.clock.wall_until(eng.t0 + max(need, eng.generated + 1) / eng.rate)
