"""DAQmx attributes of the emulated cards: one table per scope, each entry an :class:`Attr`.

Scopes: system, device, physical channel, task, channel, timing, trigger, read, write, buffer; an
:class:`Attr` holds its value type, getter and setter on the
:class:`~piezo_daq.emulator.device.DeviceModel`'s objects.

The gRPC server generates its ``Get/Set/Reset<Scope>Attribute<Type>`` handlers from these tables; an
attribute that is not in them is a DAQmx error naming the property ("not emulated").
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx.constants import (
    AcquisitionType,
    Edge,
    OverwriteMode,
    ReadRelativeTo,
    RegenerationMode,
    ResolutionType,
    SampleTimingType,
    TerminalConfiguration,
    TriggerType,
    UsageTypeAI,
    UsageTypeAO,
    WriteRelativeTo,
)
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.device import DeviceModel
from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.spec import DeviceSpec
from piezo_daq.emulator.tasks import Channel, Task, norm_name, pick_ai_range

__all__ = ["BUFFER_ATTRS", "CHAN_ATTRS", "DEVICE_ATTRS", "PHYSCHAN_ATTRS", "READ_ATTRS", "SYSTEM_ATTRS",
           "TASK_ATTRS", "TIMING_ATTRS", "TRIGGER_ATTRS", "WRITE_ATTRS", "Attr", "attribute_name", "set_rate",
           "summarize", "term_cfg"]

# Attribute that nidaqmx >= 24.5 reads for READ_ALL_AVAILABLE; not in the proto enum shipped with
# nidaqmx 1.7.0 (NI's server passes raw ids through).
READ_ATTRIBUTE_DEFAULT_NUM_SAMPS = 0x31E8

# DAQmx bitfield values of PhysicalChan AI/AO TermCfgs.
_TERM_CFG_BITS = {TerminalConfiguration.RSE: 1, TerminalConfiguration.NRSE: 2, TerminalConfiguration.DIFF: 4,
                  TerminalConfiguration.PSEUDO_DIFF: 8}


def _build_attr_names() -> dict[int, str]:
    names: dict[int, str] = {}
    enums = sorted(pb.DESCRIPTOR.enum_types_by_name.values(), key=lambda e: "Reset" in e.name)
    for enum in enums:  # typed enums first: they carry the nicer names
        if not enum.name.endswith("Attribute"):
            continue
        for v in enum.values:
            if v.number and "UNSPECIFIED" not in v.name:
                names.setdefault(v.number, v.name)
    names.setdefault(READ_ATTRIBUTE_DEFAULT_NUM_SAMPS, "READ_ATTRIBUTE_DEFAULT_NUM_SAMPS_TO_READ")
    return names


_ATTR_NAMES = _build_attr_names()


def attribute_name(attr: int) -> str:
    """``NAME(0xID)`` of an attribute id, for logs and error texts."""
    return f"{_ATTR_NAMES.get(attr, 'UNKNOWN_ATTRIBUTE')}(0x{attr:X})"


def summarize(request) -> str:
    """One line of a request's fields (enums and attribute ids by name), for the RPC log."""
    parts = []
    desc = request.DESCRIPTOR
    for fd, value in request.ListFields():
        if fd.message_type is not None and fd.message_type.name == "Session":
            parts.append(f"{fd.name}={value.name!r}")
        elif fd.is_repeated and fd.message_type is not None:  # e.g. waveforms: their count and lengths
            sizes = [len(getattr(v, "y_data", ())) for v in value]
            parts.append(f"{fd.name}=<{len(value)} {fd.message_type.name}, {sizes} values>")
        elif fd.is_repeated:
            parts.append(f"{fd.name}=<{len(value)} values>" if len(value) > 8 else f"{fd.name}={list(value)}")
        elif fd.name in ("attribute", "attribute_raw"):
            parts.append(f"attribute={attribute_name(value)}")
        elif fd.name.endswith("_raw") and fd.name[:-4] in desc.fields_by_name:
            enum = desc.fields_by_name[fd.name[:-4]].enum_type
            ev = enum.values_by_number.get(value) if enum is not None else None
            parts.append(f"{fd.name[:-4]}={ev.name if ev else value}")
        elif fd.enum_type is not None:
            ev = fd.enum_type.values_by_number.get(value)
            parts.append(f"{fd.name}={ev.name if ev else value}")
        else:
            parts.append(f"{fd.name}={value!r}")
    return ", ".join(parts)


