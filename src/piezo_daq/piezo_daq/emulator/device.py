"""The emulated DAQ cards' model: devices, tasks and the shared clock, with DAQmx semantics (pure).

Numpy and nidaqmx's constants, no gRPC, no rclpy. :class:`DeviceModel` holds the devices, the tasks
(sessions) and the shared sample clock, and does what a DAQmx driver does with them: channels,
timing, triggers, start/stop, buffered writes and reads with DAQmx's blocking and error semantics.
:mod:`piezo_daq.emulator.server` puts it behind NI's gRPC protocol; tests can drive it directly.

Time
    All devices share one time base. ``clock="wall"``: device time follows ``time.monotonic()``
    times ``time_scale`` (``time_scale > 1`` runs faster than real time). ``clock="paced"``: the
    sample clock runs only on data, as fast as it is written: every written AO sample is generated at
    once (an output FIFO that never underflows), so a batch experiment is deterministic however fast
    or slow its host is. Nothing runs in the background: every call first *advances* the devices to
    "now" (generates the due AO ticks, feeds them through the backend, appends the AI samples). This
    is exact to the tick and costs nothing while idle.

Tick convention
    AO sample ``n`` and AI sample ``n`` are the same clock tick. A :class:`Backend` receives AO volts
    for ticks ``[k, k+n)`` and returns AI volts for the same ticks; AI at tick ``n`` may depend on AO
    samples up to ``n-1`` only (the ADC samples the plant while output ``n`` is being updated).

Regeneration
    Allowed by default, as in DAQmx, for finite and continuous generation: the buffer (the samples
    written before the start, up to the buffer size) is generated over and over; a finite task stops
    after its samples per channel. A write to the running task waits, as DAQmx's does, until the
    samples it replaces have been generated once, then replaces them (the new values go out on the
    next pass). After a stop, a restart without a new write generates the same buffer again; a write
    after the stop replaces it.

Onboard FIFO
    With regeneration off, the card moves written samples from the host buffer into its onboard
    FIFO (``DeviceSpec.ao_onboard_buf``, 8191 samples on a PCIe-6361) as soon as there is room, at
    the start as while it runs: a write may put as much as the host buffer's space plus the FIFO's
    without waiting, and ``SpaceAvail`` counts the host buffer only. NI's non-regenerating example
    (one 1000-sample buffer, a write of 1000 per loop) is sustained by exactly this.

Underflow
    With regeneration off, a generation whose host buffer and FIFO are both empty stops at the last
    written sample (the output holds it) with DAQmx error -200290, reported on the next write, read
    of the AO task, or ``IsTaskDone``, until the task is stopped; an AI task on the AO clock then
    gets no more samples.

Triggers
    Digital edge start triggers (PFI lines, the AO and AI start triggers, retriggerable finite AI)
    and the reference trigger of finite AI: :mod:`~piezo_daq.emulator.triggers`, which also says
    where a PFI edge comes from in an emulator (``fire_pfi``, or ``pfi_periods``).

Modules
    :mod:`~piezo_daq.emulator.spec` (the card's description, backends), :mod:`~piezo_daq.emulator.clock`
    (device time), :mod:`~piezo_daq.emulator.tasks` (channels, devices, tasks),
    :mod:`~piezo_daq.emulator.ao_path`, :mod:`~piezo_daq.emulator.ai_path`,
    :mod:`~piezo_daq.emulator.events` (DAQmx events), :mod:`~piezo_daq.emulator.triggers` and
    :mod:`~piezo_daq.emulator.digital` (digital I/O) (mixed into :class:`DeviceModel`).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence

from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string

from piezo_daq.emulator.ai_path import AIPath
from piezo_daq.emulator.ao_path import AOPath
from piezo_daq.emulator.clock import DeviceTime
from piezo_daq.emulator.digital import DigitalPath
from piezo_daq.emulator.errors import ClientGone, DaqmxStatus
from piezo_daq.emulator.events import EventPath
from piezo_daq.emulator.spec import Backend, DeviceSpec, LoopbackBackend
from piezo_daq.emulator.tasks import Device, Task, norm_name
from piezo_daq.emulator.triggers import TriggerPath

__all__ = ["DeviceModel"]


class DeviceModel(AOPath, AIPath, EventPath, TriggerPath, DigitalPath):
    """Devices, tasks and the shared clock, with DAQmx semantics (module notes).

    Every public method takes :attr:`lock` itself where needed; the gRPC server runs each call
    under it (:attr:`cond` waits release it), so calls are atomic with respect to each other.

    Parameters
    ----------
    devices : sequence of DeviceSpec
        The cards.
    backends : mapping, optional
        ``{device name: Backend}``; a device without one gets a :class:`LoopbackBackend`.
    time_scale : float
        Device seconds per wall second (``clock="wall"``).
    clock : {'wall', 'paced'}
        Wall-time sample clock, or one paced by the data (module notes).
    driver_version : tuple of int
        What the version attributes answer (nidaqmx checks it at start).
    pfi_periods : mapping, optional
        ``{"Dev1/PFI0": period_s}``: a square wave on a PFI line, whose edges fire the start triggers
        armed on it (:mod:`~piezo_daq.emulator.triggers`); nothing else drives an emulated PFI line
        but :meth:`fire_pfi`.

    """

    def __init__(self, devices: Sequence[DeviceSpec] = (DeviceSpec(),), *,
                 backends: Mapping[str, Backend] | None = None, time_scale: float = 1.0, clock: str = "wall",
                 driver_version: tuple[int, int, int] = (25, 5, 0), pfi_periods: Mapping[str, float] | None = None):
        self.driver_version = driver_version
        self.pfi_periods = {norm_name(k): float(v) for k, v in (pfi_periods or {}).items()}
        if any(not v > 0 for v in self.pfi_periods.values()):
            raise ValueError(f"PFI periods must be > 0 s, got {pfi_periods}")
        self.clock = DeviceTime(time_scale, clock)
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self.devices: dict[str, Device] = {}
        for spec in devices:
            backend = (backends or {}).get(spec.name) or LoopbackBackend(spec.n_ao, spec.n_ai)
            self.devices[norm_name(spec.name)] = Device(spec, backend)
        self.sessions: dict[str, Task] = {}
        self._session_ids = itertools.count(1)
        self.underflows = 0

    # ------------------------------------------------------------------ lookups
    def device(self, name: str) -> Device:
        dev = self.devices.get(norm_name(name))
        if dev is None:
            raise DaqmxStatus(DAQmxErrors.INVALID_DEVICE_ID, f"Device Specified: {name}")
        return dev

    def task(self, session_name: str) -> Task:
        task = self.sessions.get(session_name)
        if task is None:
            raise DaqmxStatus(DAQmxErrors.INVALID_TASK, f"Session Name: {session_name!r}")
        return task

    def resolve_physical(self, physical: str, kind: str) -> list[tuple[Device, int, str]]:
        out = []
        names = unflatten_channel_string(physical)
        if not names:
            raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST, f"Physical Channel: {physical!r}")
        for name in names:
            dev_name, sep, chan = name.strip().lstrip("/").partition("/")
            dev = self.device(dev_name)
            if not sep:
                raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST,
                                  f"Device: {dev.spec.name}\nPhysical Channel: {name!r}")
            wanted = norm_name(f"{dev.spec.name}/{chan}")
            phys = dev.physical(kind)
            match = [i for i, p in enumerate(phys) if norm_name(p) == wanted]
            if not match:
                raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST,
                                  f"Device: {dev.spec.name}\nPhysical Channel: {chan}\n"
                                  f"Channels available on this device for this operation: {', '.join(phys)}")
            out.append((dev, match[0], phys[match[0]]))
        return out

    def physical_channel(self, name: str) -> tuple[Device, str, int]:
        dev_name, _, chan = name.strip().lstrip("/").partition("/")
        dev = self.device(dev_name)
        for kind in ("ao", "ai"):
            for i, p in enumerate(dev.physical(kind)):
                if norm_name(p) == norm_name(name):
                    return dev, kind, i
        raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST,
                          f"Device: {dev.spec.name}\nPhysical Channel: {chan}")

    def coerce_rate(self, spec: DeviceSpec, rate: float) -> float:
        """The rate the card makes of a requested one: its timebase over the nearest integer divisor."""
        if not spec.timebase_hz:
            return float(rate)
        return spec.timebase_hz / max(1, round(spec.timebase_hz / rate))

    # ------------------------------------------------------------------ sessions
    def create_task(self, session_name: str) -> tuple[str, bool]:
        """Create (or find) a task; returns (session name, created)."""
        if session_name in self.sessions:
            return session_name, False
        if session_name:
            session, task_name = session_name, session_name
        else:
            session, task_name = f"emu-session-{next(self._session_ids)}", f"_unnamedTask<{next(Task._unnamed)}>"
        if any(norm_name(t.name) == norm_name(task_name) for t in self.sessions.values()):
            raise DaqmxStatus(DAQmxErrors.DUPLICATE_TASK, f"Task Name: {task_name}")
        self.sessions[session] = Task(session, task_name)
        return session, True

    def clear_task(self, task: Task) -> None:
        self.stop_task(task)
        self._close_events(task)
        self.sessions.pop(task.session, None)

    def reset(self) -> None:
        """Clear every task (like NI's SessionUtilities.ResetServer)."""
        with self.cond:
            for task in list(self.sessions.values()):
                self.stop_task(task)
                self._close_events(task)
            self.sessions.clear()
            self.cond.notify_all()

    # ------------------------------------------------------------------ time advance
    def advance(self) -> None:
        """Generate / acquire every tick that elapsed up to now (lock held)."""
        now = self.clock.now()
        for dev in self.devices.values():
            self._advance_device(dev, now)
        self._advance_digital()  # hardware-timed DI counts the ticks of its clock (emulator.digital)
        self._emit_all_events()

    def _advance_device(self, dev: Device, now: float) -> None:
        self._fire_due_triggers(dev, now)
        eng = dev.ao_engine
        if eng is not None and eng.active and not eng.armed:
            if self.clock.paced:
                # The clock runs on data: everything written is generated now (never an underflow).
                target = eng.generated if self.clock.frozen else eng.written
                if eng.finite_n is not None:
                    target = min(target, eng.finite_n)
            else:
                target = eng.due(now)
            n = target - eng.generated
            if n > 0:
                ok, underflow = n, False
                if not eng.regen:
                    avail = eng.written - eng.generated
                    if n > avail:
                        ok, underflow = avail, True
                if ok > 0:
                    self._run_ticks(dev, eng, eng.take(ok))
                if underflow:
                    self._underflow(eng, DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES, "buffer ran empty")
            if eng.active and eng.finite_n is not None and eng.generated >= eng.finite_n:
                eng.active = False
                eng.task.done = True
        self._unlock_ai(dev)
        ai = dev.ai_task
        if (ai is not None and ai.running and ai.ai_clock == "own" and not ai.acq_stopped and ai.hw_timed
                and not ai.armed and not self.clock.paced):
            due = max(0, int(math.floor((now - ai.own_t0) * ai.actual_rate + 1e-9)))
            due = int(min(due, ai.acquisition_end()))
            self._acquire_own(dev, ai, due - ai.acquired)

    # ------------------------------------------------------------------ task operations
    def check_not_running(self, task: Task) -> None:
        if task.running:
            raise DaqmxStatus(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING, task_name=task.name)

    def start_for_read(self, task: Task) -> None:
        """A read of a task not running starts it, as DAQmx does, unless its auto-start is off (the card's error)."""
        if not task.running:
            if not task.read_auto_start:
                raise DaqmxStatus(DAQmxErrors.CANNOT_READ_WHEN_AUTO_START_FALSE_AND_TASK_NOT_RUNNING_OR_COMMITTED,
                                  samps_read=0, task_name=task.name)
            self.start_task(task)

    def start_task(self, task: Task) -> None:
        if task.running:
            return
        if not task.channels:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT, "Task contains no channels.",
                              task_name=task.name)
        if len(task.devices) != 1:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] multi-device tasks are not emulated.", task_name=task.name)
        dev = task.devices[0]
        self.advance()
        self._check_events_at_start(task)
        if task.kind == "ao":
            self._start_ao(task, dev)
        elif task.kind in ("di", "do"):
            self._start_digital(task, dev)
        else:
            self._start_ai(task, dev)
        task.running = True
        task.done = False
        task.error = None
        self._reset_events(task)
        self._emit_events(task)  # an AO task's first FIFO-full is transferred at the start
        self.cond.notify_all()

    def stop_task(self, task: Task) -> None:
        self.advance()
        self._stop_digital(task)  # a hardware-timed DO task's lines hold its last sample (emulator.digital)
        if task.engine is not None and task.engine.regen:
            task.regen_buffer = task.engine.buffer()
        for dev in task.devices:
            if dev.ao_engine is not None and dev.ao_engine.task is task:
                dev.ao_engine.active = False
                dev.ao_engine = None
            if dev.ai_task is task:
                dev.ai_task = None
        task.engine = None
        task.pending = []
        task.running = False
        task.error = None
        task.ai_buf = None
        task.first_tick = None
        task.armed, task.trig_at, task.locked, task.trig_line = False, None, False, ""
        task.ref_line, task.ref_at, task.ref_end = "", None, None
        self.cond.notify_all()

    # ------------------------------------------------------------------ write / read
    def wait_until_done(self, task: Task, time_to_wait: float, is_active: Callable[[], bool] | None = None) -> None:
        deadline = math.inf if time_to_wait < 0 else time.monotonic() + time_to_wait
        while True:
            self.advance()
            if task.error is not None:
                raise task.error
            if not task.running or task.done:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DaqmxStatus(DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE, task_name=task.name)
            if is_active is not None and not is_active():
                raise ClientGone("client cancelled")
            self.cond.wait(min(remaining, 0.05))

    # ------------------------------------------------------------------ fault injection / introspection
    def freeze_clock(self) -> None:
        """Stop the sample clock (a lost external clock): no ticks; writes fill the FIFO, reads time out."""
        with self.cond:
            self.advance()
            self.clock.freeze()
            self.cond.notify_all()

    def resume_clock(self) -> None:
        with self.cond:
            self.clock.resume()
            self.cond.notify_all()

    def set_time_scale(self, scale: float) -> None:
        with self.cond:
            self.advance()
            self.clock.set_scale(scale)
            self.cond.notify_all()
