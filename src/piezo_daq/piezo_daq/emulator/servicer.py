"""The ``nidaqmx_grpc.NiDAQmx`` service's RPCs over the device model: sessions, channels, timing, streams.

:class:`NiDaqmxServicer` implements the part of the service (the stubs ship inside the ``nidaqmx``
package) that the driver and common streaming AO/AI use of ``nidaqmx`` need: system and device
discovery, channels (AO and AI voltage, AI thermocouple: :mod:`~piezo_daq.emulator.thermocouple`),
sample-clock timing, digital edge start and reference triggers
(:mod:`~piezo_daq.emulator.triggers`), start/stop/clear, buffered writes and
reads (also as waveforms), ``GetErrorString`` and the DAQmx events (server-streaming: every N samples, done, the sample
clock's signal event; :mod:`~piezo_daq.emulator.events`). The attribute RPCs and UNIMPLEMENTED for
the rest are added to it by :mod:`piezo_daq.emulator.attribute_rpcs`; :mod:`piezo_daq.emulator.server`
serves it.
"""

from __future__ import annotations

import datetime

import grpc
import hightime
import numpy as np
import session_pb2
from ni.protobuf.types import precision_timestamp_conversion, waveform_pb2
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.constants import (
    AcquisitionType,
    Edge,
    FillMode,
    SampleTimingType,
    TaskMode,
    TerminalConfiguration,
    TriggerType,
    VoltageUnits,
    WaveformAttributeMode,
)
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator.attributes import (
    set_rate,
    term_cfg,
)
from piezo_daq.emulator.device import DeviceModel
from piezo_daq.emulator.errors import DaqmxStatus, error_string
from piezo_daq.emulator.events import DONE, EVENT_KINDS, SIGNAL, EventRegistration
from piezo_daq.emulator.tasks import Channel, Task, assigned_channel_names, norm_name, pick_ai_range
from piezo_daq.emulator.thermocouple import Thermocouple, thermocouple_channel

__all__ = ["SERVICE", "SERVICE_FULL_NAME", "GrpcAbort", "NiDaqmxServicer", "oneof", "packed_doubles"]


SERVICE = pb.DESCRIPTOR.services_by_name["NiDAQmx"]
SERVICE_FULL_NAME = SERVICE.full_name  # "nidaqmx_grpc.NiDAQmx"


class GrpcAbort(Exception):
    """A non-DAQmx gRPC failure (session errors, UNIMPLEMENTED ...)."""

    def __init__(self, code: grpc.StatusCode, details: str):
        super().__init__(details)
        self.code = code
        self.details = details


def oneof(request, group: str, default=None):
    which = request.WhichOneof(group)
    return getattr(request, which) if which else default


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def packed_doubles(field_number: int, values: np.ndarray) -> bytes:
    """``values`` as a packed ``repeated double`` field of protobuf's wire format (little-endian IEEE 754).

    Parsed into a message (``MergeFromString``), it fills the field with one copy of the bytes, where
    building the field from a list or an array converts every sample to a Python float and back
    (about 120 ns a sample; the read path's largest per-sample cost in the emulator).
    """
    raw = np.ascontiguousarray(values, dtype="<f8").tobytes()
    if not raw:
        return b""  # an empty packed field is not sent at all
    return _varint(field_number << 3 | 2) + _varint(len(raw)) + raw  # wire type 2: length-delimited


_READ_ARRAY = pb.ReadAnalogF64Response.DESCRIPTOR.fields_by_name["read_array"].number