def _same(values: list, task: Task):
    if not values:
        raise DaqmxStatus(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST, "No channels.", task_name=task.name)
    first = values[0]
    if any(v != first for v in values[1:]):
        raise DaqmxStatus(DAQmxErrors.PRPTY_GET_SPECD_ACTIVE_CHAN_FAILED_DUE_TO_DIFFT_VALS, task_name=task.name)
    return first


def _flat(names: Iterable[str]) -> str:
    return ", ".join(names)


class Attr:
    """One attribute: value type plus getter/setter on its scope's target."""

    def __init__(
        self, vtype: str, get: Callable, set_: Callable | None = None, running_ok: bool = False, live: bool = False
    ) -> None:
        self.vtype = vtype
        self.get = get
        self.set = set_
        self.running_ok = running_ok
        self.live = live  # depends on the sample clock: advance the devices first


def set_rate(emu: DeviceModel, task: Task, v) -> None:
    """Requested rate, and the rate the card makes of it (timebase / integer divisor)."""
    task.rate = float(v) if v is not None else 1000.0
    dev = task.devices[0] if task.devices else None
    task.actual_rate = emu.coerce_rate(dev.spec, task.rate) if dev else task.rate


def _set_limit(task: Task, chans: list[Channel], which: str, v) -> None:
    for ch in chans:
        lo, hi = (ch.min_val, ch.max_val)
        lo, hi = (float(v), hi) if which == "min" else (lo, float(v))
        if ch.kind == "ai":
            pick_ai_range(ch.device.spec, *(ch.thermo.volts_for(lo, hi, task.name) if ch.thermo else (lo, hi)))
        else:
            r = ch.device.spec.ao_range
            if lo < r[0] - 1e-12 or hi > r[1] + 1e-12:
                raise DaqmxStatus(
                    DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Property: AO.Min/AO.Max {lo}..{hi}", task_name=task.name
                )
        ch.min_val, ch.max_val = lo, hi


def _chan(key: str) -> Callable:
    return lambda emu, task, chans: _same([getattr(c, key) for c in chans], task)


def _thermo(key: str) -> Callable:
    """A thermocouple scale's field; on another channel DAQmx's error for a property that does not apply."""

    def get(emu, task, chans):
        if any(c.thermo is None for c in chans):
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"Property: AI.Thrmcpl.{key}\nNot a thermocouple channel.", task_name=task.name)
        return _same([getattr(c.thermo, key) for c in chans], task)

    return get


_A = pb  # attribute enum values live at module level of the generated pb2

SYSTEM_ATTRS: dict[int, Attr] = {
    _A.SYSTEM_ATTRIBUTE_DEV_NAMES: Attr("String", lambda emu, _: _flat(d.spec.name for d in emu.devices.values())),
    _A.SYSTEM_ATTRIBUTE_NIDAQ_MAJOR_VERSION: Attr("UInt32", lambda emu, _: emu.driver_version[0]),
    _A.SYSTEM_ATTRIBUTE_NIDAQ_MINOR_VERSION: Attr("UInt32", lambda emu, _: emu.driver_version[1]),
    _A.SYSTEM_ATTRIBUTE_NIDAQ_UPDATE_VERSION: Attr("UInt32", lambda emu, _: emu.driver_version[2]),
    _A.SYSTEM_ATTRIBUTE_TASKS: Attr("String", lambda emu, _: ""),
    _A.SYSTEM_ATTRIBUTE_GLOBAL_CHANS: Attr("String", lambda emu, _: ""),
    _A.SYSTEM_ATTRIBUTE_SCALES: Attr("String", lambda emu, _: ""),
}

