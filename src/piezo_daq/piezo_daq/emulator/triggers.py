"""Digital edge triggers of the emulated cards: start (PFI lines, the AO and AI start triggers) and reference.

Mixed into :class:`~piezo_daq.emulator.device.DeviceModel` (its lock, clock and devices); pure (numpy
and nidaqmx's constants). What a PCIe-6361 has, and what the emulator makes of it:

- ``CfgDigEdgeStartTrig`` on a hardware-timed AO or AI task, rising or falling edge, from the card's
  ``PFI0`` .. ``PFI15``, and from the other engine's start trigger: ``/Dev1/ai/StartTrigger`` for an
  AO task, ``/Dev1/ao/StartTrigger`` for an AI task (with or without the device prefix). Any other
  source is -89120 at the start, as a route the card cannot make. ``DisableStartTrig`` removes it.
- A task started with a trigger is *armed*: it runs (``IsTaskDone`` is False, an AO task's writes
  fill its buffer and onboard FIFO) but its sample clock waits for the edge. A read waits and times
  out with -200284 and no samples, as on a card with nothing wired to the line.
- The internal start triggers fire when their task's sample clock starts (at its start, or at its
  own trigger): an AI task started by ``/Dev1/ao/StartTrigger``, or an AO task by
  ``/Dev1/ai/StartTrigger``, takes its sample 0 on the same tick as the other task's sample 0.
- Nothing is wired to an emulated connector, so a PFI edge comes from one of two places, both
  deliberate: :meth:`TriggerPath.fire_pfi` (the control service's ``fire_pfi``: an edge now, as a
  test or a push button gives), or the model's ``pfi_periods`` option (a square wave on a line:
  rising edges at ``k * period`` of device time, falling ones half a period later; an unmodified
  program that waits for an external edge then runs). Without either, an armed task waits for ever,
  as on a card with nothing connected: that is the honest answer, not an invented edge.
- AI on its own sample clock while an AO generation runs: the emulated plant is stepped by the AO
  ticks, so AI can only take samples at those ticks. When both clocks run at the same rate and start
  on the same tick (one started by the other's start trigger, or both by one edge), they are one
  timebase with one divisor started together, and the AI samples are those ticks exactly. Any other
  combination is not emulated: an error naming it, never samples from a plant that was not stepped.
  When that AO generation ends (stop, underflow, finite end) the AI runs on by its own clock.
- AI on the AO sample clock with a PFI start trigger: its sample 0 is the AO tick under way at the
  edge (with no AO generation running yet: the AO's first tick).
- Retriggerable start trigger (``StartTrig.Retriggerable``), finite AI on its own clock: each edge
  acquires one record of samples per channel into a buffer read as a continuous one; edges during a
  record are ignored (as on a card), then the task waits for the next; it is never done by itself.
  Other tasks with it: -200452 (not emulated).
- Reference trigger (``CfgDigEdgeRefTrig``, finite AI only, from a PFI line): after its start (and
  start trigger) the task fills its buffer (samples per channel) as a ring; an edge counts once the
  pretrigger samples are in (DAQmx ignores earlier ones); the sample under way at the edge is the
  first post-trigger sample, and the task is done ``samples per channel - pretrigger samples`` after
  it. A read returns the samples from the first pretrigger sample on, and waits (nothing available)
  until the edge. Continuous tasks get -200358; fewer than 2 post-trigger samples -200213.
"""

from __future__ import annotations

import math
import re

from nidaqmx.constants import Edge, TriggerType
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.tasks import Device, Task, norm_name

__all__ = ["TriggerPath"]

_PFI = re.compile(r"pfi(\d+)")
_N_PFI = 16  # PFI0 .. PFI15 on a PCIe-6361


