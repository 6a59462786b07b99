"""The NiDAQmx service's digital I/O RPCs and attributes over :class:`~piezo_daq.emulator.digital.DigitalPath`.

Importing this module adds ``CreateDIChan`` / ``CreateDOChan``, the ``ReadDigital*`` and
``WriteDigital*`` RPCs (lines, U8, U16, U32, scalar U32 and waveforms) to
:class:`~piezo_daq.emulator.servicer.NiDaqmxServicer`, and the DIO attributes (a channel's lines, the
device's lines and ports, booleans per channel) to the tables of :mod:`~piezo_daq.emulator.attributes`.
:mod:`~piezo_daq.emulator.attribute_rpcs` imports it before it answers UNIMPLEMENTED for the rest.

Layouts, as DAQmx's: ``ReadDigitalLines`` returns one byte per line, ``num_bytes_per_samp`` bytes a
sample (the widest channel's lines), grouped by channel or by sample; the integer reads and writes
carry one word a channel a sample, bit ``i`` the channel's ``i``-th line.
"""

from __future__ import annotations

import numpy as np
from ni.protobuf.types.waveform_conversion import digital_waveform_from_protobuf
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx.constants import FillMode
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.attributes import (
    CHAN_ATTRS,
    DEVICE_ATTRS,
    READ_ATTRS,
    TIMING_ATTRS,
    WRITE_ATTRS,
    Attr,
    _flat,
    _same,
)
from piezo_daq.emulator.digital import DI_MAX_RATE, di_lines, di_ports
from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.servicer import NiDaqmxServicer, oneof

__all__: list[str] = []

_BY_CHANNEL = FillMode.GROUP_BY_CHANNEL.value
# Raw attribute ids nidaqmx reads (not in the proto enum it ships: NI's server passes raw ids through).
_DI_NUM_BOOLEANS_PER_CHAN = 0x217C
_DO_NUM_BOOLEANS_PER_CHAN = 0x217F


def _create(kind: str, resp):
    def handler(self, request, context):
        grouping = oneof(request, "line_grouping_enum", 0)
        self.model.add_digital_channels(self._task(request), kind, request.lines, request.name_to_assign_to_lines,
                                        grouping)
        return resp(status=0)

    return handler


def _to_words(states: np.ndarray) -> np.ndarray:
    """(channels, n, lines) bools as (channels, n) words, bit i = line i."""
    weights = np.left_shift(np.uint64(1), np.arange(states.shape[2], dtype=np.uint64))
    return (states.astype(np.uint64) * weights).sum(axis=2)


def _from_words(words: np.ndarray, task) -> np.ndarray:
    width = max(len(c.lines) for c in task.channels)
    bits = np.arange(width, dtype=np.uint64)
    return ((words.astype(np.uint64)[..., None] >> bits) & np.uint64(1)).astype(bool)


def _layout(data: np.ndarray, layout: int) -> np.ndarray:
    """(channels, n, ...) in the wire's order: by channel, or by sample (interleaved)."""
    return data if layout == _BY_CHANNEL else np.swapaxes(data, 0, 1)


def _read(self, request, context):
    task = self._task(request)
    states, k, status = self.model.read_digital(task, request.num_samps_per_chan, request.timeout,
                                                context.is_active)
    context.set_trailing_metadata((("ni-samps-per-chan-read", str(k)),))
    return task, states, k, status


def _read_words(resp, dtype, packed: bool, size_field: str):
    def handler(self, request, context):
        task, states, k, status = _read(self, request, context)
        nch = states.shape[0]
        words = _layout(_to_words(states), oneof(request, "fill_mode_enum", _BY_CHANNEL))
        size = getattr(request, size_field)
        if size < k * nch:
            raise DaqmxStatus(DAQmxErrors.READ_BUFFER_TOO_SMALL, f"Required buffer size: {k * nch}\n"
                              f"Buffer size: {size}", samps_read=0, task_name=task.name)
        flat = words.ravel().astype(dtype)
        array = flat.tobytes() if packed else flat.tolist()
        return resp(status=status, read_array=array, samps_per_chan_read=k)

    return handler