class NiDaqmxServicer(pb_grpc.NiDAQmxServicer):
    """The emulated RPCs. Every handler runs under the model's lock (the interceptor takes it)."""

    def __init__(self, model: DeviceModel):
        self.model = model

    def _task(self, request) -> Task:
        return self.model.task(request.task.name)

    # -- sessions -------------------------------------------------------------------------
    def CreateTask(self, request, context):  # noqa: N802 - gRPC method names
        model = self.model
        name = request.session_name
        behavior = request.initialization_behavior
        existing = model.sessions.get(name) if name else None
        if behavior == session_pb2.SESSION_INITIALIZATION_BEHAVIOR_INITIALIZE_NEW and existing is not None:
            raise GrpcAbort(grpc.StatusCode.ALREADY_EXISTS, f"Cannot initialize '{name}' when a session already "
                             "exists.")
        if behavior == session_pb2.SESSION_INITIALIZATION_BEHAVIOR_ATTACH_TO_EXISTING and existing is None:
            raise GrpcAbort(grpc.StatusCode.FAILED_PRECONDITION,
                             f"Cannot attach to '{name}' because a session has not been initialized.")
        session, created = model.create_task(name)
        return pb.CreateTaskResponse(status=0, task=session_pb2.Session(name=session), new_session_initialized=created)

    def ClearTask(self, request, context):  # noqa: N802
        self.model.clear_task(self._task(request))
        return pb.ClearTaskResponse(status=0)

    # -- channels ---------------------------------------------------------------------------
    def _add_channels(self, task: Task, kind: str, physical: str, assign: str, lo: float, hi: float, units: int,
                      custom_scale: str, term: int | None, thermo: Thermocouple | None = None) -> None:
        self.model.check_not_running(task)
        if task.kind is not None and task.kind != kind:
            raise DaqmxStatus(DAQmxErrors.MULTI_CHAN_TYPES_IN_TASK, task_name=task.name)
        if custom_scale:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] custom scales are not emulated.", task_name=task.name)
        if thermo is None and units not in (VoltageUnits.VOLTS.value, 0):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Property: Units\nRequested Value: {units}",
                              task_name=task.name)
        if lo >= hi:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Minimum {lo} is not below maximum {hi}.",
                              task_name=task.name)
        resolved = self.model.resolve_physical(physical, kind)
        names = assigned_channel_names(assign, [p for _, _, p in resolved], task.name)
        new = []
        for (dev, idx, phys), vname in zip(resolved, names, strict=True):
            if kind == "ai":
                pick_ai_range(dev.spec, *(thermo.volts_for(lo, hi, task.name) if thermo else (lo, hi)))
                cfg = term_cfg(dev.spec, term)
            else:
                r = dev.spec.ao_range
                if lo < r[0] - 1e-12 or hi > r[1] + 1e-12:
                    raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                                      f"Property: AO.Min/AO.Max\nRequested Value: {lo} .. {hi}\nDevice range: {r}\n"
                                      f"Channel Name: {vname}", task_name=task.name)
                cfg = TerminalConfiguration.RSE.value
            if any(norm_name(c.name) == norm_name(vname) for c in task.channels + new):
                raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Duplicate channel name {vname!r}.",
                                  task_name=task.name)
            units = thermo.units if thermo else VoltageUnits.VOLTS.value
            new.append(Channel(vname, phys, dev, kind, idx, lo, hi, units, cfg, thermo=thermo))
        task.channels.extend(new)
        set_rate(self.model, task, task.rate)

    def CreateAOVoltageChan(self, request, context):  # noqa: N802
        self._add_channels(self._task(request), "ao", request.physical_channel, request.name_to_assign_to_channel,
                           request.min_val, request.max_val, oneof(request, "units_enum", VoltageUnits.VOLTS.value),
                           request.custom_scale_name, None)
        return pb.CreateAOVoltageChanResponse(status=0)

    def CreateAIVoltageChan(self, request, context):  # noqa: N802
        self._add_channels(self._task(request), "ai", request.physical_channel, request.name_to_assign_to_channel,
                           request.min_val, request.max_val, oneof(request, "units_enum", VoltageUnits.VOLTS.value),
                           request.custom_scale_name,
                           oneof(request, "terminal_config_enum", TerminalConfiguration.DEFAULT.value))
        return pb.CreateAIVoltageChanResponse(status=0)

    def CreateAIThrmcplChan(self, request, context):  # noqa: N802
        """An AI voltage channel with a thermocouple scale (:mod:`~piezo_daq.emulator.thermocouple`)."""
        task = self._task(request)
        units = oneof(request, "units_enum", 0)
        thermo = thermocouple_channel(oneof(request, "thermocouple_type_enum", 0), units,
                                      oneof(request, "cjc_source_enum", 0), request.cjc_val, request.cjc_channel,
                                      task.name)
        self._add_channels(task, "ai", request.physical_channel, request.name_to_assign_to_channel,
                           request.min_val, request.max_val, units, "", None, thermo=thermo)
        return pb.CreateAIThrmcplChanResponse(status=0)

    # -- timing / triggers -------------------------------------------------------------------
    def CfgSampClkTiming(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        mode = oneof(request, "sample_mode_enum", AcquisitionType.FINITE.value)
        if mode not in (AcquisitionType.FINITE.value, AcquisitionType.CONTINUOUS.value):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"[emulator] sample mode {mode} is not emulated.",
                              task_name=task.name)
        if request.rate <= 0:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: SampClk.Rate\nRequested Value: {request.rate}", task_name=task.name)
        task.timing_type = SampleTimingType.SAMPLE_CLOCK.value
        task.clk_src = request.source
        task.active_edge = oneof(request, "active_edge_enum", Edge.RISING.value)
        task.sample_mode = mode
        task.samps_per_chan = int(request.samps_per_chan)
        set_rate(self.model, task, request.rate)
        return pb.CfgSampClkTimingResponse(status=0)

    def CfgDigEdgeStartTrig(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        task.trig_type = TriggerType.DIGITAL_EDGE.value
        task.trig_src = request.trigger_source
        task.trig_edge = oneof(request, "trigger_edge_enum", Edge.RISING.value)
        return pb.CfgDigEdgeStartTrigResponse(status=0)

    def DisableStartTrig(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        task.trig_type = TriggerType.NONE.value
        return pb.DisableStartTrigResponse(status=0)

    def CfgDigEdgeRefTrig(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        task.ref_type = TriggerType.DIGITAL_EDGE.value
        task.ref_src = request.trigger_source
        task.ref_edge = oneof(request, "trigger_edge_enum", Edge.RISING.value)
        task.pretrig = int(request.pretrigger_samples)
        return pb.CfgDigEdgeRefTrigResponse(status=0)

    def DisableRefTrig(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        task.ref_type = TriggerType.NONE.value
        return pb.DisableRefTrigResponse(status=0)

    # -- control ------------------------------------------------------------------------------
    def StartTask(self, request, context):  # noqa: N802
        self.model.start_task(self._task(request))
        return pb.StartTaskResponse(status=0)

    def StopTask(self, request, context):  # noqa: N802
        self.model.stop_task(self._task(request))
        return pb.StopTaskResponse(status=0)

    def TaskControl(self, request, context):  # noqa: N802
        task = self._task(request)
        action = oneof(request, "action_enum", TaskMode.TASK_VERIFY.value)
        if action == TaskMode.TASK_START.value:
            self.model.start_task(task)
        elif action in (TaskMode.TASK_STOP.value, TaskMode.TASK_ABORT.value, TaskMode.TASK_UNRESERVE.value):
            self.model.stop_task(task)
        # VERIFY / COMMIT / RESERVE: accepted; resources are checked at start
        return pb.TaskControlResponse(status=0)

    def IsTaskDone(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.advance()
        if task.error is not None:
            raise task.error
        return pb.IsTaskDoneResponse(status=0, is_task_done=(not task.running) or task.done)

    def WaitUntilTaskDone(self, request, context):  # noqa: N802
        self.model.wait_until_done(self._task(request), request.time_to_wait, context.is_active)
        return pb.WaitUntilTaskDoneResponse(status=0)

    # -- data ------------------------------------------------------------------------------------
    def WriteAnalogF64(self, request, context):  # noqa: N802
        task = self._task(request)
        if task.kind != "ao":
            raise DaqmxStatus(DAQmxErrors.WRITE_NO_OUTPUT_CHANS_IN_TASK, samps_written=0, task_name=task.name)
        nch = len(task.channels)
        n = request.num_samps_per_chan
        flat = np.array(request.write_array, dtype=np.float64)
        if n < 0 or flat.size < n * nch:
            raise DaqmxStatus(DAQmxErrors.WRITE_NUM_CHANS_MISMATCH,
                              f"Samples per channel: {n}\nChannels: {nch}\nValues received: {flat.size}",
                              samps_written=0, task_name=task.name)
        flat = flat[:n * nch]
        layout = oneof(request, "data_layout_enum", FillMode.GROUP_BY_CHANNEL.value)
        data = flat.reshape(nch, n) if layout == FillMode.GROUP_BY_CHANNEL.value else flat.reshape(n, nch).T.copy()
        written = self.model.write(task, data, request.auto_start, request.timeout, context.is_active)
        context.set_trailing_metadata((("ni-samps-per-chan-written", str(written)),))
        return pb.WriteAnalogF64Response(status=0, samps_per_chan_written=written)

    def ReadAnalogF64(self, request, context):  # noqa: N802
        task = self._task(request)
        nch = max(1, len(task.read_chans or task.channels))
        n = request.num_samps_per_chan
        if n >= 0 and request.array_size_in_samps < n * nch:
            raise DaqmxStatus(DAQmxErrors.READ_BUFFER_TOO_SMALL,
                              f"Required buffer size: {n * nch}\nBuffer size: {request.array_size_in_samps}",
                              samps_read=0, task_name=task.name)
        data, k, status = self.model.read(task, n, request.timeout, context.is_active)
        size = max(request.array_size_in_samps, k * nch)
        out = np.zeros(size)
        layout = oneof(request, "fill_mode_enum", FillMode.GROUP_BY_CHANNEL.value)
        if layout == FillMode.GROUP_BY_CHANNEL.value:
            stride = max(k, size // nch)
            for i in range(nch):
                out[i * stride:i * stride + k] = data[i]
        else:
            out[:k * nch] = data.T.ravel()
        context.set_trailing_metadata((("ni-samps-per-chan-read", str(k)),))
        reply = pb.ReadAnalogF64Response(status=status, samps_per_chan_read=k)
        reply.MergeFromString(packed_doubles(_READ_ARRAY, out))
        return reply

    def ReadAnalogScalarF64(self, request, context):  # noqa: N802
        task = self._task(request)
        if len(task.read_chans or task.channels) != 1:
            raise DaqmxStatus(DAQmxErrors.READ_BUFFER_TOO_SMALL, "Scalar read needs exactly one channel.",
                              task_name=task.name)
        data, _, status = self.model.read(task, 1, request.timeout, context.is_active)
        if status:
            raise DaqmxStatus(status, task_name=task.name)
        return pb.ReadAnalogScalarF64Response(status=0, value=float(data[0, 0]))

    def WriteAnalogScalarF64(self, request, context):  # noqa: N802
        task = self._task(request)
        if task.kind != "ao" or len(task.channels) != 1:
            raise DaqmxStatus(DAQmxErrors.WRITE_NUM_CHANS_MISMATCH, task_name=task.name)
        self.model.write(task, np.array([[request.value]]), request.auto_start, request.timeout, context.is_active)
        return pb.WriteAnalogScalarF64Response(status=0)

    # -- events (server-streaming) ---------------------------------------------------------------
    def _events(self, task: Task, reg: EventRegistration, response):
        """The stream of ``reg``'s events as ``response(payload)`` messages; ``None`` while nothing happens.

        Returned by a Register*Event handler once the registration is done (the interceptor calls the
        handler under the model's lock, then sends the initial metadata, then iterates this outside it).
        It ends when the registration is gone (unregistered, task cleared), after the pending events; a
        cancelled call ends it from the interceptor. NI's server keeps such a stream open until the
        client cancels it; nidaqmx cancels it right after ``ClearTask`` and the unregister call, so
        both end the same for it, and here no thread waits on a dead registration.
        """
        model = self.model

        def stream():
            while True:
                with model.cond:
                    model.advance()
                    payloads = reg.take()
                    if not payloads:
                        if reg.closed:
                            return
                        model.cond.wait(min(model.event_wait(task, reg) + 1e-4, 0.1))
                        model.advance()
                        payloads = reg.take()
                if not payloads:
                    yield None  # the interceptor looks at the faults and the client between events
                for payload in payloads:
                    yield response(payload)

        return stream()

    def _event_type(self, request, context) -> tuple[int, str]:
        value = oneof(request, "every_n_samples_event_type_enum", 0)
        if value not in EVENT_KINDS:  # NI's server answers this itself, before DAQmx
            raise GrpcAbort(grpc.StatusCode.INVALID_ARGUMENT,
                            "The value for every_n_samples_event_type was not specified or out of range")
        return value, EVENT_KINDS[value]

    def _signal_id(self, request) -> int:
        value = oneof(request, "signal_id_enum", 0)
        if not value:
            raise GrpcAbort(grpc.StatusCode.INVALID_ARGUMENT, "The value for signal_id was not specified or out of "
                            "range")
        return value

    def RegisterEveryNSamplesEvent(self, request, context):  # noqa: N802
        task = self._task(request)
        value, kind = self._event_type(request, context)
        reg = self.model.register_event(task, kind, n_samples=request.n_samples)
        return self._events(task, reg, lambda n: pb.RegisterEveryNSamplesEventResponse(
            status=0, every_n_samples_event_type=value, every_n_samples_event_type_raw=value, n_samples=n))

    def RegisterDoneEvent(self, request, context):  # noqa: N802
        task = self._task(request)
        reg = self.model.register_event(task, DONE)
        return self._events(task, reg, lambda status: pb.RegisterDoneEventResponse(status=status))

    def RegisterSignalEvent(self, request, context):  # noqa: N802
        task = self._task(request)
        reg = self.model.register_event(task, SIGNAL, signal_id=self._signal_id(request))
        return self._events(task, reg, lambda signal: pb.RegisterSignalEventResponse(status=0, signal_id=signal))

    def UnregisterEveryNSamplesEvent(self, request, context):  # noqa: N802
        _, kind = self._event_type(request, context)
        self.model.unregister_event(self._task(request), kind)
        return pb.UnregisterEveryNSamplesEventResponse(status=0)

    def UnregisterDoneEvent(self, request, context):  # noqa: N802
        self.model.unregister_event(self._task(request), DONE)
        return pb.UnregisterDoneEventResponse(status=0)

    def UnregisterSignalEvent(self, request, context):  # noqa: N802
        self._signal_id(request)
        self.model.unregister_event(self._task(request), SIGNAL)
        return pb.UnregisterSignalEventResponse(status=0)

    # -- waveforms ---------------------------------------------------------------------------------
    def WriteAnalogWaveforms(self, request, context):  # noqa: N802
        """One waveform per channel, in the task's channel order.

        As NI's server, only ``y_data`` goes to DAQmx: the waveforms' timing (t0, dt) and attributes do
        not change the task's timing.
        """
        task = self._task(request)
        if not request.waveforms:
            raise GrpcAbort(grpc.StatusCode.INVALID_ARGUMENT, "No waveforms provided")
        n = len(request.waveforms[0].y_data)
        if any(len(w.y_data) != n for w in request.waveforms):
            raise GrpcAbort(grpc.StatusCode.INVALID_ARGUMENT, "The waveforms must all have the same sample count.")
        if task.kind != "ao":
            raise DaqmxStatus(DAQmxErrors.WRITE_NO_OUTPUT_CHANS_IN_TASK, samps_written=0, task_name=task.name)
        if len(request.waveforms) != len(task.channels):
            raise DaqmxStatus(DAQmxErrors.WRITE_NUM_CHANS_MISMATCH,
                              f"Waveforms: {len(request.waveforms)}\nChannels: {len(task.channels)}",
                              samps_written=0, task_name=task.name)
        data = np.array([w.y_data for w in request.waveforms], dtype=np.float64).reshape(len(task.channels), n)
        written = self.model.write(task, data, request.auto_start, request.timeout, context.is_active)
        context.set_trailing_metadata((("ni-samps-per-chan-written", str(written)),))
        return pb.WriteAnalogWaveformsResponse(status=0, samps_per_chan_written=written)

    def ReadAnalogWaveforms(self, request, context):  # noqa: N802
        """One waveform per channel read.

        Timing (``WaveformAttributeMode.TIMING``): t0 the host time of the first sample read, dt the
        sample clock's period; extended properties (``EXTENDED_PROPERTIES``): the two a DAQmx voltage
        channel carries, ``NI_ChannelName`` and ``NI_UnitDescription``. A read that times out fails as
        NI's server's does (DAQmx -200284, the samples read in the trailing metadata, no waveforms).
        """
        task = self._task(request)
        chans = task.read_chans or task.channels
        if not chans:
            raise GrpcAbort(grpc.StatusCode.INVALID_ARGUMENT, "No channels to read")
        mode = oneof(request, "waveform_attribute_mode_enum", WaveformAttributeMode.NONE.value)
        first = task.read_pos
        data, k, status = self.model.read(task, request.num_samps_per_chan, request.timeout, context.is_active)
        context.set_trailing_metadata((("ni-samps-per-chan-read", str(k)),))
        if status:
            raise DaqmxStatus(status, samps_read=k, task_name=task.name)
        t0_utc = self.model.sample_utc(task, first) if task.hw_timed else None
        waveforms = []
        for ch, row in zip(chans, data, strict=True):
            wfm = waveform_pb2.DoubleAnalogWaveform(y_data=row)
            if mode & WaveformAttributeMode.TIMING.value and t0_utc is not None:
                start_s, since_s = t0_utc
                t0 = hightime.datetime.fromtimestamp(start_s, tz=datetime.UTC) + hightime.timedelta(seconds=since_s)
                wfm.t0.CopyFrom(precision_timestamp_conversion.hightime_datetime_to_protobuf(t0))
                wfm.dt = 1.0 / self.model.sample_rate(task)
            if mode & WaveformAttributeMode.EXTENDED_PROPERTIES.value:
                wfm.attributes["NI_ChannelName"].string_value = ch.name
                wfm.attributes["NI_UnitDescription"].string_value = ch.thermo.unit_description if ch.thermo else "Volts"
            waveforms.append(wfm)
        return pb.ReadAnalogWaveformsResponse(status=0, waveforms=waveforms, samps_per_chan_read=k)

    # -- errors ----------------------------------------------------------------------------------
    def GetErrorString(self, request, context):  # noqa: N802
        return pb.GetErrorStringResponse(status=0, error_string=error_string(request.error_code))
