"""DAQmx's objects in the emulator: channels, devices and tasks, with a task's run state and its AO ring buffer.

Pure (numpy and nidaqmx's constants). Also the conversions every path shares: names (case-insensitive),
the converters' quantization and the AI range a channel's limits select. What is done with them is
:class:`~piezo_daq.emulator.device.DeviceModel` (the AO path and the AI path).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

import numpy as np
from nidaqmx.constants import (
    AcquisitionType,
    ChannelType,
    Edge,
    OverwriteMode,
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

from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.spec import Backend, DeviceSpec
from piezo_daq.emulator.thermocouple import Thermocouple

__all__ = ["AOGeneration", "Channel", "Device", "Task", "assigned_channel_names",
           "default_input_buffer", "norm_name", "pick_ai_range", "quantize", "quantize_rows"]


def norm_name(name: str) -> str:
    """DAQmx names are case-insensitive; terminals may carry a leading '/'."""
    name = name.strip().casefold()
    return name[1:] if name.startswith("/") else name


def assigned_channel_names(assign: str, defaults: list[str], task_name: str) -> list[str]:
    """The virtual channel names of a Create*Chan call, DAQmx's ``name_to_assign`` rule.

    Empty: the defaults; one name per channel: those; one name for several channels: that name
    numbered from 0; any other count: the card's invalid-attribute error.
    """
    if not assign:
        return list(defaults)
    assigned = unflatten_channel_string(assign)
    if len(assigned) == len(defaults):
        return assigned
    if len(assigned) == 1:
        return [f"{assign}{i}" for i in range(len(defaults))] if len(defaults) > 1 else [assign]
    raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Name to assign: {assign!r}", task_name=task_name)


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


def quantize_rows(data: np.ndarray, chans: Sequence[Channel]) -> np.ndarray:
    """Quantize (or only clip) each row to its channel's converter range, in place."""
    if not chans:
        return data
    rngs = np.array([c.hw_range for c in chans])
    lo, hi = rngs[:, :1], rngs[:, 1:]
    if chans[0].device.spec.quantize:
        return quantize(data, lo, hi, chans[0].bits)
    np.clip(data, lo, hi, out=data)
    return data


def default_input_buffer(rate: float) -> int:
    """DAQmx's default continuous input buffer per channel for a sample rate."""
    if rate <= 100:
        return 1_000
    if rate <= 10_000:
        return 10_000
    if rate <= 1_000_000:
        return 100_000
    return 1_000_000


def pick_ai_range(spec: DeviceSpec, lo: float, hi: float) -> tuple[float, float]:
    fits = [r for r in spec.ai_ranges if r[0] <= lo + 1e-12 and r[1] >= hi - 1e-12]
    if not fits:
        raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                          f"Property: AI.Min/AI.Max\nRequested Value: {lo} .. {hi}\n"
                          f"Device ranges: {list(spec.ai_ranges)}\nDevice: {spec.name}")
    return min(fits, key=lambda r: r[1] - r[0])


@dataclasses.dataclass
class Channel:
    name: str  # virtual channel name
    physical: str  # "Dev1/ao0"
    device: Device
    kind: str  # "ao" | "ai"
    index: int
    min_val: float
    max_val: float
    units: int = VoltageUnits.VOLTS.value
    term_cfg: int = TerminalConfiguration.RSE.value
    description: str = ""
    thermo: Thermocouple | None = None  # an AI thermocouple channel's scale (min/max, units: temperature)

    @property
    def chan_type(self) -> int:
        return (ChannelType.ANALOG_OUTPUT if self.kind == "ao" else ChannelType.ANALOG_INPUT).value

    @property
    def hw_range(self) -> tuple[float, float]:
        spec = self.device.spec
        if self.kind == "ao":
            return spec.ao_range
        if self.thermo is not None:  # the range that holds the volts of the temperature limits
            return pick_ai_range(spec, *self.thermo.volts_for(self.min_val, self.max_val))
        return pick_ai_range(spec, self.min_val, self.max_val)

    @property
    def bits(self) -> int:
        return self.device.spec.ao_bits if self.kind == "ao" else self.device.spec.ai_bits


class Device:
    def __init__(self, spec: DeviceSpec, backend: Backend):
        self.spec = spec
        self.backend = backend
        self.held_ao = np.zeros(spec.n_ao)  # AO holds its last value when idle
        self.ao_engine: AOGeneration | None = None  # running hardware-timed AO
        self.ai_task: Task | None = None  # running AI task (one ADC timing engine)
        self.dio: dict | None = None  # digital line levels and their log (emulator.digital)

    def physical(self, kind: str) -> list[str]:
        return self.spec.ao_channel_names() if kind == "ao" else self.spec.ai_channel_names()


