"""The ``daq_driver`` node's settings, made from its parameters once checked together (pure).

The table itself (:data:`DAQ_DRIVER`) lives with every other node's in ``piezo_model.parameters``,
so the graph description, the checks of overrides and params files, the parameter reference and
:func:`piezo_model.parameters.resolve` know it without importing this driver package. The
amplifier's gain and limits are in it too: the driver is where the amplifier is, and its latched
``drive_limits`` (what the feedforward's saturation check reads) are computed from them by the same
builder the amplifier emulation uses.

:func:`driver_settings` checks what no single parameter can (channel counts against the axes, the
amplifier model against the drive mode, the address) and gives every reason at once.
"""

from __future__ import annotations

import dataclasses
import re

from piezo_model.builders.amplifier import drive_limits_from_params
from piezo_model.limits import DriveLimits
from piezo_model.parameters import DAQ_DRIVER, TERMINAL_CONFIGS, validate_all

__all__ = ["AMPLIFIER_SHARED", "DAQ_DRIVER", "TERMINAL_CONFIGS", "DriverSettings", "amplifier_mismatches",
           "driver_settings", "expand_channels"]


#: The amplifier's parameters the driver's table repeats (its ``drive_limits`` come from them). With an
#: emulated card the emulator simulates the ``amplifier`` section: the two must agree.
AMPLIFIER_SHARED = ("drive_mode", "model_file", "output_voltage_limit_v", "output_current_limit_a",
                    "load_capacitance_f")


def amplifier_mismatches(driver: dict, amplifier: dict) -> list[str]:
    """Where the driver's amplifier (what it publishes) and an ``amplifier`` section (what is simulated) differ.

    Parameters
    ----------
    driver : dict
        ``daq_driver`` parameter values.
    amplifier : dict
        ``amplifier`` parameter values.

    Returns
    -------
    list of str
        One reason per differing quantity, naming both values; empty when they agree. A non-zero
        ``amplifier_gain`` of the driver is compared with the gain of the amplifier's model file.

    """
    reasons = [f"{name}: daq_driver has {driver[name]!r}, amplifier has {amplifier[name]!r}"
               for name in AMPLIFIER_SHARED if driver[name] != amplifier[name]]
    if driver["amplifier_gain"] > 0 and not reasons:
        model_gain = drive_limits_from_params(amplifier).gain
        if driver["amplifier_gain"] != model_gain:
            reasons.append(f"amplifier_gain: daq_driver has {driver['amplifier_gain']!r}, the amplifier's model "
                           f"file has {model_gain!r}")
    return reasons

_NAMESPACE = re.compile(r"^/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")
_TOPIC = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_ADDRESS = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})$")


def expand_channels(spec: str, device: str) -> list[str]:
    """Physical channel names of a channel list: 'ao0:1' -> ['Dev1/ao0', 'Dev1/ao1'] (DAQmx's range notation)."""
    out = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            raise ValueError(f"empty channel in {spec!r}")
        full = item.lstrip("/") if "/" in item else f"{device}/{item}"
        m = re.match(r"^(.*?)(\d+):(\d+)$", full)
        if m:
            head, a, b = m.group(1), int(m.group(2)), int(m.group(3))
            step = 1 if b >= a else -1
            out += [f"{head}{i}" for i in range(a, b + step, step)]
        else:
            out.append(full)
    return out