DEVICE_ATTRS: dict[int, Attr] = {
    _A.DEVICE_ATTRIBUTE_PRODUCT_TYPE: Attr("String", lambda emu, d: d.spec.product_type),
    _A.DEVICE_ATTRIBUTE_PRODUCT_NUM: Attr("UInt32", lambda emu, d: d.spec.product_num),
    _A.DEVICE_ATTRIBUTE_SERIAL_NUM: Attr("UInt32", lambda emu, d: d.spec.serial_num),
    _A.DEVICE_ATTRIBUTE_PRODUCT_CATEGORY: Attr("Int32", lambda emu, d: d.spec.product_category.value),
    _A.DEVICE_ATTRIBUTE_BUS_TYPE: Attr("Int32", lambda emu, d: d.spec.bus_type.value),
    _A.DEVICE_ATTRIBUTE_IS_SIMULATED: Attr("Bool", lambda emu, d: d.spec.is_simulated),
    _A.DEVICE_ATTRIBUTE_AO_PHYSICAL_CHANS: Attr("String", lambda emu, d: _flat(d.spec.ao_channel_names())),
    _A.DEVICE_ATTRIBUTE_AI_PHYSICAL_CHANS: Attr("String", lambda emu, d: _flat(d.spec.ai_channel_names())),
    _A.DEVICE_ATTRIBUTE_DI_LINES: Attr("String", lambda emu, d: ""),
    _A.DEVICE_ATTRIBUTE_DO_LINES: Attr("String", lambda emu, d: ""),
    _A.DEVICE_ATTRIBUTE_DI_PORTS: Attr("String", lambda emu, d: ""),
    _A.DEVICE_ATTRIBUTE_DO_PORTS: Attr("String", lambda emu, d: ""),
    _A.DEVICE_ATTRIBUTE_CI_PHYSICAL_CHANS: Attr("String", lambda emu, d: ""),
    _A.DEVICE_ATTRIBUTE_CO_PHYSICAL_CHANS: Attr("String", lambda emu, d: ""),
    _A.DEVICE_ATTRIBUTE_TERMINALS: Attr("String", lambda emu, d: _flat(d.spec.terminals())),
    _A.DEVICE_ATTRIBUTE_AO_SAMP_CLK_SUPPORTED: Attr("Bool", lambda emu, d: True),
    _A.DEVICE_ATTRIBUTE_ANLG_TRIG_SUPPORTED: Attr("Bool", lambda emu, d: False),
    _A.DEVICE_ATTRIBUTE_AI_SIMULTANEOUS_SAMPLING_SUPPORTED: Attr("Bool", lambda emu, d: False),
    _A.DEVICE_ATTRIBUTE_AO_MAX_RATE: Attr("Double", lambda emu, d: d.spec.ao_max_rate),
    _A.DEVICE_ATTRIBUTE_AO_MIN_RATE: Attr("Double", lambda emu, d: d.spec.ao_min_rate),
    _A.DEVICE_ATTRIBUTE_AI_MAX_SINGLE_CHAN_RATE: Attr("Double", lambda emu, d: d.spec.ai_max_single_chan_rate),
    _A.DEVICE_ATTRIBUTE_AI_MAX_MULTI_CHAN_RATE: Attr("Double", lambda emu, d: d.spec.ai_max_multi_chan_rate),
    _A.DEVICE_ATTRIBUTE_AI_MIN_RATE: Attr("Double", lambda emu, d: d.spec.ai_min_rate),
    _A.DEVICE_ATTRIBUTE_AI_VOLTAGE_RNGS: Attr("DoubleArray", lambda emu, d: [v for r in d.spec.ai_ranges for v in r]),
    _A.DEVICE_ATTRIBUTE_AO_VOLTAGE_RNGS: Attr("DoubleArray", lambda emu, d: list(d.spec.ao_range)),
    _A.DEVICE_ATTRIBUTE_AI_SUPPORTED_MEAS_TYPES: Attr(
        "Int32Array", lambda emu, d: [UsageTypeAI.VOLTAGE.value, UsageTypeAI.TEMPERATURE_THERMOCOUPLE.value]),
    _A.DEVICE_ATTRIBUTE_AO_SUPPORTED_OUTPUT_TYPES: Attr("Int32Array", lambda emu, d: [UsageTypeAO.VOLTAGE.value]),
    _A.DEVICE_ATTRIBUTE_NUM_DMA_CHANS: Attr("UInt32", lambda emu, d: 6),
}


def _phys_term_cfgs(emu, target) -> int:
    dev, kind, _ = target
    if kind == "ao":
        return _TERM_CFG_BITS[TerminalConfiguration.RSE]
    return sum(_TERM_CFG_BITS[t] for t in dev.spec.ai_term_cfgs)


