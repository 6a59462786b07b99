"""The attribute RPCs of the NiDAQmx service, made from the tables of :mod:`~piezo_daq.emulator.attributes`.

Get/Set/Reset handlers for every scope (system, device, physical channel, task, channel, timing,
trigger, read, write, buffer) and value type are added to
:class:`~piezo_daq.emulator.servicer.NiDaqmxServicer` when this module is imported; then every RPC of
the service still missing answers ``UNIMPLEMENTED`` naming the method. :data:`IMPLEMENTED_RPCS` lists
the others.
"""

from __future__ import annotations

import grpc
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx.error_codes import DAQmxErrors

from piezo_daq.emulator import digital_rpcs  # noqa: F401 - adds the DIO RPCs first: they count as implemented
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
)
from piezo_daq.emulator.errors import DaqmxStatus
from piezo_daq.emulator.servicer import SERVICE, SERVICE_FULL_NAME, GrpcAbort, NiDaqmxServicer, oneof
from piezo_daq.emulator.tasks import Task

__all__ = ["IMPLEMENTED_RPCS"]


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
        attr = _lookup(table, method, oneof(request, "attribute_enum", 0), vtype)
        target = resolve(self.model, request)
        if attr.live:
            self.model.advance()
        return resp_cls(status=0, **{field: _call_get(attr, self.model, target)})

    handler.__name__ = method
    return handler


def _make_set(method: str, table, resolve, vtype: str):
    resp_cls = getattr(pb, method + "Response")

    def handler(self, request, context):
        attr_id = oneof(request, "attribute_enum", 0)
        attr = _lookup(table, method, attr_id, vtype)
        if attr.set is None:
            raise DaqmxStatus(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                              f"[emulator] {method}: property {attribute_name(attr_id)} is read-only.")
        value = oneof(request, "value_enum", None) if vtype == "Int32" else request.value
        _call_set(attr, self.model, resolve(self.model, request), value)
        return resp_cls(status=0)

    handler.__name__ = method
    return handler


def _make_reset(method: str, table, resolve):
    resp_cls = getattr(pb, method + "Response")

    def handler(self, request, context):
        attr_id = oneof(request, "attribute_enum", 0)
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
    methods = {m.name for m in SERVICE.methods}
    for infix, (table, resolve) in _SCOPES.items():
        for vtype in _VTYPES:
            for verb, factory in (("Get", _make_get), ("Set", _make_set)):
                name = f"{verb}{infix}Attribute{vtype}"
                if name in methods:
                    setattr(NiDaqmxServicer, name, factory(name, table, resolve, vtype))
        name = f"Reset{infix}Attribute"
        if name in methods:
            setattr(NiDaqmxServicer, name, _make_reset(name, table, resolve))


#: The service's RPCs the emulator serves (the rest answer UNIMPLEMENTED).
IMPLEMENTED_RPCS: list[str] = []


def _install_unimplemented() -> None:
    def make(name: str):
        def handler(self, request, context):
            raise GrpcAbort(grpc.StatusCode.UNIMPLEMENTED,
                             f"{SERVICE_FULL_NAME}/{name} is not implemented by the piezo_daq NI-DAQmx emulator")

        handler.__name__ = name
        return handler

    for m in SERVICE.methods:
        if m.name in NiDaqmxServicer.__dict__:
            IMPLEMENTED_RPCS.append(m.name)
        else:
            setattr(NiDaqmxServicer, m.name, make(m.name))


_install_attribute_rpcs()
_install_unimplemented()  # after the attribute RPCs: they count as implemented