@dataclasses.dataclass(frozen=True)
class DriverSettings:
    """Everything the driver needs, checked (:func:`driver_settings`). Rates in Hz, times in s, volts."""

    device: str
    ao_channels: tuple[str, ...]
    ai_channels: tuple[str, ...]
    axes: tuple[str, ...]          # '' = the node's own namespace
    ao_range_v: float
    ai_range_v: float
    ai_terminal_config: str
    sample_rate_hz: float
    block_size: int
    prefill_blocks: int
    sensor_gain_um_per_v: float
    sensor_offset_um: float
    grpc_address: str
    rpc_timeout_s: float
    realtime: bool
    axis_timeout_s: float
    max_block_samples: int
    wait_for_subscribers: int
    drive_limits: DriveLimits
    amplifier: dict
    stop_ramp_s: float
    card_rate: str = "refuse"      # a rate the card cannot make: 'refuse' or 'follow' (its own rate)
    height_channel: str = ""       # the height's AI channel, a full name ('Dev1/ai2'); '' = none
    height_gain_um_per_v: float = 1.0
    height_offset_um: float = 0.0
    height_range_v: float = 10.0
    height_terminal_config: str = "DIFF"
    height_topic: str = "/piezo_z/topography"
    height_wait_for_subscribers: int = 1

    @property
    def n_axes(self) -> int:
        return len(self.axes)

    @property
    def has_height(self) -> bool:
        return bool(self.height_channel)

    @property
    def n_ai(self) -> int:
        """AI channels read per tick: one sensor per axis, then the height if there is one."""
        return self.n_axes + int(self.has_height)

    @property
    def block_period_s(self) -> float:
        return self.block_size / self.sample_rate_hz

    @property
    def ao_buffer_samples(self) -> int:
        """Output buffer per channel: the prefill plus room for a few blocks in flight."""
        return (self.prefill_blocks + 4) * self.block_size

    @property
    def ai_buffer_samples(self) -> int:
        """Input buffer per channel: 2 s or 64 blocks, whichever is more (the reader's slack before an overflow)."""
        return max(64 * self.block_size, int(2 * self.sample_rate_hz))

    @property
    def io_timeout_s(self) -> float:
        """DAQmx timeout of a read or write: a few block periods beyond what the FIFO holds, plus scheduling slack."""
        return (self.prefill_blocks + 4) * self.block_period_s + 0.25

    @property
    def input_slew_v_per_s(self) -> float:
        """The amplifier's slew limit seen at its input [V/s]: I_lim / (C_L gain) (voltage) or I_lim / gain (charge)."""
        lim = self.drive_limits
        amp = lim.amplifier
        if lim.drive_quantity == "voltage":
            return amp.output_current_limit_a / (amp.load_capacitance_f * lim.gain)
        return amp.output_current_limit_a / lim.gain

    @property
    def ramp_step_v(self) -> float:
        """Largest AO step per sample of a ramp to zero (within the slew limit) [V]."""
        return self.input_slew_v_per_s / self.sample_rate_hz

    @property
    def stop_ramp_samples(self) -> int:
        """Wanted length of the raised-cosine ramp to zero [samples] (longer where ``ramp_step_v`` needs it)."""
        return max(1, round(self.stop_ramp_s * self.sample_rate_hz))