PHYSCHAN_ATTRS: dict[int, Attr] = {
    _A.PHYSICALCHANNEL_ATTRIBUTE_PHYSICAL_CHAN_AI_TERM_CFGS: Attr("Int32", _phys_term_cfgs),
    _A.PHYSICALCHANNEL_ATTRIBUTE_PHYSICAL_CHAN_AO_TERM_CFGS: Attr("Int32", _phys_term_cfgs),
    _A.PHYSICALCHANNEL_ATTRIBUTE_PHYSICAL_CHAN_AI_SUPPORTED_MEAS_TYPES: Attr(
        "Int32Array",
        lambda emu, t: [UsageTypeAI.VOLTAGE.value, UsageTypeAI.TEMPERATURE_THERMOCOUPLE.value] if t[1] == "ai" else [],
    ),
    _A.PHYSICALCHANNEL_ATTRIBUTE_PHYSICAL_CHAN_AO_SUPPORTED_OUTPUT_TYPES: Attr(
        "Int32Array", lambda emu, t: [UsageTypeAO.VOLTAGE.value] if t[1] == "ao" else []
    ),
}

TASK_ATTRS: dict[int, Attr] = {
    _A.TASK_ATTRIBUTE_NAME: Attr("String", lambda emu, t: t.name, running_ok=True),
    _A.TASK_ATTRIBUTE_CHANNELS: Attr("String", lambda emu, t: _flat(c.name for c in t.channels)),
    _A.TASK_ATTRIBUTE_NUM_CHANS: Attr("UInt32", lambda emu, t: len(t.channels)),
    _A.TASK_ATTRIBUTE_DEVICES: Attr("String", lambda emu, t: _flat(d.spec.name for d in t.devices)),
    _A.TASK_ATTRIBUTE_NUM_DEVICES: Attr("UInt32", lambda emu, t: len(t.devices)),
    _A.TASK_ATTRIBUTE_COMPLETE: Attr("Bool", lambda emu, t: (not t.running) or t.done, live=True),
}

CHAN_ATTRS: dict[int, Attr] = {
    _A.CHANNEL_ATTRIBUTE_CHAN_TYPE: Attr("Int32", _chan("chan_type")),
    _A.CHANNEL_ATTRIBUTE_PHYSICAL_CHAN_NAME: Attr("String", lambda emu, t, cs: _flat(c.physical for c in cs)),
    _A.CHANNEL_ATTRIBUTE_CHAN_DESCR: Attr(
        "String", _chan("description"), lambda emu, t, cs, v: [setattr(c, "description", v or "") for c in cs]
    ),
    _A.CHANNEL_ATTRIBUTE_AO_MAX: Attr(
        "Double", _chan("max_val"), lambda emu, t, cs, v: _set_limit(t, cs, "max", 10.0 if v is None else v)
    ),
    _A.CHANNEL_ATTRIBUTE_AO_MIN: Attr(
        "Double", _chan("min_val"), lambda emu, t, cs, v: _set_limit(t, cs, "min", -10.0 if v is None else v)
    ),
    _A.CHANNEL_ATTRIBUTE_AI_MAX: Attr(
        "Double", _chan("max_val"), lambda emu, t, cs, v: _set_limit(t, cs, "max", 5.0 if v is None else v)
    ),
    _A.CHANNEL_ATTRIBUTE_AI_MIN: Attr(
        "Double", _chan("min_val"), lambda emu, t, cs, v: _set_limit(t, cs, "min", -5.0 if v is None else v)
    ),
    _A.CHANNEL_ATTRIBUTE_AO_OUTPUT_TYPE: Attr("Int32", lambda emu, t, cs: UsageTypeAO.VOLTAGE.value),
    _A.CHANNEL_ATTRIBUTE_AI_MEAS_TYPE: Attr("Int32", lambda emu, t, cs: _same(
        [(UsageTypeAI.TEMPERATURE_THERMOCOUPLE if c.thermo else UsageTypeAI.VOLTAGE).value for c in cs], t)),
    _A.CHANNEL_ATTRIBUTE_AI_TEMP_UNITS: Attr("Int32", _thermo("units")),
    _A.CHANNEL_ATTRIBUTE_AI_THRMCPL_TYPE: Attr("Int32", _thermo("tc_type")),
    _A.CHANNEL_ATTRIBUTE_AI_THRMCPL_CJC_SRC: Attr("Int32", _thermo("cjc_source")),
    _A.CHANNEL_ATTRIBUTE_AI_THRMCPL_CJC_VAL: Attr("Double", _thermo("cjc_val")),
    _A.CHANNEL_ATTRIBUTE_AI_THRMCPL_CJC_CHAN: Attr("String", _thermo("cjc_channel")),
    _A.CHANNEL_ATTRIBUTE_AO_VOLTAGE_UNITS: Attr("Int32", _chan("units")),
    _A.CHANNEL_ATTRIBUTE_AI_VOLTAGE_UNITS: Attr("Int32", _chan("units")),
    _A.CHANNEL_ATTRIBUTE_AO_RESOLUTION: Attr("Double", lambda emu, t, cs: float(_same([c.bits for c in cs], t))),
    _A.CHANNEL_ATTRIBUTE_AI_RESOLUTION: Attr("Double", lambda emu, t, cs: float(_same([c.bits for c in cs], t))),
    _A.CHANNEL_ATTRIBUTE_AO_RESOLUTION_UNITS: Attr("Int32", lambda emu, t, cs: ResolutionType.BITS.value),
    _A.CHANNEL_ATTRIBUTE_AI_RESOLUTION_UNITS: Attr("Int32", lambda emu, t, cs: ResolutionType.BITS.value),
    _A.CHANNEL_ATTRIBUTE_AO_DAC_RNG_HIGH: Attr("Double", lambda emu, t, cs: _same([c.hw_range[1] for c in cs], t)),
    _A.CHANNEL_ATTRIBUTE_AO_DAC_RNG_LOW: Attr("Double", lambda emu, t, cs: _same([c.hw_range[0] for c in cs], t)),
    _A.CHANNEL_ATTRIBUTE_AI_RNG_HIGH: Attr("Double", lambda emu, t, cs: _same([c.hw_range[1] for c in cs], t)),
    _A.CHANNEL_ATTRIBUTE_AI_RNG_LOW: Attr("Double", lambda emu, t, cs: _same([c.hw_range[0] for c in cs], t)),
    _A.CHANNEL_ATTRIBUTE_AO_TERM_CFG: Attr("Int32", lambda emu, t, cs: TerminalConfiguration.RSE.value),
    _A.CHANNEL_ATTRIBUTE_AI_TERM_CFG: Attr(
        "Int32",
        _chan("term_cfg"),
        lambda emu, t, cs, v: [setattr(c, "term_cfg", term_cfg(c.device.spec, v)) for c in cs],
    ),
}


