"""The emulated DAQ cards (pure: numpy and nidaqmx's constants, no gRPC, no rclpy).

:class:`DeviceModel` holds the devices, the tasks (sessions) and the shared sample clock, and does
what a DAQmx driver does with them: channels, timing, triggers, start/stop, buffered writes and
reads with DAQmx's blocking and error semantics. :mod:`piezo_daq.emulator.server` puts it behind NI's
gRPC protocol; tests can drive it directly.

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

Underflow
    With regeneration off, a generation whose buffer runs empty stops at the last written sample
    (the output holds it) with DAQmx error -200290, reported on the next write, read of the AO task,
    or ``IsTaskDone``, until the task is stopped; an AI task on the AO clock then gets no more samples.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from nidaqmx.constants import (
    AcquisitionType,
    BusType,
    ChannelType,
    Edge,
    OverwriteMode,
    ProductCategory,
    ReadRelativeTo,
    RegenerationMode,
    SampleTimingType,
    TerminalConfiguration,
    TriggerType,
    VoltageUnits,
    WriteRelativeTo,
)
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string

from piezo_daq.emulator.errors import ClientGone, DaqmxStatus

__all__ = ["CLOCKS", "Backend", "DeviceModel", "DeviceSpec", "LoopbackBackend", "norm_name", "pcie_6361",
           "quantize"]

_log = logging.getLogger("piezo_daq.emulator")

CLOCKS = ("wall", "paced")


# ------------------------------------------------------------------------------------ configuration
@dataclasses.dataclass(frozen=True)
class DeviceSpec:
    """Static description of one emulated card (defaults: a PCIe-6361 X Series multifunction card)."""

    name: str = "Dev1"
    product_type: str = "PCIe-6361"
    product_num: int = 0x7435
    serial_num: int = 0x01F2A3B4
    product_category: ProductCategory = ProductCategory.X_SERIES_DAQ
    bus_type: BusType = BusType.PCIE
    is_simulated: bool = False
    n_ao: int = 2
    n_ai: int = 16
    ao_range: tuple[float, float] = (-10.0, 10.0)
    ai_ranges: tuple[tuple[float, float], ...] = ((-10.0, 10.0), (-5.0, 5.0), (-2.0, 2.0), (-1.0, 1.0),
                                                   (-0.5, 0.5), (-0.2, 0.2), (-0.1, 0.1))
    ao_bits: int = 16
    ai_bits: int = 16
    ao_max_rate: float = 2.86e6
    ao_min_rate: float = 0.0
    ai_max_single_chan_rate: float = 2.0e6
    ai_max_multi_chan_rate: float = 1.0e6  # aggregate over the channels of one task
    ai_min_rate: float = 0.0
    ai_term_cfgs: tuple[TerminalConfiguration, ...] = (TerminalConfiguration.RSE, TerminalConfiguration.NRSE,
                                                       TerminalConfiguration.DIFF)
    ai_default_term_cfg: TerminalConfiguration = TerminalConfiguration.RSE
    timebase_hz: float = 100e6  # sample clock rates are coerced to timebase / integer; 0: any rate exactly
    ao_onboard_buf: int = 8191
    ai_onboard_buf: int = 2047
    quantize: bool = True  # AO to the DAC's and AI to the ADC's resolution

    def ao_channel_names(self) -> list[str]:
        return [f"{self.name}/ao{i}" for i in range(self.n_ao)]

    def ai_channel_names(self) -> list[str]:
        return [f"{self.name}/ai{i}" for i in range(self.n_ai)]

    def terminals(self) -> list[str]:
        d = self.name
        return [f"/{d}/ao/SampleClock", f"/{d}/ao/StartTrigger", f"/{d}/ai/SampleClock", f"/{d}/ai/StartTrigger",
                f"/{d}/20MHzTimebase", f"/{d}/100MHzTimebase"] + [f"/{d}/PFI{i}" for i in range(16)]


def pcie_6361(name: str = "Dev1", **overrides: Any) -> DeviceSpec:
    """A PCIe-6361-like card: 2 AO (+-10 V, 16 bit, 2.86 MS/s) and 16 AI (+-10 V .. +-0.1 V, 16 bit)."""
    return DeviceSpec(name=name, **overrides)


# ------------------------------------------------------------------------------------- backends
@runtime_checkable
class Backend(Protocol):
    """What sits between a device's AO and AI connectors.

    ``process`` receives the volts of *all* AO channels of the device (shape ``(n_ao, n)``, ticks
    ``[k, k+n)``; channels that are not generating hold their last value) and returns the volts at
    *all* AI channels for the same ticks, shape ``(n_ai, n)``. AI at tick ``i`` may depend on AO up to
    tick ``i-1`` only. Calls arrive in tick order while a generation runs. Optional hooks:
    ``start(rate_hz)`` when a hardware-timed AO generation starts, and ``observe(held_ao, n)`` for AI
    samples taken while no AO generation runs (AI on its own clock: the plant is not stepped).
    """

    def process(self, ao_volts: np.ndarray) -> np.ndarray: ...


class LoopbackBackend:
    """AI channel ``i`` = AO channel ``wiring[i]`` delayed by one sample, plus optional noise.

    By default AI i is wired to AO i for ``i < n_ao``; unwired AI channels read 0 V (+ noise).
    """

    def __init__(self, n_ao: int = 2, n_ai: int = 16, *, wiring: Mapping[int, int] | None = None,
                 noise_std: float = 0.0, seed: int | None = 0):
        self.n_ao = n_ao
        self.n_ai = n_ai
        self.wiring = dict(wiring) if wiring is not None else {i: i for i in range(min(n_ao, n_ai))}
        self.noise_std = float(noise_std)
        self._rng = np.random.default_rng(seed)
        self._last = np.zeros(n_ao)

    def process(self, ao_volts: np.ndarray) -> np.ndarray:
        ao = np.asarray(ao_volts, dtype=np.float64)
        n = ao.shape[1]
        delayed = np.empty_like(ao)
        if n:
            delayed[:, 0] = self._last
            delayed[:, 1:] = ao[:, :-1]
            self._last = ao[:, -1].copy()
        out = np.zeros((self.n_ai, n))
        for ai, ao_idx in self.wiring.items():
            out[ai] = delayed[ao_idx]
        if self.noise_std > 0.0:
            out += self._rng.normal(0.0, self.noise_std, out.shape)
        return out


# ---------------------------------------------------------------------------------------- clock
class _Clock:
    """Device time: scaled monotonic time (``wall``) or data-paced (``paced``); can be frozen."""

    def __init__(self, time_scale: float = 1.0, mode: str = "wall"):
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        if mode not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {mode!r}")
        self.mode = mode
        self._scale = float(time_scale)
        self._base_wall = time.monotonic()
        self._base_dev = 0.0
        self.frozen = False

    @property
    def paced(self) -> bool:
        return self.mode == "paced"

    @property
    def scale(self) -> float:
        return self._scale

    def now(self) -> float:
        if self.frozen:
            return self._base_dev
        return self._base_dev + (time.monotonic() - self._base_wall) * self._scale

    def _rebase(self) -> None:
        self._base_dev = self.now()
        self._base_wall = time.monotonic()

    def freeze(self) -> None:
        self._rebase()
        self.frozen = True

    def resume(self) -> None:
        self._base_wall = time.monotonic()
        self.frozen = False

    def set_scale(self, scale: float) -> None:
        if not scale > 0:
            raise ValueError(f"time_scale must be > 0, got {scale}")
        self._rebase()
        self._scale = float(scale)

    def wall_until(self, dev_time: float) -> float:
        """Wall seconds until device time reaches ``dev_time`` (inf if frozen)."""
        if self.frozen:
            return math.inf
        return max(0.0, (dev_time - self.now()) / self._scale)


# --------------------------------------------------------------------------------- device / task
def norm_name(name: str) -> str:
    """DAQmx names are case-insensitive; terminals may carry a leading '/'."""
    name = name.strip().casefold()
    return name[1:] if name.startswith("/") else name


def quantize(data: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> np.ndarray:
    """Mid-tread two's-complement converter codes about the range's centre, clipped at full scale (in place).

    For a symmetric range this is ``clip(round(v / lsb), -2^(b-1), 2^(b-1) - 1) * lsb``, the coding of
    the simulated sensor's ADC (``piezo_model.sensor``): a value already on that grid passes unchanged.
    """
    half = float(1 << (bits - 1))
    lsb = (hi - lo) / (1 << bits)
    centre = (hi + lo) / 2.0
    data -= centre
    np.clip(np.round(data / lsb), -half, half - 1.0, out=data)
    data *= lsb
    data += centre
    return data


def _quantize_rows(data: np.ndarray, chans: Sequence[_Channel]) -> np.ndarray:
    """Quantize (or only clip) each row to its channel's converter range, in place."""
    if not chans:
        return data
    rngs = np.array([c.hw_range for c in chans])
    lo, hi = rngs[:, :1], rngs[:, 1:]
    if chans[0].device.spec.quantize:
        return quantize(data, lo, hi, chans[0].bits)
    np.clip(data, lo, hi, out=data)
    return data


