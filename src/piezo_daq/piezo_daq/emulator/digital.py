"""The emulator's digital I/O: DI and DO channels on a PCIe-6361's ports, on-demand and hardware-timed DI.

Mixed into :class:`~piezo_daq.emulator.device.DeviceModel` (its lock, clock and ``advance`` are used
here) as :class:`DigitalPath`; the RPCs are in :mod:`~piezo_daq.emulator.digital_rpcs`. Pure (numpy and
nidaqmx's constants).

Lines
    NI's specification of the PCIe-6361: port0 has 32 lines (P0.0 .. P0.31), hardware-timed (correlated
    DIO) up to 10 MHz; port1 and port2 have 8 lines each (PFI0 .. PFI15 share them) and are static
    (on-demand only). A sample clock on a task with a port1 or port2 line gets -200077 at the start, as
    DAQmx verifies timing when a task is committed.

What an input line reads
    Nothing is wired to an emulated connector. A line that a DO task of the same card has driven reads
    back the driven level (a card's DI reads the level on its own pins, driven ones included). Any
    other line reads the level :meth:`DigitalPath.set_input_lines` gave it (the control service's
    ``set_di_lines``; a test's signal generator), else low: X Series lines have weak pull-down
    resistors, so an unconnected input reads 0 there too. Levels are logged with their device time,
    so a hardware-timed DI sample reads the level at its own sample clock tick.

Hardware-timed DI (port0)
    Clocked by its own DI sample clock (source '' or OnboardClock), by ``/Dev1/ai/SampleClock`` or
    ``/Dev1/ao/SampleClock``. On another subsystem's clock, DI sample ``k`` is that task's sample
    ``base + k``, where ``base`` is the other task's sample count when the DI task starts (0 when DI
    starts first, as NI's ``cont_ai_di_acq`` does: then both begin on the AI's first tick). Finite tasks
    stop after their samples per channel; a continuous one whose buffer is full of unread samples
    stops with -200279, as AI does.

Hardware-timed DO (port0)
    On the same clocks as DI. The samples written before the start are the buffer, regenerated (DAQmx's
    default): output sample ``k`` is buffer sample ``k mod n`` from tick ``k`` on; a finite task is done
    after its samples per channel and its lines then hold the last sample, as they do after a stop.
    Not emulated (an error naming it): regeneration off, and writes to a running task. Nor are start
    or reference triggers on DI/DO tasks: started first, a DI/DO task on another task's clock begins
    on that clock's first tick anyway, which is how NI's examples share a clock.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
from nidaqmx.constants import ChannelType, LineGrouping, OverwriteMode, RegenerationMode, TriggerType
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import flatten_channel_string, unflatten_channel_string

from piezo_daq.emulator.errors import ClientGone, DaqmxStatus
from piezo_daq.emulator.tasks import Channel, Device, Task, assigned_channel_names, norm_name

__all__ = ["DI_MAX_RATE", "PORT_LINES", "DigitalChannel", "DigitalPath", "DigitalRun", "di_lines", "di_ports"]

PORT_LINES = (32, 8, 8)  # PCIe-6361: port0 P0.0 .. P0.31, port1 P1.0 .. P1.7, port2 P2.0 .. P2.7
HW_TIMED_PORTS = (0,)  # correlated (hardware-timed) DIO on port0 only
DI_MAX_RATE = 10e6  # S/s, port0 hardware-timed DI and DO


def di_ports(device: str) -> list[str]:
    return [f"{device}/port{p}" for p in range(len(PORT_LINES))]


def di_lines(device: str) -> list[str]:
    return [f"{device}/port{p}/line{i}" for p, n in enumerate(PORT_LINES) for i in range(n)]


@dataclasses.dataclass
class DigitalChannel(Channel):
    """A DI or DO virtual channel: one line, or several lines of one or more ports read as one word."""

    lines: tuple[tuple[int, int], ...] = ()  # (port, line), bit i of the channel's word is lines[i]

    @property
    def chan_type(self) -> int:
        return (ChannelType.DIGITAL_INPUT if self.kind == "di" else ChannelType.DIGITAL_OUTPUT).value


@dataclasses.dataclass
class DigitalRun:
    """A running hardware-timed DI task's clock: ``source`` 'own', 'ai' or 'ao', and its sample ``base``."""

    source: str
    base: int | None = None  # the other task's sample count at DI sample 0 (None: its clock has not started)
    clock_task: Task | None = None  # the AI task whose samples DI's are
    t0: float = 0.0  # own clock: device time of sample 0
    buffer: np.ndarray | None = None  # hardware-timed DO: the samples it regenerates, (channels, n, lines)


