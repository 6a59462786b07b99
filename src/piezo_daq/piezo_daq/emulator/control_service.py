"""The emulator's control service: fault injection into a running emulator, JSON over gRPC on the same port.

``piezo_daq.EmulatorControl/<command>`` runs :meth:`~piezo_daq.emulator.server.DaqmxEmulator.command`
(stall every call, stop the sample clock, force an underflow, answer UNAVAILABLE, drop the connection,
reset, fire an edge on a PFI line, set digital input levels); :func:`control` sends one, to an emulator
in this process or in another.
"""

from __future__ import annotations

import json

import grpc

__all__ = ["CONTROL_SERVICE", "control", "control_handler"]


CONTROL_SERVICE = "piezo_daq.EmulatorControl"


def control_handler(emu) -> grpc.GenericRpcHandler:
    """``piezo_daq.EmulatorControl/<command>``: JSON arguments in, JSON result out (``emu.command``).

    ``emu`` is the :class:`~piezo_daq.emulator.server.DaqmxEmulator` (not imported: it imports this).
    """

    def call(request: bytes, context, name: str) -> bytes:
        try:
            args = json.loads(request.decode() or "{}")
            return json.dumps({"ok": True, "result": emu.command(name, **args)}).encode()
        except Exception as err:  # noqa: BLE001 - the error goes back to the caller
            return json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}"}).encode()

    handlers = {name: grpc.unary_unary_rpc_method_handler(lambda req, ctx, n=name: call(req, ctx, n))
                for name in emu.COMMANDS}
    return grpc.method_handlers_generic_handler(CONTROL_SERVICE, handlers)


def control(address: str, command: str, timeout_s: float = 5.0, **args):
    """Send a fault-injection command to an emulator (in-process or another process) at ``address``."""
    with grpc.insecure_channel(address) as channel:
        call = channel.unary_unary(f"/{CONTROL_SERVICE}/{command}")
        reply = json.loads(call(json.dumps(args).encode(), timeout=timeout_s).decode())
    if not reply["ok"]:
        raise RuntimeError(f"emulator {command} failed: {reply['error']}")
    return reply["result"]