def term_cfg(spec: DeviceSpec, value) -> int:
    """The terminal configuration a channel gets for a requested value (DEFAULT: the card's default)."""
    if value is None or value == TerminalConfiguration.DEFAULT.value:
        return spec.ai_default_term_cfg.value
    try:
        cfg = TerminalConfiguration(value)
    except ValueError:
        cfg = None
    if cfg not in spec.ai_term_cfgs:
        raise DaqmxStatus(
            DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
            f"Property: AI.TermCfg\nRequested Value: {value}\nPossible Values: {[t.name for t in spec.ai_term_cfgs]}",
        )
    return cfg.value


def _set(field: str, default, conv=lambda v: v) -> Callable:
    return lambda emu, t, v: setattr(t, field, default if v is None else conv(v))


def _set_samp_per_chan(emu, t: Task, v) -> None:
    t.samps_per_chan = 1000 if v is None else int(v)


TIMING_ATTRS: dict[int, Attr] = {
    _A.TIMING_ATTRIBUTE_SAMP_CLK_RATE: Attr(
        "Double", lambda emu, t: t.actual_rate if norm_name(t.clk_src) in ("", "onboardclock") else t.rate, set_rate
    ),
    _A.TIMING_ATTRIBUTE_SAMP_CLK_SRC: Attr("String", lambda emu, t: t.clk_src or "OnboardClock", _set("clk_src", "")),
    _A.TIMING_ATTRIBUTE_SAMP_CLK_ACTIVE_EDGE: Attr(
        "Int32", lambda emu, t: t.active_edge, _set("active_edge", Edge.RISING.value, int)
    ),
    _A.TIMING_ATTRIBUTE_SAMP_QUANT_SAMP_MODE: Attr(
        "Int32", lambda emu, t: t.sample_mode, _set("sample_mode", AcquisitionType.FINITE.value, int)
    ),
    _A.TIMING_ATTRIBUTE_SAMP_QUANT_SAMP_PER_CHAN: Attr("UInt64", lambda emu, t: t.samps_per_chan, _set_samp_per_chan),
    _A.TIMING_ATTRIBUTE_SAMP_TIMING_TYPE: Attr(
        "Int32", lambda emu, t: t.timing_type, _set("timing_type", SampleTimingType.ON_DEMAND.value, int)
    ),
    _A.TIMING_ATTRIBUTE_SAMP_CLK_MAX_RATE: Attr(
        "Double",
        lambda emu, t: (
            t.devices[0].spec.ao_max_rate
            if t.kind == "ao"
            else (
                t.devices[0].spec.ai_max_single_chan_rate
                if len(t.channels) == 1
                else t.devices[0].spec.ai_max_multi_chan_rate / len(t.channels)
            )
        )
        if t.devices
        else 0.0,
    ),
    _A.TIMING_ATTRIBUTE_SAMP_CLK_TIMEBASE_RATE: Attr(
        "Double", lambda emu, t: t.devices[0].spec.timebase_hz if t.devices else 0.0
    ),
    _A.TIMING_ATTRIBUTE_SAMP_CLK_TERM: Attr(
        "String", lambda emu, t: f"/{t.devices[0].spec.name}/{t.kind}/SampleClock" if t.devices else ""
    ),
}