def _default_input_buffer(rate: float) -> int:
    """DAQmx's default continuous input buffer per channel for a sample rate."""
    if rate <= 100:
        return 1_000
    if rate <= 10_000:
        return 10_000
    if rate <= 1_000_000:
        return 100_000
    return 1_000_000


def _pick_ai_range(spec: DeviceSpec, lo: float, hi: float) -> tuple[float, float]:
    fits = [r for r in spec.ai_ranges if r[0] <= lo + 1e-12 and r[1] >= hi - 1e-12]
    if not fits:
        raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                          f"Property: AI.Min/AI.Max\nRequested Value: {lo} .. {hi}\n"
                          f"Device ranges: {list(spec.ai_ranges)}\nDevice: {spec.name}")
    return min(fits, key=lambda r: r[1] - r[0])


@dataclasses.dataclass
class _Channel:
    name: str  # virtual channel name
    physical: str  # "Dev1/ao0"
    device: _Device
    kind: str  # "ao" | "ai"
    index: int
    min_val: float
    max_val: float
    units: int = VoltageUnits.VOLTS.value
    term_cfg: int = TerminalConfiguration.RSE.value
    description: str = ""

    @property
    def chan_type(self) -> int:
        return (ChannelType.ANALOG_OUTPUT if self.kind == "ao" else ChannelType.ANALOG_INPUT).value

    @property
    def hw_range(self) -> tuple[float, float]:
        spec = self.device.spec
        return spec.ao_range if self.kind == "ao" else _pick_ai_range(spec, self.min_val, self.max_val)

    @property
    def bits(self) -> int:
        return self.device.spec.ao_bits if self.kind == "ao" else self.device.spec.ai_bits


