"""The emulator's gRPC side: NI's ``nidaqmx_grpc.NiDAQmx`` service over the device model, and fault injection.

The servicer implements the part of the service (the stubs ship inside the ``nidaqmx`` package) that
the driver and common streaming AO/AI use of ``nidaqmx`` need: system and device discovery, channels,
sample-clock timing, the AO start trigger, start/stop/clear, buffered writes and reads, attributes
(generated from :mod:`piezo_daq.emulator.attributes`) and ``GetErrorString``. Every other RPC of the
service fails with ``UNIMPLEMENTED`` naming the method. DAQmx errors are sent as NI's server sends them
(``UNKNOWN``, ``ni-error`` trailing metadata); a read that times out is, as there, a successful call
whose ``status`` carries -200284 with the partial data.

A second service, ``piezo_daq.EmulatorControl`` (JSON over gRPC, same port), injects faults into a
running emulator, in-process or in another process: stall every call, stop the sample clock, force an
underflow, answer UNAVAILABLE, drop the connection (optionally restoring it), reset.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent import futures

import grpc
import numpy as np
import session_pb2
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
)
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string

from piezo_daq.emulator.attributes import (
    BUFFER_ATTRS,
    CHAN_ATTRS,
    DEVICE_ATTRS,
    PHYSCHAN_ATTRS,
    READ_ATTRS,
    SYSTEM_ATTRS,
    TASK_ATTRS,
    TIMING_ATTRS,
    TRIGGER_ATTRS,
    WRITE_ATTRS,
    Attr,
    attribute_name,
    set_rate,
    summarize,
    term_cfg,
)
from piezo_daq.emulator.device import DeviceModel
from piezo_daq.emulator.errors import ClientGone, DaqmxStatus, error_string
from piezo_daq.emulator.spec import Backend, DeviceSpec
from piezo_daq.emulator.tasks import Channel, Task, norm_name, pick_ai_range

__all__ = ["CONTROL_SERVICE", "IMPLEMENTED_RPCS", "DaqmxEmulator", "RpcRecord", "control"]

_log = logging.getLogger("piezo_daq.emulator")

_SERVICE = pb.DESCRIPTOR.services_by_name["NiDAQmx"]
_SERVICE_FULL_NAME = _SERVICE.full_name  # "nidaqmx_grpc.NiDAQmx"
CONTROL_SERVICE = "piezo_daq.EmulatorControl"


class _GrpcAbort(Exception):
    """A non-DAQmx gRPC failure (session errors, UNIMPLEMENTED ...)."""

    def __init__(self, code: grpc.StatusCode, details: str):
        super().__init__(details)
        self.code = code
        self.details = details


@dataclasses.dataclass(frozen=True)
class RpcRecord:
    """One served call: when, which method, its arguments in one line, and the outcome."""

    t: float  # time.monotonic()
    method: str
    args: str
    outcome: str  # "OK", "DAQmx -200290", "UNIMPLEMENTED", ...

    def __str__(self) -> str:
        return f"{self.method}({self.args}) -> {self.outcome}"


def _oneof(request, group: str, default=None):
    which = request.WhichOneof(group)
    return getattr(request, which) if which else default


# ------------------------------------------------------------------------------------- servicer
class _Servicer(pb_grpc.NiDAQmxServicer):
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
            raise _GrpcAbort(grpc.StatusCode.ALREADY_EXISTS, f"Cannot initialize '{name}' when a session already "
                             "exists.")
        if behavior == session_pb2.SESSION_INITIALIZATION_BEHAVIOR_ATTACH_TO_EXISTING and existing is None:
            raise _GrpcAbort(grpc.StatusCode.FAILED_PRECONDITION,
                             f"Cannot attach to '{name}' because a session has not been initialized.")
        session, created = model.create_task(name)
        return pb.CreateTaskResponse(status=0, task=session_pb2.Session(name=session), new_session_initialized=created)

    def ClearTask(self, request, context):  # noqa: N802
        self.model.clear_task(self._task(request))
        return pb.ClearTaskResponse(status=0)

    # -- channels ---------------------------------------------------------------------------
    def _add_channels(self, task: Task, kind: str, physical: str, assign: str, lo: float, hi: float, units: int,
                      custom_scale: str, term: int | None) -> None:
        self.model.check_not_running(task)
        if task.kind is not None and task.kind != kind:
            raise DaqmxStatus(DAQmxErrors.MULTI_CHAN_TYPES_IN_TASK, task_name=task.name)
        if custom_scale:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              "[emulator] custom scales are not emulated.", task_name=task.name)
        if units not in (VoltageUnits.VOLTS.value, 0):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Property: Units\nRequested Value: {units}",
                              task_name=task.name)
        if lo >= hi:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Minimum {lo} is not below maximum {hi}.",
                              task_name=task.name)
        resolved = self.model.resolve_physical(physical, kind)
        names = [p for _, _, p in resolved]
        if assign:
            assigned = unflatten_channel_string(assign)
            if len(assigned) == len(resolved):
                names = assigned
            elif len(assigned) == 1:
                names = [f"{assign}{i}" for i in range(len(resolved))] if len(resolved) > 1 else [assign]
            else:
                raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"Name to assign: {assign!r}",
                                  task_name=task.name)
        new = []
        for (dev, idx, phys), vname in zip(resolved, names, strict=True):
            if kind == "ai":
                pick_ai_range(dev.spec, lo, hi)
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
            new.append(Channel(vname, phys, dev, kind, idx, lo, hi, VoltageUnits.VOLTS.value, cfg))
        task.channels.extend(new)
        set_rate(self.model, task, task.rate)

    def CreateAOVoltageChan(self, request, context):  # noqa: N802
        self._add_channels(self._task(request), "ao", request.physical_channel, request.name_to_assign_to_channel,
                           request.min_val, request.max_val, _oneof(request, "units_enum", VoltageUnits.VOLTS.value),
                           request.custom_scale_name, None)
        return pb.CreateAOVoltageChanResponse(status=0)

    def CreateAIVoltageChan(self, request, context):  # noqa: N802
        self._add_channels(self._task(request), "ai", request.physical_channel, request.name_to_assign_to_channel,
                           request.min_val, request.max_val, _oneof(request, "units_enum", VoltageUnits.VOLTS.value),
                           request.custom_scale_name,
                           _oneof(request, "terminal_config_enum", TerminalConfiguration.DEFAULT.value))
        return pb.CreateAIVoltageChanResponse(status=0)

    # -- timing / triggers -------------------------------------------------------------------
    def CfgSampClkTiming(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        mode = _oneof(request, "sample_mode_enum", AcquisitionType.FINITE.value)
        if mode not in (AcquisitionType.FINITE.value, AcquisitionType.CONTINUOUS.value):
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"[emulator] sample mode {mode} is not emulated.",
                              task_name=task.name)
        if request.rate <= 0:
            raise DaqmxStatus(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                              f"Property: SampClk.Rate\nRequested Value: {request.rate}", task_name=task.name)
        task.timing_type = SampleTimingType.SAMPLE_CLOCK.value
        task.clk_src = request.source
        task.active_edge = _oneof(request, "active_edge_enum", Edge.RISING.value)
        task.sample_mode = mode
        task.samps_per_chan = int(request.samps_per_chan)
        set_rate(self.model, task, request.rate)
        return pb.CfgSampClkTimingResponse(status=0)

    def CfgDigEdgeStartTrig(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        task.trig_type = TriggerType.DIGITAL_EDGE.value
        task.trig_src = request.trigger_source
        task.trig_edge = _oneof(request, "trigger_edge_enum", Edge.RISING.value)
        return pb.CfgDigEdgeStartTrigResponse(status=0)

    def DisableStartTrig(self, request, context):  # noqa: N802
        task = self._task(request)
        self.model.check_not_running(task)
        task.trig_type = TriggerType.NONE.value
        return pb.DisableStartTrigResponse(status=0)

    # -- control ------------------------------------------------------------------------------
    def StartTask(self, request, context):  # noqa: N802
        self.model.start_task(self._task(request))
        return pb.StartTaskResponse(status=0)

    def StopTask(self, request, context):  # noqa: N802
        self.model.stop_task(self._task(request))
        return pb.StopTaskResponse(status=0)

    def TaskControl(self, request, context):  # noqa: N802
        task = self._task(request)
        action = _oneof(request, "action_enum", TaskMode.TASK_VERIFY.value)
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
        layout = _oneof(request, "data_layout_enum", FillMode.GROUP_BY_CHANNEL.value)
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
        layout = _oneof(request, "fill_mode_enum", FillMode.GROUP_BY_CHANNEL.value)
        if layout == FillMode.GROUP_BY_CHANNEL.value:
            stride = max(k, size // nch)
            for i in range(nch):
                out[i * stride:i * stride + k] = data[i]
        else:
            out[:k * nch] = data.T.ravel()
        context.set_trailing_metadata((("ni-samps-per-chan-read", str(k)),))
        return pb.ReadAnalogF64Response(status=status, read_array=out.tolist(), samps_per_chan_read=k)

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

    # -- errors ----------------------------------------------------------------------------------
    def GetErrorString(self, request, context):  # noqa: N802
        return pb.GetErrorStringResponse(status=0, error_string=error_string(request.error_code))


# --------------------------------------------------------------------------------- attribute RPCs
_SCOPES = {
    # RPC infix: (table, how to resolve the target from the request)
    "SystemInfo": (SYSTEM_ATTRS, lambda m, r: None),
    "Device": (DEVICE_ATTRS, lambda m, r: m.device(r.device_name)),
    "PhysicalChan": (PHYSCHAN_ATTRS, lambda m, r: m.physical_channel(r.physical_channel)),
    "Task": (TASK_ATTRS, lambda m, r: m.task(r.task.name)),
    "Chan": (CHAN_ATTRS, lambda m, r: (m.task(r.task.name), m.task(r.task.name).select(r.channel))),
    "Timing": (TIMING_ATTRS, lambda m, r: m.task(r.task.name)),
    "Trig": (TRIGGER_ATTRS, lambda m, r: m.task(r.task.name)),
    "Read": (READ_ATTRS, lambda m, r: m.task(r.task.name)),
    "Write": (WRITE_ATTRS, lambda m, r: m.task(r.task.name)),
    "Buffer": (BUFFER_ATTRS, lambda m, r: m.task(r.task.name)),
}
_VTYPES = ("Int32Array", "UInt32Array", "DoubleArray", "Int32", "UInt32", "UInt64", "Double", "String", "Bool")


def _is_chan_target(target) -> bool:
    return isinstance(target, tuple) and len(target) == 2 and isinstance(target[0], Task)


def _call_get(attr: Attr, model, target):
    return attr.get(model, target[0], target[1]) if _is_chan_target(target) else attr.get(model, target)


def _call_set(attr: Attr, model, target, value):
    task = target[0] if _is_chan_target(target) else target
    if isinstance(task, Task) and task.running and not attr.running_ok:
        raise DaqmxStatus(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING, task_name=task.name)
    if _is_chan_target(target):
        return attr.set(model, target[0], target[1], value)
    return attr.set(model, target, value)


def _lookup(table: dict[int, Attr], method: str, attr_id: int, vtype: str) -> Attr:
    attr = table.get(attr_id)
    if attr is None or attr.vtype != vtype:
        detail = "not emulated" if attr is None else f"has type {attr.vtype}, not {vtype}"
        raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                          f"[emulator] {method}: property {attribute_name(attr_id)} {detail}.")
    return attr


def _make_get(method: str, table, resolve, vtype: str):
    resp_cls = getattr(pb, method + "Response")
    field = "value_raw" if vtype.startswith("Int32") else "value"

    def handler(self, request, context):
        attr = _lookup(table, method, _oneof(request, "attribute_enum", 0), vtype)
        target = resolve(self.model, request)
        if attr.live:
            self.model.advance()
        return resp_cls(status=0, **{field: _call_get(attr, self.model, target)})

    handler.__name__ = method
    return handler


def _make_set(method: str, table, resolve, vtype: str):
    resp_cls = getattr(pb, method + "Response")

    def handler(self, request, context):
        attr_id = _oneof(request, "attribute_enum", 0)
        attr = _lookup(table, method, attr_id, vtype)
        if attr.set is None:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"[emulator] {method}: property {attribute_name(attr_id)} is read-only.")
        value = _oneof(request, "value_enum", None) if vtype == "Int32" else request.value
        _call_set(attr, self.model, resolve(self.model, request), value)
        return resp_cls(status=0)

    handler.__name__ = method
    return handler


def _make_reset(method: str, table, resolve):
    resp_cls = getattr(pb, method + "Response")

    def handler(self, request, context):
        attr_id = _oneof(request, "attribute_enum", 0)
        attr = table.get(attr_id)
        if attr is None or attr.set is None:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"[emulator] {method}: property {attribute_name(attr_id)} cannot be reset "
                              "(not emulated).")
        _call_set(attr, self.model, resolve(self.model, request), None)
        return resp_cls(status=0)

    handler.__name__ = method
    return handler


def _install_attribute_rpcs() -> None:
    methods = {m.name for m in _SERVICE.methods}
    for infix, (table, resolve) in _SCOPES.items():
        for vtype in _VTYPES:
            for verb, factory in (("Get", _make_get), ("Set", _make_set)):
                name = f"{verb}{infix}Attribute{vtype}"
                if name in methods:
                    setattr(_Servicer, name, factory(name, table, resolve, vtype))
        name = f"Reset{infix}Attribute"
        if name in methods:
            setattr(_Servicer, name, _make_reset(name, table, resolve))


#: The service's RPCs the emulator serves (the rest answer UNIMPLEMENTED).
IMPLEMENTED_RPCS: list[str] = []


def _install_unimplemented() -> None:
    def make(name: str):
        def handler(self, request, context):
            raise _GrpcAbort(grpc.StatusCode.UNIMPLEMENTED,
                             f"{_SERVICE_FULL_NAME}/{name} is not implemented by the piezo_daq NI-DAQmx emulator")

        handler.__name__ = name
        return handler

    for m in _SERVICE.methods:
        if m.name in _Servicer.__dict__:
            IMPLEMENTED_RPCS.append(m.name)
        else:
            setattr(_Servicer, m.name, make(m.name))


_install_attribute_rpcs()
_install_unimplemented()


# ---------------------------------------------------------------------------------- interceptor
class _Interceptor(grpc.ServerInterceptor):
    """Fault injection first, then the call under the model's lock, DAQmx errors sent as NI's server does."""

    def __init__(self, emu: DaqmxEmulator):
        self.emu = emu

    def intercept_service(self, continuation, handler_call_details):
        handler = continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(f"/{CONTROL_SERVICE}/"):
            return handler
        method = handler_call_details.method.rsplit("/", 1)[-1]
        emu = self.emu

        def run(behavior, request, context):
            while True:  # a stalled server does not even log
                left = emu._stall_until - time.monotonic()
                if left <= 0:
                    break
                time.sleep(min(left, 0.05))
            if emu._unavailable:
                context.abort(grpc.StatusCode.UNAVAILABLE, "emulator: connection unavailable (fault injection)")
            args = summarize(request) if emu.log_rpcs else ""
            outcome = "OK"
            try:
                with emu.model.cond:
                    return behavior(request, context)
            except DaqmxStatus as err:
                outcome = f"DAQmx {err.code}"
                md = [("ni-error", str(err.code))]
                if err.samps_read is not None:
                    md.append(("ni-samps-per-chan-read", str(err.samps_read)))
                if err.samps_written is not None:
                    md.append(("ni-samps-per-chan-written", str(err.samps_written)))
                context.set_trailing_metadata(tuple(md))
                context.abort(grpc.StatusCode.UNKNOWN, err.description())
            except _GrpcAbort as err:
                outcome = err.code.name
                context.abort(err.code, err.details)
            except ClientGone:
                outcome = "CANCELLED"
                context.abort(grpc.StatusCode.CANCELLED, "client cancelled")
            except Exception as err:  # noqa: BLE001 - a bug in the emulator or a backend: tell the client
                outcome = f"INTERNAL {type(err).__name__}"
                _log.exception("emulator failure in %s", method)
                context.abort(grpc.StatusCode.INTERNAL, f"emulator failure in {method}: {err!r}")
            finally:
                emu.rpc_counts[method] += 1
                if emu.log_rpcs:
                    emu._rpc_log.append(RpcRecord(time.monotonic(), method, args, outcome))

        if handler.unary_unary is not None:
            inner = handler.unary_unary
            return grpc.unary_unary_rpc_method_handler(lambda req, ctx: run(inner, req, ctx),
                                                       request_deserializer=handler.request_deserializer,
                                                       response_serializer=handler.response_serializer)
        return handler


# ------------------------------------------------------------------------------ control service
def _control_handler(emu: DaqmxEmulator) -> grpc.GenericRpcHandler:
    """``piezo_daq.EmulatorControl/<command>``: JSON arguments in, JSON result out (:meth:`DaqmxEmulator.command`)."""

    def call(request: bytes, context, name: str) -> bytes:
        try:
            args = json.loads(request.decode() or "{}")
            return json.dumps({"ok": True, "result": emu.command(name, **args)}).encode()
        except Exception as err:  # noqa: BLE001 - the error goes back to the caller
            return json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}"}).encode()

    handlers = {name: grpc.unary_unary_rpc_method_handler(lambda req, ctx, n=name: call(req, ctx, n))
                for name in DaqmxEmulator.COMMANDS}
    return grpc.method_handlers_generic_handler(CONTROL_SERVICE, handlers)


def control(address: str, command: str, timeout_s: float = 5.0, **args):
    """Send a fault-injection command to an emulator (in-process or another process) at ``address``."""
    with grpc.insecure_channel(address) as channel:
        call = channel.unary_unary(f"/{CONTROL_SERVICE}/{command}")
        reply = json.loads(call(json.dumps(args).encode(), timeout=timeout_s).decode())
    if not reply["ok"]:
        raise RuntimeError(f"emulator {command} failed: {reply['error']}")
    return reply["result"]


# ------------------------------------------------------------------------------------ emulator
class DaqmxEmulator:
    """An NI gRPC Device Server (NiDAQmx service) emulating DAQ cards, in this process.

    Parameters
    ----------
    devices : sequence of DeviceSpec
        The cards (default: one PCIe-6361 named Dev1).
    backends : mapping, optional
        ``{device name: Backend}``: what sits behind each card's AO/AI connectors (default: a
        loopback AI i = AO i delayed one sample; :class:`piezo_daq.emulator.plant.PlantBackend` puts
        the amplifier and tube there).
    time_scale : float
        Device seconds per wall second of the wall clock.
    clock : {'wall', 'paced'}
        The sample clock: wall time, or paced by the data (never underflows; for batch runs).
    host, port : str, int
        Where to listen; only loopback is allowed, port 0 picks a free one.
    log_rpcs : bool
        Keep a log of every call (:attr:`rpc_log`); the counts (:attr:`rpc_counts`) are always kept.

    Examples
    --------
    >>> with DaqmxEmulator() as emu:
    ...     channel = grpc.insecure_channel(emu.address)

    """

    #: Commands of the control service (also the fault-injection methods of this class).
    COMMANDS = ("stall", "freeze_clock", "resume_clock", "force_underflow", "force_overflow", "set_unavailable",
                "drop_connection", "set_time_scale", "reset", "reset_backends", "state")

    def __init__(self, devices: Sequence[DeviceSpec] = (DeviceSpec(),), *,
                 backends: Mapping[str, Backend] | None = None, time_scale: float = 1.0, clock: str = "wall",
                 host: str = "127.0.0.1", port: int = 0,
                 max_workers: int = 8, driver_version: tuple[int, int, int] = (25, 5, 0), log_rpcs: bool = False,
                 rpc_log_size: int = 100_000):
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError("the emulator binds to loopback only")
        self.model = DeviceModel(devices, backends=backends, time_scale=time_scale, clock=clock,
                                 driver_version=driver_version)
        self._host = host
        self._requested_port = port
        self._port: int | None = None
        self._max_workers = max_workers
        self._server: grpc.Server | None = None
        self._stall_until = 0.0
        self._unavailable = False
        self.log_rpcs = log_rpcs
        self._rpc_log: collections.deque[RpcRecord] = collections.deque(maxlen=rpc_log_size)
        self.rpc_counts: collections.Counter[str] = collections.Counter()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> int:
        """Start serving; returns the bound port (a free one if ``port=0``)."""
        if self._server is None:
            self._server = self._make_server(self._port or self._requested_port)
        return self._port

    def _make_server(self, port: int) -> grpc.Server:
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=self._max_workers, thread_name_prefix="daqmx-emu"),
            interceptors=[_Interceptor(self)],
            handlers=[_control_handler(self)],
            options=[("grpc.max_receive_message_length", 64 * 1024 * 1024),
                     ("grpc.max_send_message_length", 64 * 1024 * 1024),
                     ("grpc.so_reuseport", 0),
                     # clients may use keepalive pings to detect a dead connection
                     ("grpc.keepalive_permit_without_calls", 1),
                     ("grpc.http2.min_recv_ping_interval_without_data_ms", 100),
                     ("grpc.http2.max_ping_strikes", 0)])
        pb_grpc.add_NiDAQmxServicer_to_server(_Servicer(self.model), server)
        bound = server.add_insecure_port(f"{self._host}:{port}")
        if bound == 0:
            raise RuntimeError(f"could not bind {self._host}:{port}")
        self._port = bound
        server.start()
        _log.info("NI-DAQmx emulator listening on %s:%d", self._host, bound)
        return server

    def stop(self, grace: float | None = None) -> None:
        if self._server is not None:
            self._server.stop(grace).wait()
            self._server = None
        with self.model.cond:
            self.model.cond.notify_all()

    def wait(self) -> None:
        """Block until the server stops."""
        while self._server is not None:
            self._server.wait_for_termination(timeout=0.5)

    def __enter__(self) -> DaqmxEmulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("emulator not started")
        return self._port

    @property
    def address(self) -> str:
        return f"{self._host}:{self.port}"

    # ------------------------------------------------------------------ introspection
    @property
    def rpc_log(self) -> list[RpcRecord]:
        return list(self._rpc_log)

    def clear_rpc_log(self) -> None:
        self._rpc_log.clear()
        self.rpc_counts.clear()

    def state(self, device: str = "Dev1") -> dict:
        """What a test wants to know: samples generated, output volts, sessions, underflows, calls served."""
        with self.model.lock:
            return {"generated": self.model.generated(device),
                    "held_output_v": [float(v) for v in self.model.held_output(device)],
                    "sessions": sorted(self.model.sessions), "underflows": self.model.underflows,
                    "device_time_s": self.model.clock.now(), "clock": self.model.clock.mode,
                    "rpc_counts": dict(self.rpc_counts)}

    # ------------------------------------------------------------------ fault injection
    def stall(self, seconds: float) -> None:
        """Hold every call for ``seconds`` while the sample clock runs on (a stalled host): AO underflows."""
        self._stall_until = max(self._stall_until, time.monotonic() + float(seconds))

    def freeze_clock(self) -> None:
        """Stop the sample clock (a lost clock): the AO FIFO stops draining, writes and reads time out."""
        self.model.freeze_clock()

    def resume_clock(self) -> None:
        self.model.resume_clock()

    def force_underflow(self, device: str = "Dev1", code: int | None = None) -> None:
        """Stop the running AO generation of ``device`` now with -200290 (or ``code``)."""
        self.model.force_underflow(device, code)

    def force_overflow(self, device: str = "Dev1") -> None:
        """End the running AI acquisition of ``device`` now with -200279 (the reader fell behind)."""
        self.model.force_overflow(device)

    def set_unavailable(self, flag: bool = True) -> None:
        """While set, every call fails with UNAVAILABLE (the port stays open)."""
        self._unavailable = bool(flag)
        with self.model.cond:
            self.model.cond.notify_all()

    def drop_connection(self, restore_after_s: float | None = None) -> None:
        """Stop serving (connections reset, port closed); tasks and the clock live on, so AO underflows.

        ``restore_after_s``: serve again on the same port after that long.
        """
        def drop():
            if self._server is not None:
                self._server.stop(None).wait()
                self._server = None
            with self.model.cond:
                self.model.cond.notify_all()
            if restore_after_s is not None:
                time.sleep(float(restore_after_s))
                self.restore_connection()

        if restore_after_s is None and threading.current_thread().name.startswith("daqmx-emu"):
            threading.Thread(target=drop, daemon=True).start()  # not from inside one of the server's own calls
        elif restore_after_s is None:
            drop()
        else:
            threading.Thread(target=drop, daemon=True).start()

    def restore_connection(self) -> None:
        """Serve again on the same port after :meth:`drop_connection`."""
        if self._server is None:
            self._server = self._make_server(self.port)

    def set_time_scale(self, scale: float) -> None:
        self.model.set_time_scale(scale)

    def reset(self) -> None:
        """Clear every task (NI's ResetServer)."""
        self.model.reset()

    def reset_backends(self) -> None:
        """Put what sits behind each card back to its initial state (a fresh plant, re-seeded noise)."""
        with self.model.cond:
            for dev in self.model.devices.values():
                reset = getattr(dev.backend, "reset", None)
                if reset is not None:
                    reset()

    def command(self, name: str, **args):
        """Run one of :attr:`COMMANDS` (what the control service calls)."""
        if name not in self.COMMANDS:
            raise ValueError(f"unknown command {name!r} (known: {', '.join(self.COMMANDS)})")
        if name == "drop_connection":
            # From inside a call of this server: drop after the reply has left.
            delay = args.pop("restore_after_s", None)

            def later():
                time.sleep(0.05)
                self.drop_connection(restore_after_s=delay)

            threading.Thread(target=later, daemon=True).start()
            return None
        return getattr(self, name)(**args)