TRIGGER_ATTRS: dict[int, Attr] = {
    _A.TRIGGER_ATTRIBUTE_START_TRIG_TYPE: Attr(
        "Int32", lambda emu, t: t.trig_type, _set("trig_type", TriggerType.NONE.value, int)
    ),
    _A.TRIGGER_ATTRIBUTE_DIG_EDGE_START_TRIG_SRC: Attr("String", lambda emu, t: t.trig_src, _set("trig_src", "")),
    _A.TRIGGER_ATTRIBUTE_DIG_EDGE_START_TRIG_EDGE: Attr(
        "Int32", lambda emu, t: t.trig_edge, _set("trig_edge", Edge.RISING.value, int)
    ),
    _A.TRIGGER_ATTRIBUTE_START_TRIG_RETRIGGERABLE: Attr(
        "Bool", lambda emu, t: t.retriggerable, _set("retriggerable", False, bool)
    ),
    _A.TRIGGER_ATTRIBUTE_REF_TRIG_TYPE: Attr(
        "Int32", lambda emu, t: t.ref_type, _set("ref_type", TriggerType.NONE.value, int)
    ),
    _A.TRIGGER_ATTRIBUTE_DIG_EDGE_REF_TRIG_SRC: Attr("String", lambda emu, t: t.ref_src, _set("ref_src", "")),
    _A.TRIGGER_ATTRIBUTE_DIG_EDGE_REF_TRIG_EDGE: Attr(
        "Int32", lambda emu, t: t.ref_edge, _set("ref_edge", Edge.RISING.value, int)
    ),
    _A.TRIGGER_ATTRIBUTE_REF_TRIG_PRETRIG_SAMPLES: Attr("UInt32", lambda emu, t: t.pretrig, _set("pretrig", 0, int)),
    _A.TRIGGER_ATTRIBUTE_START_TRIG_TERM: Attr(
        "String", lambda emu, t: f"/{t.devices[0].spec.name}/{t.kind}/StartTrigger" if t.devices else ""
    ),
}


def _default_read_count(emu, t: Task) -> int:
    if t.continuous or t.read_all_avail:
        return t.ai_available() if t.running else 0
    return t.samps_per_chan