class Task:
    _unnamed = itertools.count()

    def __init__(self, session: str, name: str):
        self.session = session
        self.name = name
        self.channels: list[Channel] = []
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
        self.armed = False  # running, its sample clock waiting for the start trigger (emulator.triggers)
        self.trig_line = ""  # the armed trigger's source: "pfi0", "ao/starttrigger", ...
        self.trig_at: float | None = None  # device time of the periodic PFI edge that will fire it
        self.locked = False  # AI on its own clock whose samples are a same-rate AO generation's ticks
        self.retriggerable = False  # finite AI: a record of samps_per_chan on every start trigger
        self.record_end = 0  # retriggerable: the current record ends at this sample
        # reference trigger (finite AI): type, source, edge, pretrigger samples; and this run's state
        self.ref_type = TriggerType.NONE.value
        self.ref_src = ""
        self.ref_edge = Edge.RISING.value
        self.pretrig = 0
        self.ref_line = ""  # running with a reference trigger: its source ("pfi8"); "" none
        self.ref_at: float | None = None  # device time of the periodic PFI edge that will fire it
        self.ref_end: int | None = None  # fired: acquisition ends at this sample (None: still waiting)
        # streams
        self.regen_mode = RegenerationMode.ALLOW_REGENERATION.value
        self.out_buf_size: int | None = None
        self.in_buf_size: int | None = None
        self.overwrite = OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value
        self.read_relative_to = ReadRelativeTo.CURRENT_READ_POSITION.value
        self.read_offset = 0
        self.read_auto_start = True
        self.read_all_avail = False
        self.read_chans: list[Channel] | None = None  # ChannelsToRead (None: all)
        self.write_relative_to = WriteRelativeTo.CURRENT_WRITE_POSITION.value
        self.write_offset = 0
        # run state
        self.running = False
        self.error: DaqmxStatus | None = None
        self.pending: list[np.ndarray] = []  # AO samples written before start
        self.regen_buffer: np.ndarray | None = None  # a regenerating task's buffer, kept over a stop
        self.engine: AOGeneration | None = None
        # AI run state
        self.ai_buf: np.ndarray | None = None
        self.acquired = 0
        self.read_pos = 0
        self.first_tick: int | None = None  # AO tick of AI sample 0 (None: waiting for the trigger)
        self.ai_clock = "own"  # "own" | "ao"
        self.own_t0 = 0.0
        self.acq_stopped = False
        self.done = False
        self.start_utc = 0.0  # host time (POSIX s) and device time at the start: the waveforms' t0
        self.start_dev = 0.0
        self.first_sample_dev: float | None = None  # device time of AI sample 0 (None: not known yet)
        # DAQmx events: {kind: EventRegistration} (piezo_daq.emulator.events)
        self.events: dict = {}
        self.digital = None  # a running hardware-timed DI/DO task's clock (emulator.digital.DigitalRun)
        self.do_buffer: np.ndarray | None = None  # hardware-timed DO: the samples written before the start

    @property
    def kind(self) -> str | None:
        return self.channels[0].kind if self.channels else None

    @property
    def devices(self) -> list[Device]:
        out: list[Device] = []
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

    def select(self, channel: str) -> list[Channel]:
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
        return max(self.samps_per_chan, default_input_buffer(self.rate))

    def ai_available(self) -> int:
        if self.ref_line and self.ref_end is None:
            return 0  # before the reference trigger the first pretrigger sample is not known
        return self.acquired - self.read_pos

    def acquisition_end(self) -> float:
        """Samples per channel after which a finite acquisition is done.

        Infinite for a continuous one, and for one whose reference trigger has not come yet.
        """
        if self.continuous or (self.ref_line and self.ref_end is None):
            return math.inf
        if self.retriggerable:
            return self.record_end
        return self.ref_end if self.ref_line else self.samps_per_chan

    def space_avail(self) -> int:
        if self.engine is not None:
            return self.engine.space()
        cap = self.out_buf_size or self.samps_per_chan
        return max(0, cap - sum(p.shape[1] for p in self.pending))


class AOGeneration:
    """A running hardware-timed AO generation on one device: a ring buffer and its two positions."""

    def __init__(self, task: Task, device: Device, data: np.ndarray, cap: int, t0: float):
        self.task = task
        self.device = device
        self.rows = [ch.index for ch in task.channels]
        self.rate = task.actual_rate
        self.t0 = t0  # device time of sample 0 (provisional while armed)
        self.armed = False  # started, waiting for its start trigger: no sample clock yet
        self.cap = cap
        self.regen = task.regen_mode == RegenerationMode.ALLOW_REGENERATION.value
        # Without regeneration the card's onboard FIFO holds samples already taken from the host buffer:
        # written but not generated may reach cap + fifo, so the ring holds both.
        self.fifo = 0 if self.regen else device.spec.ao_onboard_buf
        self.ring = np.zeros((len(self.rows), cap + self.fifo))
        self.written = 0
        self.generated = 0
        self.active = True
        self.finite_n = None if task.continuous else task.samps_per_chan
        self.put(data)

    def due(self, dev_now: float) -> int:
        n = max(0, int(math.floor((dev_now - self.t0) * self.rate + 1e-9)))
        return n if self.finite_n is None else min(n, self.finite_n)

    def space(self) -> int:
        # With regeneration a sample may be overwritten once it has been generated; generation runs
        # ahead of the writes by whole passes over the buffer, then all of it may be. Without, the
        # card moves written samples from the host buffer into its onboard FIFO as soon as there is
        # room there: the host buffer holds only what the FIFO cannot take yet.
        return self.cap - max(0, self.written - self.generated - self.fifo)

    def room(self) -> int:
        """Samples a write can put now without waiting: the host buffer's space and the FIFO's, together."""
        return self.cap + self.fifo - max(0, self.written - self.generated)

    def buffer(self) -> np.ndarray:
        """The samples in the buffer, in buffer order (what a regenerating task generates again after a restart)."""
        return self.ring[:, :min(self.written, self.cap)].copy()

    def put(self, data: np.ndarray) -> None:
        n = data.shape[1]
        size = self.ring.shape[1]
        start = self.written % size
        first = min(n, size - start)
        self.ring[:, start:start + first] = data[:, :first]
        if n > first:
            self.ring[:, :n - first] = data[:, first:]
        self.written += n

    def take(self, n: int) -> np.ndarray:
        if self.regen:
            idx = (self.generated + np.arange(n)) % max(1, min(self.written, self.cap))
            return self.ring[:, idx]
        size = self.ring.shape[1]
        start = self.generated % size
        if start + n <= size:
            return self.ring[:, start:start + n]
        return np.concatenate([self.ring[:, start:], self.ring[:, :n - (size - start)]], axis=1)