class _Device:
    def __init__(self, spec: DeviceSpec, backend: Backend):
        self.spec = spec
        self.backend = backend
        self.held_ao = np.zeros(spec.n_ao)  # AO holds its last value when idle
        self.ao_engine: _AOEngine | None = None  # running hardware-timed AO
        self.ai_task: _Task | None = None  # running AI task (one ADC timing engine)

    def physical(self, kind: str) -> list[str]:
        return self.spec.ao_channel_names() if kind == "ao" else self.spec.ai_channel_names()


class _Task:
    _unnamed = itertools.count()

    def __init__(self, session: str, name: str):
        self.session = session
        self.name = name
        self.channels: list[_Channel] = []
        # timing
        self.timing_type = SampleTimingType.ON_DEMAND.value
        self.rate = 1000.0  # requested
        self.actual_rate = 1000.0  # coerced to the timebase
        self.clk_src = ""
        self.active_edge = Edge.RISING.value
        self.sample_mode = AcquisitionType.FINITE.value
        self.samps_per_chan = 1000
        # start trigger
        self.trig_type = TriggerType.NONE.value
        self.trig_src = ""
        self.trig_edge = Edge.RISING.value
        # streams
        self.regen_mode = RegenerationMode.ALLOW_REGENERATION.value
        self.out_buf_size: int | None = None
        self.in_buf_size: int | None = None
        self.overwrite = OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value
        self.read_relative_to = ReadRelativeTo.CURRENT_READ_POSITION.value
        self.read_offset = 0
        self.read_auto_start = True
        self.read_all_avail = False
        self.read_chans: list[_Channel] | None = None  # ChannelsToRead (None: all)
        self.write_relative_to = WriteRelativeTo.CURRENT_WRITE_POSITION.value
        self.write_offset = 0
        # run state
        self.running = False
        self.error: DaqmxStatus | None = None
        self.pending: list[np.ndarray] = []  # AO samples written before start
        self.engine: _AOEngine | None = None
        # AI run state
        self.ai_buf: np.ndarray | None = None
        self.acquired = 0
        self.read_pos = 0
        self.first_tick: int | None = None  # AO tick of AI sample 0 (None: waiting for the trigger)
        self.ai_clock = "own"  # "own" | "ao"
        self.own_t0 = 0.0
        self.acq_stopped = False
        self.done = False

    @property
    def kind(self) -> str | None:
        return self.channels[0].kind if self.channels else None

    @property
    def devices(self) -> list[_Device]:
        out: list[_Device] = []
        for ch in self.channels:
            if ch.device not in out:
                out.append(ch.device)
        return out

    @property
    def hw_timed(self) -> bool:
        return self.timing_type == SampleTimingType.SAMPLE_CLOCK.value

    @property
    def continuous(self) -> bool:
        return self.sample_mode == AcquisitionType.CONTINUOUS.value

    def select(self, channel: str) -> list[_Channel]:
        """Channels named by a (flattened) list of virtual or physical channel names."""
        if not channel:
            return list(self.channels)
        out = []
        for name in unflatten_channel_string(channel):
            key = norm_name(name)
            match = [c for c in self.channels if norm_name(c.name) == key or norm_name(c.physical) == key]
            if not match:
                raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST, f"Channel Name: {name}",
                                  task_name=self.name)
            out.extend(match)
        return out

    def ai_capacity(self) -> int:
        if self.in_buf_size is not None:
            return max(1, self.in_buf_size)
        if not self.continuous:
            return max(1, self.samps_per_chan)
        return max(self.samps_per_chan, _default_input_buffer(self.rate))

    def ai_available(self) -> int:
        return self.acquired - self.read_pos

    def space_avail(self) -> int:
        if self.engine is not None:
            return self.engine.space()
        cap = self.out_buf_size or self.samps_per_chan
        return max(0, cap - sum(p.shape[1] for p in self.pending))