def _parse_lines(dev: Device, item: str) -> list[tuple[int, int]]:
    """``Dev1/port0`` (all its lines) or ``Dev1/port0/line3`` as (port, line) pairs; -200170 otherwise."""
    _, _, rest = item.strip().lstrip("/").partition("/")
    parts = norm_name(rest).split("/")
    port = int(parts[0][4:]) if parts[0].startswith("port") and parts[0][4:].isdigit() else -1
    if 0 <= port < len(PORT_LINES):
        if len(parts) == 1:
            return [(port, i) for i in range(PORT_LINES[port])]
        if len(parts) == 2 and parts[1].startswith("line") and parts[1][4:].isdigit():
            line = int(parts[1][4:])
            if line < PORT_LINES[port]:
                return [(port, line)]
    raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST,
                      f"Device: {dev.spec.name}\nPhysical Channel: {rest}\n"
                      f"Channels available on this device for this operation: {', '.join(di_ports(dev.spec.name))} "
                      f"and their lines (port0: line0:31, port1 and port2: line0:7)")


def _default_name(items: list[str], physical: str) -> str:
    """A channel's default name: its line (one line), else the first and last lines with '...' between them.

    Never a list or a range (``line0:7``): nidaqmx splits a task's channel names at both.
    """
    if "," not in physical and ":" not in physical:
        return physical
    first, last = items[0].strip().lstrip("/"), items[-1].strip().lstrip("/")
    return f"{first}...{last.rsplit('/', 1)[-1]}"