READ_ATTRS: dict[int, Attr] = {
    _A.READ_ATTRIBUTE_AVAIL_SAMP_PER_CHAN: Attr(
        "UInt32", lambda emu, t: t.ai_available() if t.running else 0, running_ok=True, live=True
    ),
    _A.READ_ATTRIBUTE_NUM_CHANS: Attr("UInt32", lambda emu, t: len(t.channels), running_ok=True),
    _A.READ_ATTRIBUTE_CURR_READ_POS: Attr("UInt64", lambda emu, t: t.read_pos, running_ok=True, live=True),
    _A.READ_ATTRIBUTE_TOTAL_SAMP_PER_CHAN_ACQUIRED: Attr(
        "UInt64", lambda emu, t: t.acquired, running_ok=True, live=True
    ),
    _A.READ_ATTRIBUTE_OVERWRITE: Attr(
        "Int32", lambda emu, t: t.overwrite, _set("overwrite", OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value, int)
    ),
    _A.READ_ATTRIBUTE_RELATIVE_TO: Attr(
        "Int32",
        lambda emu, t: t.read_relative_to,
        _set("read_relative_to", ReadRelativeTo.CURRENT_READ_POSITION.value, int),
    ),
    _A.READ_ATTRIBUTE_OFFSET: Attr("Int32", lambda emu, t: t.read_offset, _set("read_offset", 0, int)),
    _A.READ_ATTRIBUTE_AUTO_START: Attr(
        "Bool", lambda emu, t: t.read_auto_start, _set("read_auto_start", True, bool), running_ok=True
    ),
    _A.READ_ATTRIBUTE_READ_ALL_AVAIL_SAMP: Attr(
        "Bool", lambda emu, t: t.read_all_avail, _set("read_all_avail", False, bool), running_ok=True
    ),
    _A.READ_ATTRIBUTE_CHANNELS_TO_READ: Attr(
        "String",
        lambda emu, t: _flat(c.name for c in (t.read_chans or t.channels)),
        lambda emu, t, v: setattr(t, "read_chans", t.select(v) if v else None),
        running_ok=True,
    ),
    _A.READ_ATTRIBUTE_OVERLOADED_CHANS_EXIST: Attr("Bool", lambda emu, t: False, running_ok=True),
    READ_ATTRIBUTE_DEFAULT_NUM_SAMPS: Attr("UInt32", _default_read_count, running_ok=True, live=True),
}

WRITE_ATTRS: dict[int, Attr] = {
    _A.WRITE_ATTRIBUTE_REGEN_MODE: Attr(
        "Int32", lambda emu, t: t.regen_mode, _set("regen_mode", RegenerationMode.ALLOW_REGENERATION.value, int)
    ),
    _A.WRITE_ATTRIBUTE_NUM_CHANS: Attr("UInt32", lambda emu, t: len(t.channels), running_ok=True),
    _A.WRITE_ATTRIBUTE_SPACE_AVAIL: Attr("UInt32", lambda emu, t: t.space_avail(), running_ok=True, live=True),
    _A.WRITE_ATTRIBUTE_CURR_WRITE_POS: Attr(
        "UInt64",
        lambda emu, t: t.engine.written if t.engine else sum(p.shape[1] for p in t.pending),
        running_ok=True,
        live=True,
    ),
    _A.WRITE_ATTRIBUTE_TOTAL_SAMP_PER_CHAN_GENERATED: Attr(
        "UInt64", lambda emu, t: t.engine.generated if t.engine else 0, running_ok=True, live=True
    ),
    _A.WRITE_ATTRIBUTE_RELATIVE_TO: Attr(
        "Int32",
        lambda emu, t: t.write_relative_to,
        _set("write_relative_to", WriteRelativeTo.CURRENT_WRITE_POSITION.value, int),
    ),
    _A.WRITE_ATTRIBUTE_OFFSET: Attr("Int32", lambda emu, t: t.write_offset, _set("write_offset", 0, int)),
}

BUFFER_ATTRS: dict[int, Attr] = {
    _A.BUFFER_ATTRIBUTE_OUTPUT_BUF_SIZE: Attr(
        "UInt32",
        lambda emu, t: t.engine.cap
        if t.engine
        else (t.out_buf_size or max(t.samps_per_chan, sum(p.shape[1] for p in t.pending))),
        _set("out_buf_size", None, int),
    ),
    _A.BUFFER_ATTRIBUTE_INPUT_BUF_SIZE: Attr(
        "UInt32",
        lambda emu, t: t.ai_buf.shape[1] if t.ai_buf is not None else t.ai_capacity(),
        _set("in_buf_size", None, int),
    ),
    _A.BUFFER_ATTRIBUTE_OUTPUT_ONBRD_BUF_SIZE: Attr(
        "UInt32", lambda emu, t: t.devices[0].spec.ao_onboard_buf if t.devices else 0
    ),
    _A.BUFFER_ATTRIBUTE_INPUT_ONBRD_BUF_SIZE: Attr(
        "UInt32", lambda emu, t: t.devices[0].spec.ai_onboard_buf if t.devices else 0
    ),
}