class _AOEngine:
    """A running hardware-timed AO generation on one device: a ring buffer and its two positions."""

    def __init__(self, task: _Task, device: _Device, data: np.ndarray, cap: int, t0: float):
        self.task = task
        self.device = device
        self.rows = [ch.index for ch in task.channels]
        self.rate = task.actual_rate
        self.t0 = t0
        self.cap = cap
        self.ring = np.zeros((len(self.rows), cap))
        self.regen = task.regen_mode == RegenerationMode.ALLOW_REGENERATION.value
        self.written = 0
        self.generated = 0
        self.active = True
        self.finite_n = None if task.continuous else task.samps_per_chan
        self.put(data)

    def due(self, dev_now: float) -> int:
        n = max(0, int(math.floor((dev_now - self.t0) * self.rate + 1e-9)))
        return n if self.finite_n is None else min(n, self.finite_n)

    def space(self) -> int:
        return self.cap - (self.written - self.generated)

    def put(self, data: np.ndarray) -> None:
        n = data.shape[1]
        start = self.written % self.cap
        first = min(n, self.cap - start)
        self.ring[:, start:start + first] = data[:, :first]
        if n > first:
            self.ring[:, :n - first] = data[:, first:]
        self.written += n

    def take(self, n: int) -> np.ndarray:
        if self.regen:
            idx = (self.generated + np.arange(n)) % max(1, min(self.written, self.cap))
            return self.ring[:, idx]
        start = self.generated % self.cap
        if start + n <= self.cap:
            return self.ring[:, start:start + n]
        return np.concatenate([self.ring[:, start:], self.ring[:, :n - (self.cap - start)]], axis=1)