def ReadDigitalLines(self, request, context):  # noqa: N802 - gRPC method names
    task, states, k, status = _read(self, request, context)
    nch, _, width = states.shape
    if request.array_size_in_bytes < k * nch * width:
        raise DaqmxStatus(DAQmxErrors.READ_BUFFER_TOO_SMALL, f"Required buffer size: {k * nch * width}\n"
                          f"Buffer size: {request.array_size_in_bytes}", samps_read=0, task_name=task.name)
    data = _layout(states, oneof(request, "fill_mode_enum", _BY_CHANNEL)).astype(np.uint8)
    return pb.ReadDigitalLinesResponse(status=status, read_array=data.tobytes(), samps_per_chan_read=k,
                                       num_bytes_per_samp=width)


def ReadDigitalScalarU32(self, request, context):  # noqa: N802
    task, states, k, status = _read(self, request, context)
    return pb.ReadDigitalScalarU32Response(status=status, value=int(_to_words(states)[0, 0]))


def _write(self, request, words_or_states: np.ndarray, lines: bool):
    task = self._task(request)
    nch = len(task.channels)
    n = request.num_samps_per_chan
    width = max((len(c.lines) for c in task.channels), default=1)
    per = width if lines else 1
    flat = np.asarray(words_or_states)
    if n < 0 or flat.size < n * nch * per:
        raise DaqmxStatus(DAQmxErrors.WRITE_NUM_CHANS_MISMATCH, f"Samples per channel: {n}\nChannels: {nch}\n"
                          f"Values received: {flat.size}", samps_written=0, task_name=task.name)
    flat = flat[:n * nch * per]
    layout = oneof(request, "data_layout_enum", _BY_CHANNEL)
    shape = (nch, n, per) if layout == _BY_CHANNEL else (n, nch, per)
    data = flat.reshape(shape)
    data = data if layout == _BY_CHANNEL else np.swapaxes(data, 0, 1)
    states = data.astype(bool) if lines else _from_words(data[..., 0], task)
    return self.model.write_digital(task, states)


def _write_words(resp, packed: bool, dtype):
    def handler(self, request, context):
        words = np.frombuffer(request.write_array, dtype=dtype) if packed else np.array(request.write_array)
        written = _write(self, request, words, lines=False)
        context.set_trailing_metadata((("ni-samps-per-chan-written", str(written)),))
        return resp(status=0, samps_per_chan_written=written)

    return handler


def WriteDigitalLines(self, request, context):  # noqa: N802
    written = _write(self, request, np.frombuffer(request.write_array, dtype=np.uint8), lines=True)
    context.set_trailing_metadata((("ni-samps-per-chan-written", str(written)),))
    return pb.WriteDigitalLinesResponse(status=0, samps_per_chan_written=written)


def WriteDigitalScalarU32(self, request, context):  # noqa: N802
    task = self._task(request)
    self.model.write_digital(task, _from_words(np.array([[request.value]]), task))
    return pb.WriteDigitalScalarU32Response(status=0)


def WriteDigitalWaveforms(self, request, context):  # noqa: N802
    """One ``DigitalWaveform`` a channel, signal ``i`` its line ``i`` (nitypes' signal index, bit ``i`` of the port)."""
    task = self._task(request)
    waveforms = [digital_waveform_from_protobuf(w) for w in request.waveforms]
    lines = [len(c.lines) for c in task.channels]
    if len(waveforms) != len(lines) or any(w.signal_count != m for w, m in zip(waveforms, lines, strict=False)):
        raise DaqmxStatus(DAQmxErrors.WRITE_NUM_CHANS_MISMATCH,
                          f"Channels: {len(lines)} with {lines} lines\nWaveforms: {len(waveforms)} with "
                          f"{[w.signal_count for w in waveforms]} signals", samps_written=0, task_name=task.name)
    n = min((w.sample_count for w in waveforms), default=0)
    states = np.zeros((len(lines), n, max(lines, default=1)), dtype=bool)
    for c, w in enumerate(waveforms):
        for i in range(lines[c]):
            states[c, :, i] = w.signals[i].data[:n] != 0
    written = self.model.write_digital(task, states)
    context.set_trailing_metadata((("ni-samps-per-chan-written", str(written)),))
    return pb.WriteDigitalWaveformsResponse(status=0, samps_per_chan_written=written)


