"""The ``daq_driver`` node's parameters as data, and the settings they make once checked together (pure).

The table (:data:`DAQ_DRIVER`) is registered with ``piezo_model.parameters`` as ``daq_driver``, so the
graph description, the parameter reference and :func:`piezo_model.parameters.resolve` treat it as every
other node's. The amplifier's gain and limits live here too: the driver is where the amplifier is,
and its latched ``drive_limits`` (what the feedforward's saturation check reads) are computed from
them by the same builder the amplifier emulation uses.

:func:`driver_settings` checks what no single parameter can (channel counts against the axes, the
amplifier model against the drive mode, the address) and gives every reason at once.
"""

from __future__ import annotations

import dataclasses
import re

from piezo_model.builders.amplifier import drive_limits_from_params
from piezo_model.defaults import BLOCK_SIZE, SAMPLE_RATE_HZ
from piezo_model.limits import DriveLimits
from piezo_model.parameters import AMPLIFIER, ParameterSpec, register, validate_all

__all__ = ["AMPLIFIER_SHARED", "DAQ_DRIVER", "TERMINAL_CONFIGS", "DriverSettings", "amplifier_mismatches",
           "driver_settings", "expand_channels"]

TERMINAL_CONFIGS = ("DEFAULT", "RSE", "NRSE", "DIFF", "PSEUDO_DIFF")
_AMP = {s.name: s for s in AMPLIFIER}


def _p(name, default, description, range=None, choices=None, dynamic=False) -> ParameterSpec:  # noqa: A002
    return ParameterSpec(name, default, description, range, choices, dynamic)


DAQ_DRIVER = (
    _p("device", "Dev1", "NI-DAQmx device name (NI MAX, or `nidaqmx.system.System.local().devices`)"),
    _p("ao_channel", "ao0", "AO channel(s) to the amplifier's input, one per axis in axis order: 'ao0', 'ao0:1', "
       "'ao0, ao1' (relative to `device`) or full names ('Dev1/ao0')"),
    _p("ai_channel", "ai0", "AI channel(s) from the position sensor, one per axis, in the same notation"),
    _p("ao_range_v", 10.0, "AO range +-this [V]; no sample outside it is ever written (clipped and counted); "
       "published as drive_limits.input_range_v", (0.01, 100.0)),
    _p("ai_range_v", 10.0, "AI range +-this [V] (the card takes its smallest range that holds it)", (0.01, 100.0)),
    _p("ai_terminal_config", "DIFF", "AI terminal configuration of the sensor input", choices=TERMINAL_CONFIGS),
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Sample rate of the AO/AI clock and of the streams [Hz] (the card may coerce "
       "it to its timebase: the rate it runs is logged and on /diagnostics)", (1.0e3, 1.0e7)),
    _p("block_size", BLOCK_SIZE, "Samples per channel per write and per read (the transfer size)", (16, 1 << 20)),
    _p("prefill_blocks", 4, "Blocks written before the AO task starts; the output FIFO then keeps this many ahead "
       "of the clock", (1, 1024)),
    _p("sensor_gain_um_per_v", 1.0, "Sensor scaling: position = gain * AI volts + offset [um/V] (non-zero)",
       (-1.0e6, 1.0e6)),
    _p("sensor_offset_um", 0.0, "Sensor scaling: position at 0 V [um]", (-1.0e6, 1.0e6)),
    _p("grpc_address", "", "host:port of an NI gRPC Device Server (or a daq_emulator); '' uses the local NI-DAQmx "
       "driver"),
    _p("rpc_timeout_s", 5.0, "gRPC only: deadline of every call that does not wait on the device; calls that wait "
       "(read, write) get their DAQmx timeout plus this [s]", (0.1, 600.0)),
    _p("realtime", True, "true: the card's clock runs on wall time; a block not there when its turn comes is not "
       "written in the past (the output holds one block, counted; a late backlog is dropped). false: "
       "wait for every block; only for a clock paced by the data (daq_emulator --clock paced): a card would "
       "underflow"),
    _p("axis_timeout_s", 1.0, "realtime false: how long a block waits for the other axes before the missing ones "
       "hold their last value (reported) [s]", (1.0e-3, 3600.0)),
    _AMP["drive_mode"],
    _AMP["model_file"],
    _p("amplifier_gain", 0.0, "Static gain of the real amplifier from its input to the drive [V/V, or C/V in charge "
       "modes]; 0 takes the model file's amplifier gain", (0.0, 1.0e6)),
    _AMP["output_voltage_limit_v"],
    _AMP["output_current_limit_a"],
    _AMP["load_capacitance_f"],
    _AMP["stop_ramp_s"],
    _p("max_block_samples", 1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    _p("wait_for_subscribers", 1, "Hold the first measured blocks until measured_position has this many "
       "subscriptions (each axis)", (0, 100)),
    _p("axes", [], "Namespaces of the axes, in channel order ([/piezo_x, /piezo_y]): one AO and one AI channel "
       "each, in one AO and one AI task; [] = the node's own namespace"),
)

register("daq_driver", DAQ_DRIVER)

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

    @property
    def n_axes(self) -> int:
        return len(self.axes)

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
        stop_ramp_s=float(v["stop_ramp_s"]))