class DigitalPath:
    """DAQmx's digital I/O over a :class:`DeviceModel`'s devices and tasks (module notes)."""

    # -- line levels --------------------------------------------------------------------------------------
    def _levels(self, dev: Device) -> dict:
        """The device's line levels: driven by DO, set from outside, and their log (``times[i]``: ``log[i]`` on)."""
        if dev.dio is None:  # {(port, line): bool} each; the log starts all low at device time 0
            dev.dio = {"driven": {}, "set": {}, "times": [0.0], "log": [{}]}
        return dev.dio

    def _log_levels(self, dev: Device) -> None:
        state = self._levels(dev)
        now = self.clock.now()
        merged = dict(state["set"])
        merged.update(state["driven"])  # a driven line reads its own output
        if state["times"][-1] >= now:
            state["log"][-1] = merged
        else:
            state["times"].append(now)
            state["log"].append(merged)

    def set_input_lines(self, levels: dict[str, bool], device: str = "Dev1") -> None:
        """Levels on input lines, as a signal wired to them gives (``{"port0/line3": True}``); undriven lines only."""
        with self.cond:
            self.advance()
            dev = self.device(device)
            state = self._levels(dev)
            for name, level in levels.items():
                for key in _parse_lines(dev, f"{dev.spec.name}/{name}"):
                    state["set"][key] = bool(level)
            self._log_levels(dev)
            self.cond.notify_all()

    # -- channels -----------------------------------------------------------------------------------------
    def add_digital_channels(self, task: Task, kind: str, lines: str, assign: str, grouping: int) -> None:
        """``CreateDIChan`` / ``CreateDOChan``: one channel per line, or one for all the lines named."""
        self.check_not_running(task)
        if task.kind is not None and task.kind != kind:
            raise DaqmxStatus(DAQmxErrors.MULTI_CHAN_TYPES_IN_TASK, task_name=task.name)
        items = unflatten_channel_string(lines)
        if not items:
            raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST, f"Lines: {lines!r}", task_name=task.name)
        groups: list[tuple[Device, str, list[tuple[int, int]]]] = []
        for item in items:
            dev = self.device(item.strip().lstrip("/").partition("/")[0])
            pairs = _parse_lines(dev, item)
            if grouping == LineGrouping.CHAN_PER_LINE.value:
                groups += [(dev, f"{dev.spec.name}/port{p}/line{i}", [(p, i)]) for p, i in pairs]
            elif groups and groups[0][0] is dev:
                groups[0][2].extend(pairs)
            else:
                groups.append((dev, flatten_channel_string([i.strip().lstrip("/") for i in items]), pairs))
        names = assigned_channel_names(assign, [_default_name(items, phys) for _, phys, _ in groups], task.name)
        for (dev, phys, pairs), name in zip(groups, names, strict=True):
            if any(norm_name(c.name) == norm_name(name) for c in task.channels):
                raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Duplicate channel name {name!r}.",
                                  task_name=task.name)
            task.channels.append(DigitalChannel(name, phys, dev, kind, 0, 0.0, 0.0, lines=tuple(pairs)))

    # -- start and the DI sample clock ----------------------------------------------------------------------
    def _start_digital(self, task: Task, dev: Device) -> None:
        """Start a DI or DO task: on-demand needs nothing; hardware-timed DI binds to its sample clock."""
        task.digital = None
        if not task.hw_timed:
            return
        static = sorted({p for c in task.channels for p, _ in c.lines if p not in HW_TIMED_PORTS})
        if static:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              "Requested value is not a supported value for this property.\nProperty: "
                              f"SampTimingType\nRequested Value: Sample Clock\nYou Can Select: On Demand\n"
                              f"Device: {dev.spec.name}\nPorts without hardware timing: "
                              f"{', '.join(f'port{p}' for p in static)}", task_name=task.name)
        if task.trig_type != TriggerType.NONE.value or task.ref_type != TriggerType.NONE.value:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] start and reference triggers of DI/DO tasks are not emulated; start the "
                              "task before the task whose sample clock it shares.", task_name=task.name)
        if task.kind == "do":
            self._check_do_start(task)
        if task.rate > DI_MAX_RATE * (1 + 1e-9):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Property: SampClk.Rate\nRequested Value: "
                              f"{task.rate}\nMaximum Value: {DI_MAX_RATE}", task_name=task.name)
        d = norm_name(dev.spec.name)
        src = norm_name(task.clk_src)
        sources = {"": "own", "onboardclock": "own", f"{d}/ai/sampleclock": "ai", f"{d}/ao/sampleclock": "ao"}
        if src not in sources:
            raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                              f"[emulator] DI sample clock source {task.clk_src!r} is not emulated; use '' (onboard), "
                              f"'/{dev.spec.name}/ai/SampleClock' or '/{dev.spec.name}/ao/SampleClock'.",
                              task_name=task.name)
        run = DigitalRun(sources[src], t0=self.clock.now(), buffer=task.do_buffer)
        if run.source == "own":
            run.base = 0
        task.digital = run
        task.acquired, task.read_pos, task.done = 0, 0, False
        self._bind_di_clock(task, dev)

    @staticmethod
    def _check_do_start(task: Task) -> None:
        if task.regen_mode != RegenerationMode.ALLOW_REGENERATION.value:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] hardware-timed DO without regeneration is not emulated.", task_name=task.name)
        if task.do_buffer is None:
            raise DaqmxStatus(DAQmxErrors.OUTPUT_BUFFER_EMPTY, task_name=task.name)

    def _stop_digital(self, task: Task) -> None:
        """A hardware-timed DO task stops: its lines hold the last sample it generated."""
        self.advance()
        run = task.digital
        task.digital = None
        if run is None or run.buffer is None or not task.running or task.acquired == 0:
            return
        dev = task.devices[0]
        last = run.buffer[:, (task.acquired - 1) % run.buffer.shape[1]]
        state = self._levels(dev)
        for i, ch in enumerate(task.channels):
            for b, key in enumerate(ch.lines):
                state["driven"][key] = bool(last[i, b])
        self._log_levels(dev)

    def _levels_at(self, dev: Device, times: list[float]) -> list[dict]:
        """The line levels at each device time: the log's, with the running hardware-timed DO tasks' samples."""
        state = self._levels(dev)
        sets = [state["log"][bisect.bisect_right(state["times"], t + 1e-12) - 1] for t in times]
        for task in self.sessions.values():
            run = task.digital
            if run is None or run.buffer is None or not task.running or task.devices[0] is not dev:
                continue
            clock = self._di_clock(task, dev)
            if clock is None:
                continue
            _, t0, rate = clock
            n = run.buffer.shape[1]
            end = math.inf if task.continuous else task.samps_per_chan
            for j, t in enumerate(times):
                k = math.floor((t - t0) * rate + 1e-9)
                if k < 0:
                    continue
                sample = run.buffer[:, min(k, end - 1) % n]
                sets[j] = dict(sets[j])
                sets[j].update({key: bool(sample[i, b]) for i, ch in enumerate(task.channels)
                                for b, key in enumerate(ch.lines)})
        return sets

    def _bind_di_clock(self, task: Task, dev: Device) -> None:
        """DI on another clock: its sample 0 is that clock's next tick (the first, if it has not started)."""
        run = task.digital
        if run.base is not None:
            return
        if run.source == "ai":
            ai = dev.ai_task
            if ai is not None and ai.running and not ai.armed:
                run.clock_task = ai
                run.base = 0 if ai.start_dev >= run.t0 else ai.acquired
        else:
            eng = dev.ao_engine
            if eng is not None and eng.active and not eng.armed:
                run.base = 0 if eng.t0 >= run.t0 else eng.generated

    def _di_clock(self, task: Task, dev: Device) -> tuple[int, float, float] | None:
        """(ticks of the DI's clock since its sample 0, device time of that sample 0, rate); None: not started."""
        run = task.digital
        if run.source == "own":
            now = self.clock.now()
            return max(0, math.floor((now - run.t0) * task.actual_rate + 1e-9)), run.t0, task.actual_rate
        if run.base is None:
            return None
        if run.source == "ai":
            ai = run.clock_task
            if self.sample_utc(ai, 0) is None:
                return None
            rate = self.sample_rate(ai)
            return ai.acquired - run.base, ai.first_sample_dev + run.base / rate, rate
        eng = dev.ao_engine
        if eng is None:
            return None
        return eng.generated - run.base, eng.t0 + run.base / eng.rate, eng.rate

    def _advance_digital(self) -> None:
        """Count the samples every running hardware-timed DI task has acquired (a DO task generated) up to now."""
        for task in self.sessions.values():
            run = task.digital
            if run is None or not task.running or task.error is not None or task.done:
                continue
            dev = task.devices[0]
            self._bind_di_clock(task, dev)
            clock = self._di_clock(task, dev)
            if clock is None:
                continue
            count = max(task.acquired, clock[0])  # a stopped clock keeps its count
            if not task.continuous:
                count = min(count, task.samps_per_chan)
                task.done = count >= task.samps_per_chan
            cap = task.ai_capacity()
            if (task.kind == "di" and task.overwrite == OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value
                    and count - task.read_pos > cap):
                count = task.read_pos + cap
                task.error = DaqmxStatus(DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE,
                                         f"Buffer size (per channel): {cap}", task_name=task.name)
            task.acquired = count

    # -- data -----------------------------------------------------------------------------------------------
    def _words(self, task: Task, chans, level_sets: list[dict]) -> np.ndarray:
        """(channels, samples) line states (bool) per channel line: shape (n_ch, n, max lines)."""
        width = max(len(c.lines) for c in chans)
        out = np.zeros((len(chans), len(level_sets), width), dtype=bool)
        for j, levels in enumerate(level_sets):
            for i, ch in enumerate(chans):
                for b, key in enumerate(ch.lines):
                    out[i, j, b] = levels.get(key, False)
        return out

    def read_digital(self, task: Task, n: int, timeout: float,
                     is_active: Callable[[], bool] | None = None) -> tuple[np.ndarray, int, int]:
        """``n`` samples per channel of line states, shape (channels, k, lines); returns (states, k, status)."""
        if task.kind not in ("di", "do"):
            raise DaqmxStatus(DAQmxErrors.READ_NO_INPUT_CHANS_IN_TASK, samps_read=0, task_name=task.name)
        chans = task.read_chans or task.channels
        dev = task.devices[0]
        if not task.hw_timed or task.kind == "do":
            self.advance()
            return self._words(task, chans, self._levels_at(dev, [self.clock.now()]) * max(1, n)), max(1, n), 0
        self.start_for_read(task)
        self.advance()
        if n < 0:
            n = task.ai_available() if (task.continuous or task.read_all_avail) else task.samps_per_chan - task.read_pos
        deadline = math.inf if timeout < 0 else time.monotonic() + timeout
        while task.error is None and task.ai_available() < n and not task.done:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            if is_active is not None and not is_active():
                raise ClientGone("client cancelled")
            self.cond.wait(min(remaining, 0.01))
            self.advance()
        if task.error is not None:
            raise task.error.with_counts(samps_read=0)
        k = min(n, task.ai_available())
        clock = self._di_clock(task, dev)
        first, t0, rate = task.read_pos, (clock[1] if clock else 0.0), (clock[2] if clock else 1.0)
        sets = self._levels_at(dev, [t0 + (first + j) / rate for j in range(k)])
        task.read_pos += k
        status = 0 if k == n else DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE.value
        return (self._words(task, chans, sets) if k else np.zeros((len(chans), 0, 1), dtype=bool)), k, status

    def write_digital(self, task: Task, states: np.ndarray) -> int:
        """On-demand DO: each channel's lines take the last of the samples, shape (channels, n, lines)."""
        if task.kind != "do":
            raise DaqmxStatus(DAQmxErrors.WRITE_NO_OUTPUT_CHANS_IN_TASK, samps_written=0, task_name=task.name)
        if task.hw_timed:
            if task.running:
                raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                                  "[emulator] writes to a running hardware-timed DO task are not emulated.",
                                  samps_written=0, task_name=task.name)
            task.do_buffer = states.copy() if states.shape[1] else None  # the buffer the start regenerates
            return states.shape[1]
        self.advance()
        dev = task.devices[0]
        state = self._levels(dev)
        n = states.shape[1]
        if n:
            for i, ch in enumerate(task.channels):
                for b, key in enumerate(ch.lines):
                    state["driven"][key] = bool(states[i, -1, b])
            self._log_levels(dev)
            self.cond.notify_all()
        return n