# ----------------------------------------------------------------------------------- the model
class DeviceModel:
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

    """

    def __init__(self, devices: Sequence[DeviceSpec] = (DeviceSpec(),), *,
                 backends: Mapping[str, Backend] | None = None, time_scale: float = 1.0, clock: str = "wall",
                 driver_version: tuple[int, int, int] = (25, 5, 0)):
        self.driver_version = driver_version
        self.clock = _Clock(time_scale, clock)
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self.devices: dict[str, _Device] = {}
        for spec in devices:
            backend = (backends or {}).get(spec.name) or LoopbackBackend(spec.n_ao, spec.n_ai)
            self.devices[norm_name(spec.name)] = _Device(spec, backend)
        self.sessions: dict[str, _Task] = {}
        self._session_ids = itertools.count(1)
        self.underflows = 0

    # ------------------------------------------------------------------ lookups
    def device(self, name: str) -> _Device:
        dev = self.devices.get(norm_name(name))
        if dev is None:
            raise DaqmxStatus(DAQmxErrors.INVALID_DEVICE_ID, f"Device Specified: {name}")
        return dev

    def task(self, session_name: str) -> _Task:
        task = self.sessions.get(session_name)
        if task is None:
            raise DaqmxStatus(DAQmxErrors.INVALID_TASK, f"Session Name: {session_name!r}")
        return task

    def resolve_physical(self, physical: str, kind: str) -> list[tuple[_Device, int, str]]:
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

    def physical_channel(self, name: str) -> tuple[_Device, str, int]:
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
            session, task_name = f"emu-session-{next(self._session_ids)}", f"_unnamedTask<{next(_Task._unnamed)}>"
        if any(norm_name(t.name) == norm_name(task_name) for t in self.sessions.values()):
            raise DaqmxStatus(DAQmxErrors.DUPLICATE_TASK, f"Task Name: {task_name}")
        self.sessions[session] = _Task(session, task_name)
        return session, True

    def clear_task(self, task: _Task) -> None:
        self.stop_task(task)
        self.sessions.pop(task.session, None)

    def reset(self) -> None:
        """Clear every task (like NI's SessionUtilities.ResetServer)."""
        with self.cond:
            for task in list(self.sessions.values()):
                self.stop_task(task)
            self.sessions.clear()
            self.cond.notify_all()

    # ------------------------------------------------------------------ time advance
    def advance(self) -> None:
        """Generate / acquire every tick that elapsed up to now (lock held)."""
        now = self.clock.now()
        for dev in self.devices.values():
            self._advance_device(dev, now)

    def _advance_device(self, dev: _Device, now: float) -> None:
        eng = dev.ao_engine
        if eng is not None and eng.active:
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
        ai = dev.ai_task
        if (ai is not None and ai.running and ai.ai_clock == "own" and not ai.acq_stopped and ai.hw_timed
                and not self.clock.paced):
            due = max(0, int(math.floor((now - ai.own_t0) * ai.actual_rate + 1e-9)))
            if not ai.continuous:
                due = min(due, ai.samps_per_chan)
            self._acquire_own(dev, ai, due - ai.acquired)

    def _acquire_own(self, dev: _Device, ai: _Task, n: int) -> None:
        if n > 0:
            self._deliver_ai(ai, self._observe(dev, n))

    def _observe(self, dev: _Device, n: int) -> np.ndarray:
        observe = getattr(dev.backend, "observe", None)
        if observe is not None:
            return self._checked(dev, observe(dev.held_ao.copy(), n), n)
        return self._backend(dev, np.repeat(dev.held_ao[:, None], n, axis=1))

    def _checked(self, dev: _Device, out, n: int) -> np.ndarray:
        out = np.asarray(out, dtype=np.float64)
        if out.shape != (dev.spec.n_ai, n):
            raise RuntimeError(f"backend of {dev.spec.name} returned shape {out.shape}, expected {(dev.spec.n_ai, n)}")
        return out

    def _backend(self, dev: _Device, dev_ao: np.ndarray) -> np.ndarray:
        return self._checked(dev, dev.backend.process(dev_ao), dev_ao.shape[1])

    def _run_ticks(self, dev: _Device, eng: _AOEngine, task_ao: np.ndarray) -> None:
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

    def _deliver_ai(self, ai: _Task, dev_ai: np.ndarray) -> None:
        if ai.acq_stopped or ai.ai_buf is None:
            return
        data = dev_ai[[ch.index for ch in ai.channels]]  # fancy index: a copy
        if not ai.continuous:
            data = data[:, :max(0, ai.samps_per_chan - ai.acquired)]
        _quantize_rows(data, ai.channels)
        cap = ai.ai_buf.shape[1]
        m = data.shape[1]
        if ai.overwrite == OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value:
            free = cap - (ai.acquired - ai.read_pos)
            if m > free:
                data, m = data[:, :free], free
                ai.acq_stopped = True
                ai.error = DaqmxStatus(DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE, f"Buffer size (per channel): {cap}",
                                       task_name=ai.name)
        if m > cap:  # overwrite mode: only the newest cap samples survive
            data = data[:, -cap:]
            ai.acquired += m - cap
            m = cap
        start = ai.acquired % cap
        first = min(m, cap - start)
        ai.ai_buf[:, start:start + first] = data[:, :first]
        if m > first:
            ai.ai_buf[:, :m - first] = data[:, first:]
        ai.acquired += m
        if not ai.continuous and ai.acquired >= ai.samps_per_chan:
            ai.acq_stopped = True
            ai.done = True

    def _underflow(self, eng: _AOEngine, code: int, why: str) -> None:
        eng.active = False
        self.underflows += 1
        eng.task.error = DaqmxStatus(code, f"Generation stopped at sample {eng.generated} ({why}).",
                                     task_name=eng.task.name)
        _log.warning("AO underflow on %s at sample %d (%s)", eng.device.spec.name, eng.generated, why)

    def _samples_wait(self, ai: _Task, need: int) -> float:
        """Wall seconds until ``need`` more AI samples can exist (inf: not by the clock alone)."""
        if self.clock.paced:
            return math.inf  # only a write (which notifies) makes new samples
        if ai.ai_clock == "own":
            return self.clock.wall_until(ai.own_t0 + (ai.acquired + need) / ai.actual_rate)
        eng = ai.devices[0].ao_engine
        if eng is None or not eng.active or ai.first_tick is None:
            return math.inf
        # The generation may underflow before; waking up early is harmless.
        return self.clock.wall_until(eng.t0 + (ai.first_tick + ai.acquired + need) / eng.rate)

    # ------------------------------------------------------------------ task operations
    def check_not_running(self, task: _Task) -> None:
        if task.running:
            raise DaqmxStatus(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING, task_name=task.name)

    def start_task(self, task: _Task) -> None:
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
        if task.kind == "ao":
            self._start_ao(task, dev)
        else:
            self._start_ai(task, dev)
        task.running = True
        task.done = False
        task.error = None
        self.cond.notify_all()

    def _start_ao(self, task: _Task, dev: _Device) -> None:
        if not task.hw_timed:
            return  # on-demand: writes update the outputs at once
        if dev.ao_engine is not None and dev.ao_engine.task is not task:
            raise DaqmxStatus(DAQmxErrors.PAL_RESOURCE_RESERVED,
                              f"AO sample clock timing engine of {dev.spec.name} is in use by task "
                              f"{dev.ao_engine.task.name!r}.", task_name=task.name)
        if task.trig_type != TriggerType.NONE.value:
            raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                              f"[emulator] start triggers on AO tasks are not emulated (source {task.trig_src!r}).",
                              task_name=task.name)
        if norm_name(task.clk_src) not in ("", "onboardclock"):
            raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                              f"[emulator] AO sample clock source {task.clk_src!r} is not emulated (use the onboard "
                              "clock).", task_name=task.name)
        if task.rate > dev.spec.ao_max_rate or task.rate <= dev.spec.ao_min_rate:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: SampClk.Rate\nRequested Value: {task.rate}\n"
                              f"Maximum Value: {dev.spec.ao_max_rate}", task_name=task.name)
        data = np.concatenate(task.pending, axis=1) if task.pending else np.zeros((len(task.channels), 0))
        if data.shape[1] == 0:
            raise DaqmxStatus(DAQmxErrors.OUTPUT_BUFFER_EMPTY, task_name=task.name)
        cap = max(task.out_buf_size or max(task.samps_per_chan, data.shape[1]), data.shape[1])
        task.pending = []
        start = getattr(dev.backend, "start", None)
        if start is not None:
            start(task.actual_rate)  # before t0: a backend that rebuilds its model does not cost ticks
        eng = _AOEngine(task, dev, data, cap, self.clock.now())
        task.engine = eng
        dev.ao_engine = eng
        # The AO start trigger (its first sample clock edge) starts an armed AI task.
        ai = dev.ai_task
        if ai is not None and ai.running and ai.ai_clock == "ao" and ai.first_tick is None:
            ai.first_tick = 0

    def _start_ai(self, task: _Task, dev: _Device) -> None:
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
        wait_ao_start = False
        if task.trig_type == TriggerType.DIGITAL_EDGE.value:
            if norm_name(task.trig_src) != f"{d}/ao/starttrigger":
                raise DaqmxStatus(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                                  f"[emulator] start trigger source {task.trig_src!r} is not emulated; use "
                                  f"'/{dev.spec.name}/ao/StartTrigger'.", task_name=task.name)
            wait_ao_start = True
        elif task.trig_type != TriggerType.NONE.value:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"[emulator] start trigger type {task.trig_type} is not emulated.", task_name=task.name)
        n = len(task.channels)
        max_rate = dev.spec.ai_max_single_chan_rate if n == 1 else dev.spec.ai_max_multi_chan_rate / n
        eng = dev.ao_engine
        eff_rate = eng.rate if (task.ai_clock == "ao" and eng is not None) else task.rate
        if task.hw_timed and eff_rate > max_rate * (1 + 1e-9):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: SampClk.Rate\nRequested Value: {eff_rate}\n"
                              f"Maximum Value: {max_rate} ({n} channels)", task_name=task.name)
        if task.hw_timed and task.ai_clock == "own" and eng is not None and eng.active:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] an AI task on its own clock while a hardware-timed AO task runs is not "
                              f"emulated; clock AI from '/{dev.spec.name}/ao/SampleClock'.", task_name=task.name)
        if task.hw_timed and task.ai_clock == "own" and wait_ao_start:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] AI on its own clock triggered by the AO start trigger is not emulated.",
                              task_name=task.name)
        task.ai_buf = np.zeros((n, task.ai_capacity()))
        task.acquired = 0
        task.read_pos = 0
        task.acq_stopped = False
        task.first_tick = None
        if task.hw_timed and task.ai_clock == "own":
            task.own_t0 = self.clock.now()
        elif task.ai_clock == "ao" and not wait_ao_start and eng is not None and eng.active:
            task.first_tick = eng.generated  # the next AO sample clock edge
        # else: armed; the next AO start sets first_tick = 0
        dev.ai_task = task

    def stop_task(self, task: _Task) -> None:
        self.advance()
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
        self.cond.notify_all()

    # ------------------------------------------------------------------ write / read
    def write(self, task: _Task, data: np.ndarray, auto_start: bool, timeout: float,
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
        data = _quantize_rows(np.array(data, dtype=np.float64), task.channels)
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
        eng = task.engine
        if eng.regen:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] writing to a running task with regeneration allowed is not emulated; set "
                              "out_stream.regen_mode = DONT_ALLOW_REGENERATION.", samps_written=0, task_name=task.name)
        deadline = math.inf if timeout < 0 else time.monotonic() + timeout
        while True:
            if task.error is not None:
                raise task.error.with_counts(samps_written=0)
            if not eng.active:  # finite generation finished
                raise DaqmxStatus(DAQmxErrors.SAMPLES_WILL_NEVER_BE_GENERATED, samps_written=0, task_name=task.name)
            space = eng.space()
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

    def read(self, task: _Task, n: int, timeout: float,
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
            return _quantize_rows(self._observe(dev, k)[[c.index for c in chans]], chans), k, 0
        if not task.running:
            if not task.read_auto_start:
                raise DaqmxStatus(DAQmxErrors.CANNOT_READ_WHEN_AUTO_START_FALSE_AND_TASK_NOT_RUNNING_OR_COMMITTED,
                                  samps_read=0, task_name=task.name)
            self.start_task(task)
        self.advance()
        if n < 0:  # DAQmx_Val_Auto: all available (continuous) / all (finite)
            n = task.ai_available() if (task.continuous or task.read_all_avail) else task.samps_per_chan - task.read_pos
        if self.clock.paced and task.ai_clock == "own" and not task.acq_stopped and not self.clock.frozen:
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
        idx = (task.read_pos + np.arange(k)) % cap
        data = task.ai_buf[:, idx]
        if task.read_chans is not None:
            data = data[[task.channels.index(c) for c in task.read_chans]]
        task.read_pos += k
        status = 0 if k == n else DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE.value
        return data, k, status

    def wait_until_done(self, task: _Task, time_to_wait: float, is_active: Callable[[], bool] | None = None) -> None:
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

    def force_underflow(self, device: str = "Dev1", code: int | None = None) -> None:
        """Stop the running AO generation of ``device`` now with an underflow (default -200290)."""
        with self.cond:
            self.advance()
            eng = self.device(device).ao_engine
            if eng is None or not eng.active:
                raise RuntimeError(f"no AO generation running on {device}")
            self._underflow(eng, code or DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES, "forced")
            self.cond.notify_all()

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
