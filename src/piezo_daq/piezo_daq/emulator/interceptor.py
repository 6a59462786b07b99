"""What every NiDAQmx call goes through: fault injection, the model's lock, DAQmx errors as NI's server sends them.

A DAQmx error is sent as NI's server does (``UNKNOWN``, ``ni-error`` trailing metadata); a stalled or
unavailable emulator (fault injection, :mod:`~piezo_daq.emulator.control_service`) answers
accordingly; every call is counted and, if asked, logged as an :class:`RpcRecord`.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import grpc

from piezo_daq.emulator.attributes import (
    summarize,
)
from piezo_daq.emulator.control_service import CONTROL_SERVICE
from piezo_daq.emulator.errors import ClientGone, DaqmxStatus
from piezo_daq.emulator.servicer import GrpcAbort

__all__ = ["CallInterceptor", "RpcRecord"]

_log = logging.getLogger("piezo_daq.emulator")


@dataclasses.dataclass(frozen=True)
class RpcRecord:
    """One served call: when, which method, its arguments in one line, and the outcome."""

    t: float  # time.monotonic()
    method: str
    args: str
    outcome: str  # "OK", "DAQmx -200290", "UNIMPLEMENTED", ...

    def __str__(self) -> str:
        return f"{self.method}({self.args}) -> {self.outcome}"


class CallInterceptor(grpc.ServerInterceptor):
    """Fault injection first, then the call under the model's lock, DAQmx errors sent as NI's server does."""

    def __init__(self, emu):  # the DaqmxEmulator (not imported: it imports this module)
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
            except GrpcAbort as err:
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