def driver_settings(values: dict) -> DriverSettings:
    """Check ``daq_driver`` parameter values together; ValueError with every reason."""
    reasons = validate_all(DAQ_DRIVER, values)
    if reasons:
        raise ValueError("; ".join(reasons))
    v = values
    device = v["device"].strip()
    if not device or "/" in device:
        reasons.append(f"device must be a device name such as 'Dev1', got {v['device']!r}")
    axes = [a.rstrip("/") for a in (v.get("axes") or [])]
    for a in axes:
        if not _NAMESPACE.match(a):
            reasons.append(f"axes: {a!r} is not a namespace (letters, digits, _ and /, e.g. '/piezo_x')")
    if len(set(axes)) != len(axes):
        reasons.append(f"axes must differ, got {axes}")
    axes = axes or [""]
    chans = {}
    for key in ("ao_channel", "ai_channel"):
        try:
            chans[key] = expand_channels(v[key], device)
        except ValueError as exc:
            reasons.append(f"{key}: {exc}")
            continue
        if len(chans[key]) != len(axes):
            reasons.append(f"{key} {v[key]!r} names {len(chans[key])} channel(s) ({', '.join(chans[key])}) for "
                           f"{len(axes)} axis/axes: give one per axis, in axis order")
        if len(set(c.casefold() for c in chans[key])) != len(chans[key]):
            reasons.append(f"{key} {v[key]!r} names a channel twice")
    if v["sensor_gain_um_per_v"] == 0:
        reasons.append("sensor_gain_um_per_v must not be 0")
    height = _height_channel(v, device, chans.get("ai_channel", []), reasons)
    address = v["grpc_address"].strip()
    if address and not (_ADDRESS.match(address) or address.startswith(("unix:", "dns:", "ipv4:", "ipv6:"))):
        reasons.append(f"grpc_address {address!r}: expected host:port (e.g. 127.0.0.1:31763), or '' for the local "
                       "NI-DAQmx driver")
    elif address and _ADDRESS.match(address) and not 0 < int(_ADDRESS.match(address).group(2)) < 65536:
        reasons.append(f"grpc_address {address!r}: port out of range")
    amplifier = {k: v[k] for k in ("drive_mode", "model_file", "output_voltage_limit_v", "output_current_limit_a",
                                   "load_capacitance_f")}
    limits = None
    try:
        limits = drive_limits_from_params(amplifier, input_range_v=float(v["ao_range_v"]))
        if v["amplifier_gain"] > 0:
            limits = dataclasses.replace(limits, gain=float(v["amplifier_gain"]))
    except (ValueError, OSError, KeyError) as exc:
        reasons.append(f"amplifier: {exc}")
    if reasons:
        raise ValueError("; ".join(reasons))
    return DriverSettings(
        device=device, ao_channels=tuple(chans["ao_channel"]), ai_channels=tuple(chans["ai_channel"]),
        axes=tuple(axes), ao_range_v=float(v["ao_range_v"]), ai_range_v=float(v["ai_range_v"]),
        ai_terminal_config=v["ai_terminal_config"], sample_rate_hz=float(v["sample_rate_hz"]),
        block_size=int(v["block_size"]), prefill_blocks=int(v["prefill_blocks"]),
        sensor_gain_um_per_v=float(v["sensor_gain_um_per_v"]), sensor_offset_um=float(v["sensor_offset_um"]),
        grpc_address=address, rpc_timeout_s=float(v["rpc_timeout_s"]), realtime=bool(v["realtime"]),
        axis_timeout_s=float(v["axis_timeout_s"]), max_block_samples=int(v["max_block_samples"]),
        wait_for_subscribers=int(v["wait_for_subscribers"]), drive_limits=limits, amplifier=amplifier,
        stop_ramp_s=float(v["stop_ramp_s"]), card_rate=v["card_rate"], height_channel=height,
        height_gain_um_per_v=float(v["height_gain_um_per_v"]), height_offset_um=float(v["height_offset_um"]),
        height_range_v=float(v["height_range_v"]), height_terminal_config=v["height_terminal_config"],
        height_topic=v["height_topic"].strip(), height_wait_for_subscribers=int(v["height_wait_for_subscribers"]))


def _height_channel(v: dict, device: str, sensors: list[str], reasons: list[str]) -> str:
    """The height's full channel name ('' = none); what is wrong with it goes to ``reasons``."""
    spec = v["height_channel"].strip()
    if not spec:
        return ""
    try:
        names = expand_channels(spec, device)
    except ValueError as exc:
        reasons.append(f"height_channel: {exc}")
        return ""
    if len(names) != 1:
        reasons.append(f"height_channel {spec!r} names {len(names)} channels ({', '.join(names)}): give one")
        return ""
    if names[0].casefold() in {c.casefold() for c in sensors}:
        reasons.append(f"height_channel {names[0]!r} is also in ai_channel: the height needs a channel of its own")
    if v["height_gain_um_per_v"] == 0:
        reasons.append("height_gain_um_per_v must not be 0")
    if not _TOPIC.match(v["height_topic"].strip()):
        reasons.append(f"height_topic {v['height_topic']!r} is not a topic name (e.g. '/piezo_z/topography')")
    return names[0]