_RPCS = {
    "CreateDIChan": _create("di", pb.CreateDIChanResponse),
    "CreateDOChan": _create("do", pb.CreateDOChanResponse),
    "ReadDigitalLines": ReadDigitalLines,
    "ReadDigitalU8": _read_words(pb.ReadDigitalU8Response, np.uint8, True, "array_size_in_samps"),
    "ReadDigitalU16": _read_words(pb.ReadDigitalU16Response, np.uint16, False, "array_size_in_samps"),
    "ReadDigitalU32": _read_words(pb.ReadDigitalU32Response, np.uint32, False, "array_size_in_samps"),
    "ReadDigitalScalarU32": ReadDigitalScalarU32,
    "WriteDigitalLines": WriteDigitalLines,
    "WriteDigitalU8": _write_words(pb.WriteDigitalU8Response, True, np.uint8),
    "WriteDigitalU16": _write_words(pb.WriteDigitalU16Response, False, np.uint16),
    "WriteDigitalU32": _write_words(pb.WriteDigitalU32Response, False, np.uint32),
    "WriteDigitalScalarU32": WriteDigitalScalarU32,
    "WriteDigitalWaveforms": WriteDigitalWaveforms,
}


def _num_lines(emu, t, cs) -> int:
    return _same([len(c.lines) for c in cs], t)


def _booleans_per_chan(emu, t) -> int:
    return max((len(c.lines) for c in t.channels), default=0)


def _install() -> None:
    for name, handler in _RPCS.items():
        handler.__name__ = name
        setattr(NiDaqmxServicer, name, handler)
    CHAN_ATTRS[pb.CHANNEL_ATTRIBUTE_DI_NUM_LINES] = Attr("UInt32", _num_lines)
    CHAN_ATTRS[pb.CHANNEL_ATTRIBUTE_DO_NUM_LINES] = Attr("UInt32", _num_lines)
    READ_ATTRS[_DI_NUM_BOOLEANS_PER_CHAN] = Attr("UInt32", _booleans_per_chan, running_ok=True)
    WRITE_ATTRS[_DO_NUM_BOOLEANS_PER_CHAN] = Attr("UInt32", _booleans_per_chan, running_ok=True)
    for attr, names in ((pb.DEVICE_ATTRIBUTE_DI_LINES, di_lines), (pb.DEVICE_ATTRIBUTE_DO_LINES, di_lines),
                        (pb.DEVICE_ATTRIBUTE_DI_PORTS, di_ports), (pb.DEVICE_ATTRIBUTE_DO_PORTS, di_ports)):
        DEVICE_ATTRS[attr] = Attr("String", lambda emu, d, names=names: _flat(names(d.spec.name)))
    max_rate = TIMING_ATTRS[pb.TIMING_ATTRIBUTE_SAMP_CLK_MAX_RATE]
    TIMING_ATTRS[pb.TIMING_ATTRIBUTE_SAMP_CLK_MAX_RATE] = Attr(
        "Double", lambda emu, t: DI_MAX_RATE if t.kind in ("di", "do") else max_rate.get(emu, t))
    analog = WRITE_ATTRS[pb.WRITE_ATTRIBUTE_TOTAL_SAMP_PER_CHAN_GENERATED]
    WRITE_ATTRS[pb.WRITE_ATTRIBUTE_TOTAL_SAMP_PER_CHAN_GENERATED] = Attr(
        "UInt64", lambda emu, t: t.acquired if t.kind == "do" else analog.get(emu, t), running_ok=True, live=True)
    DEVICE_ATTRS[pb.DEVICE_ATTRIBUTE_DI_MAX_RATE] = Attr("Double", lambda emu, d: DI_MAX_RATE)
    DEVICE_ATTRS[pb.DEVICE_ATTRIBUTE_DO_MAX_RATE] = Attr("Double", lambda emu, d: DI_MAX_RATE)


_install()