class TriggerPath:
    """DAQmx's digital edge start triggers over a :class:`DeviceModel`'s devices and tasks (module notes)."""

    pfi_periods: dict[str, float]  # {"dev1/pfi0": period_s}: a square wave on the line (set by DeviceModel)

    # -- configuration, checked at the start ----------------------------------------------------------
    def _trigger_line(self, task: Task, dev: Device) -> str | None:
        """The start trigger's source as ``pfi<n>``, ``ai/starttrigger`` or ``ao/starttrigger``; None: none."""
        if task.trig_type == TriggerType.NONE.value or not task.hw_timed:
            return None
        if task.trig_type != TriggerType.DIGITAL_EDGE.value:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"[emulator] start trigger type {task.trig_type} is not emulated (digital edge only).",
                              task_name=task.name)
        src = norm_name(task.trig_src)
        prefix = norm_name(dev.spec.name) + "/"
        line = src[len(prefix):] if src.startswith(prefix) else src
        if task.retriggerable and (task.kind != "ai" or task.continuous or task.ai_clock != "own"):
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "Property: StartTrig.Retriggerable\n[emulator] emulated for finite AI on its own "
                              "sample clock only.", task_name=task.name)
        other = "ai/starttrigger" if task.kind == "ao" else "ao/starttrigger"
        pfi = _PFI.fullmatch(line)
        if line == other or (pfi is not None and int(pfi.group(1)) < _N_PFI):
            return line
        raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                          f"Property: DigEdge.StartTrig.Src\nSource Device: {dev.spec.name}\n"
                          f"Source Terminal: {task.trig_src}\n[emulator] a {task.kind.upper()} task's start trigger "
                          f"can come from /{dev.spec.name}/PFI0 .. PFI{_N_PFI - 1} or /{dev.spec.name}/{other}.",
                          task_name=task.name)

    def _pfi_line(self, task: Task, dev: Device, src: str, prop: str) -> str:
        name = norm_name(src)
        prefix = norm_name(dev.spec.name) + "/"
        line = name[len(prefix):] if name.startswith(prefix) else name
        pfi = _PFI.fullmatch(line)
        if pfi is None or int(pfi.group(1)) >= _N_PFI:
            raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                              f"Property: {prop}\nSource Device: {dev.spec.name}\nSource Terminal: {src}\n"
                              f"[emulator] use /{dev.spec.name}/PFI0 .. PFI{_N_PFI - 1}.", task_name=task.name)
        return line

    def _ref_trigger_line(self, task: Task, dev: Device) -> str:
        """The reference trigger's PFI line (``pfi<n>``), checked as DAQmx checks it at the start; "": none."""
        if task.ref_type == TriggerType.NONE.value:
            return ""
        if task.kind != "ai" or not task.hw_timed:
            raise DaqmxStatus(DAQmxErrors.REF_TRIG_TYPE_NOT_SUPPORTED_GIVEN_TIMING_TYPE, task_name=task.name)
        if task.continuous:
            raise DaqmxStatus(DAQmxErrors.REF_TRIG_WHEN_CONTINUOUS, task_name=task.name)
        if task.ref_type != TriggerType.DIGITAL_EDGE.value:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"[emulator] reference trigger type {task.ref_type} is not emulated (digital edge only).",
                              task_name=task.name)
        if task.pretrig + 2 > task.samps_per_chan:  # an X Series card needs 2 post-trigger samples
            raise DaqmxStatus(DAQmxErrors.TOO_MANY_PRETRIG_PLUS_MIN_POST_TRIG_SAMPS,
                              f"Pretrigger Samples: {task.pretrig}\nMinimum Posttrigger Samples: 2\n"
                              f"Samples per Channel: {task.samps_per_chan}", task_name=task.name)
        return self._pfi_line(task, dev, task.ref_src, "DigEdge.RefTrig.Src")

    def _ref_clock(self, ai: Task, dev: Device) -> tuple[float, float] | None:
        """(device time of AI sample 0, its rate) once the AI's sample clock runs; None before."""
        if ai.armed:
            return None
        if ai.ai_clock == "own":
            return ai.own_t0, ai.actual_rate
        eng = dev.ao_engine
        if eng is None or eng.armed or ai.first_tick is None:
            return None
        return eng.t0 + ai.first_tick / eng.rate, eng.rate

    def _due_ref(self, ai: Task, dev: Device, now: float) -> None:
        """A periodic PFI edge on the reference trigger's line, once the pretrigger samples are in."""
        clock = self._ref_clock(ai, dev) if (ai.ref_line and ai.ref_end is None) else None
        if clock is None:
            return
        t0, rate = clock
        if ai.ref_at is None:
            ai.ref_at = self._next_periodic_edge(dev, ai.ref_line, ai.ref_edge, t0 + ai.pretrig / rate)
        if ai.ref_at is not None and ai.ref_at <= now:
            self._fire_ref(ai, t0, rate, ai.ref_at)

    @staticmethod
    def _fire_ref(ai: Task, t0: float, rate: float, t_dev: float) -> bool:
        ref = int(math.floor((t_dev - t0) * rate + 1e-9))  # the first post-trigger sample
        if ref < ai.pretrig:
            return False  # before the pretrigger samples are in: DAQmx ignores the edge
        ai.ref_end = ref + ai.samps_per_chan - ai.pretrig
        ai.read_pos = ref - ai.pretrig  # reads start at the first pretrigger sample
        return True

    def _arm(self, task: Task, dev: Device, line: str) -> None:
        """The task started with a start trigger: its clock waits for the edge (the next periodic one, if any)."""
        task.armed = True
        task.trig_line = line
        task.trig_at = self._next_periodic_edge(dev, line, task.trig_edge, self.clock.now())

    def _rearm(self, ai: Task) -> None:
        """A retriggerable record is in: the clock waits for the next edge after it."""
        ai.armed = True
        ai.trig_at = self._next_periodic_edge(ai.devices[0], ai.trig_line, ai.trig_edge,
                                              ai.own_t0 + ai.acquired / ai.actual_rate)

    def _next_periodic_edge(self, dev: Device, line: str, edge: int, after: float) -> float | None:
        period = self.pfi_periods.get(f"{norm_name(dev.spec.name)}/{line}")
        if not period:
            return None
        phase = 0.0 if edge == Edge.RISING.value else 0.5  # rising at k * period, falling half a period later
        k = math.floor(after / period - phase) + 1
        return (k + phase) * period

    # -- firing -------------------------------------------------------------------------------------------
    def _fire(self, task: Task, dev: Device, t_dev: float) -> None:
        """The task's start trigger came at device time ``t_dev``: its sample clock starts there."""
        task.armed = False
        task.trig_at = None
        if task.kind == "ao":
            self._ao_clock_starts(task, dev, t_dev)
        else:
            self._ai_clock_starts(task, dev, t_dev, raising=False)

    def _fire_due_triggers(self, dev: Device, now: float) -> None:
        """Periodic PFI edges up to ``now`` (before the ticks up to ``now`` are generated)."""
        for task in (dev.ao_engine.task if dev.ao_engine is not None else None, dev.ai_task):
            if task is not None and task.armed and task.trig_at is not None and task.trig_at <= now:
                self._fire(task, dev, task.trig_at)
        if dev.ai_task is not None:
            self._due_ref(dev.ai_task, dev, now)

    def fire_pfi(self, line: str = "PFI0", edge: str = "rising", device: str = "Dev1") -> int:
        """An edge on a PFI line now (``edge``: 'rising' or 'falling'); returns how many triggers it fired."""
        edges = {"rising": Edge.RISING.value, "falling": Edge.FALLING.value}
        if edge not in edges:
            raise ValueError(f"edge must be 'rising' or 'falling', got {edge!r}")
        with self.cond:
            self.advance()
            dev = self.device(device)
            name = norm_name(line)
            name = name.split("/", 1)[1] if "/" in name else name
            if _PFI.fullmatch(name) is None or int(name[3:]) >= _N_PFI:
                raise ValueError(f"{line!r} is not a PFI line of {dev.spec.name} (PFI0 .. PFI{_N_PFI - 1})")
            now = self.clock.now()
            started = 0
            for task in (dev.ao_engine.task if dev.ao_engine is not None else None, dev.ai_task):
                if task is not None and task.armed and task.trig_line == name and task.trig_edge == edges[edge]:
                    self._fire(task, dev, now)
                    started += 1
            ai = dev.ai_task
            clock = self._ref_clock(ai, dev) if ai is not None and ai.ref_line and ai.ref_end is None else None
            if clock is not None and ai.ref_line == name and ai.ref_edge == edges[edge]:
                started += self._fire_ref(ai, *clock, now)
            self._emit_all_events()
            self.cond.notify_all()
            return started

    # -- what starts with a sample clock ------------------------------------------------------------------
    def _ao_clock_starts(self, task: Task, dev: Device, t_dev: float) -> None:
        eng = task.engine
        eng.t0 = t_dev
        eng.armed = False
        ai = dev.ai_task
        if ai is None or ai.acq_stopped:
            return
        if ai.armed and ai.trig_line == "ao/starttrigger":
            self._fire(ai, dev, t_dev)  # the AO start trigger starts the AI on the same tick
        elif not ai.armed and ai.ai_clock == "ao" and ai.first_tick is None:
            ai.first_tick = 0  # AI on the AO sample clock waited for its first edge
        self._lock_ai(ai, dev, raising=False)

    def _ai_clock_starts(self, task: Task, dev: Device, t_dev: float, raising: bool) -> None:
        eng = dev.ao_engine
        if task.ai_clock == "ao":
            if eng is not None and eng.active and not eng.armed:  # the AO tick under way at t_dev
                task.first_tick = max(eng.generated, math.floor((t_dev - eng.t0) * eng.rate + 1e-9))
            return  # else: the AO's first sample clock edge starts it (_ao_clock_starts)
        task.own_t0 = t_dev - task.acquired / task.actual_rate  # a retriggered record continues the count
        task.record_end = task.acquired + task.samps_per_chan
        if eng is not None and eng.armed and eng.task.trig_line == "ai/starttrigger":
            self._fire(eng.task, dev, t_dev)  # the AI start trigger starts the AO on the same tick
        self._lock_ai(task, dev, raising)

    def _lock_ai(self, ai: Task, dev: Device, raising: bool) -> None:
        """AI on its own clock with an AO generation running: its samples are the AO ticks, or an error."""
        eng = dev.ao_engine
        if (not ai.hw_timed or ai.ai_clock != "own" or ai.armed or eng is None or not eng.active or eng.armed):
            return
        k = (ai.own_t0 - eng.t0) * eng.rate
        if abs(ai.actual_rate - eng.rate) <= 1e-9 * eng.rate and abs(k - round(k)) < 1e-6 and round(k) >= eng.generated:
            ai.ai_clock = "ao"
            ai.locked = True
            ai.first_tick = int(round(k))
            return
        err = DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                          f"[emulator] AI on its own sample clock ({ai.actual_rate:g} S/s) while AO generates "
                          f"({eng.rate:g} S/s) is emulated only at the same rate and started on the same tick (one "
                          f"task started by the other's start trigger, or both by one edge); otherwise clock AI from "
                          f"'/{dev.spec.name}/ao/SampleClock'.", task_name=ai.name)
        if raising:
            raise err
        ai.error = err
        ai.acq_stopped = True

    def _unlock_ai(self, dev: Device) -> None:
        """A locked AI's AO generation ended: the AI runs on by its own clock (sample 0 stays where it was)."""
        ai = dev.ai_task
        eng = dev.ao_engine
        if ai is not None and ai.locked and (eng is None or not eng.active):
            ai.ai_clock = "own"
            ai.locked = False
