"""What every NiDAQmx call goes through: fault injection, the model's lock, DAQmx errors as NI's server sends them.

Unary calls and the server-streaming event RPCs alike. A DAQmx error is sent as NI's server does
(``UNKNOWN``, ``ni-error`` trailing metadata); a stalled or unavailable emulator (fault injection,
:mod:`~piezo_daq.emulator.control_service`) answers accordingly; a method the emulator does not serve
(or was told not to, ``unimplemented_rpcs``) answers ``UNIMPLEMENTED`` naming it. Every call is
counted and, if asked, logged as an :class:`RpcRecord`.

A stream is served in two steps, as NI's server serves its event RPCs: the registration (one call
to the servicer under the model's lock; a failure ends the stream with its status before any
initial metadata, which nidaqmx reports as the registration's error), then the initial metadata and
the events. Between two events a stream is subject to the same faults as a call: a stall holds its
events back (none is lost: they go out, in order, when the stall ends), ``set_unavailable`` ends it
with ``UNAVAILABLE``, ``drop_connection`` cancels it with the connection.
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
from piezo_daq.emulator.servicer import SERVICE_FULL_NAME, GrpcAbort

__all__ = ["CallInterceptor", "RpcRecord"]

_log = logging.getLogger("piezo_daq.emulator")


@dataclasses.dataclass(frozen=True)
class RpcRecord:
    """One served call: when, which method, its arguments in one line, and the outcome.

    A stream gets two records: its registration (``outcome`` "OK" once the stream is open, or the
    error that refused it) and its end (``stream_end`` true, ``messages`` the events it sent,
    ``outcome`` "OK", "CANCELLED", "UNAVAILABLE" ...). Only the registration is counted in
    :attr:`~piezo_daq.emulator.server.DaqmxEmulator.rpc_counts`.
    """

    t: float  # time.monotonic()
    method: str
    args: str
    outcome: str  # "OK", "DAQmx -200290", "UNIMPLEMENTED", ...
    stream_end: bool = False
    messages: int | None = None  # events a stream sent (its end record only)

    def __str__(self) -> str:
        if self.stream_end:
            return f"{self.method} stream ended -> {self.outcome} after {self.messages} events"
        return f"{self.method}({self.args}) -> {self.outcome}"


class _Refused(Exception):
    """A call refused before or by its handler: the gRPC status to answer with, and the log's outcome."""

    def __init__(self, code: grpc.StatusCode, details: str, outcome: str, metadata=()):
        super().__init__(details)
        self.code = code
        self.details = details
        self.outcome = outcome
        self.metadata = tuple(metadata)


class CallInterceptor(grpc.ServerInterceptor):
    """Fault injection first, then the call under the model's lock, DAQmx errors sent as NI's server does."""

    def __init__(self, emu):  # the DaqmxEmulator (not imported: it imports this module)
        self.emu = emu

    # ------------------------------------------------------------------ the steps every call shares
    def _hold_while_stalled(self) -> None:
        while True:  # a stalled server does not even log
            left = self.emu._stall_until - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.05))

    def _check_available(self) -> None:
        if self.emu._unavailable:
            raise _Refused(grpc.StatusCode.UNAVAILABLE, "emulator: connection unavailable (fault injection)",
                           "UNAVAILABLE")

    def _call(self, method: str, behavior, request, context):
        """``behavior(request, context)`` under the model's lock; every failure becomes a :class:`_Refused`."""
        if method in self.emu.unimplemented_rpcs:
            raise _Refused(grpc.StatusCode.UNIMPLEMENTED, f"{SERVICE_FULL_NAME}/{method} is not implemented by the "
                           "piezo_daq NI-DAQmx emulator (unimplemented_rpcs)", "UNIMPLEMENTED")
        try:
            with self.emu.model.cond:
                return behavior(request, context)
        except DaqmxStatus as err:
            md = [("ni-error", str(err.code))]
            if err.samps_read is not None:
                md.append(("ni-samps-per-chan-read", str(err.samps_read)))
            if err.samps_written is not None:
                md.append(("ni-samps-per-chan-written", str(err.samps_written)))
            raise _Refused(grpc.StatusCode.UNKNOWN, err.description(), f"DAQmx {err.code}", md) from None
        except GrpcAbort as err:
            raise _Refused(err.code, err.details, err.code.name) from None
        except ClientGone:
            raise _Refused(grpc.StatusCode.CANCELLED, "client cancelled", "CANCELLED") from None
        except Exception as err:  # noqa: BLE001 - a bug in the emulator or a backend: tell the client
            _log.exception("emulator failure in %s", method)
            raise _Refused(grpc.StatusCode.INTERNAL, f"emulator failure in {method}: {err!r}",
                           f"INTERNAL {type(err).__name__}") from None

    def _record(self, method: str, args: str, outcome: str, *, count: bool = True, messages: int | None = None):
        emu = self.emu
        if count:
            emu.rpc_counts[method] += 1
        if emu.log_rpcs:
            record = RpcRecord(time.monotonic(), method, args, outcome, stream_end=messages is not None,
                               messages=messages)
            emu._rpc_log.append(record)
            _log.debug("%s", record)  # what daq_emulator --log-rpcs prints

    @staticmethod
    def _abort(context, refused: _Refused):
        if refused.metadata:
            context.set_trailing_metadata(refused.metadata)
        context.abort(refused.code, refused.details)

    # ------------------------------------------------------------------ unary and streaming handlers
    def _unary(self, method: str, inner):
        def run(request, context):
            self._hold_while_stalled()
            args = summarize(request) if self.emu.log_rpcs else ""
            try:
                self._check_available()
                reply = self._call(method, inner, request, context)
            except _Refused as refused:
                self._record(method, args, refused.outcome)
                self._abort(context, refused)
            self._record(method, args, "OK")
            return reply

        return run

    def _stream(self, method: str, inner):
        emu = self.emu

        def run(request, context):
            self._hold_while_stalled()
            args = summarize(request) if emu.log_rpcs else ""
            try:
                self._check_available()
                events = iter(self._call(method, inner, request, context))  # the registration
            except _Refused as refused:
                self._record(method, args, refused.outcome)
                self._abort(context, refused)
            self._record(method, args, "OK")
            # As NI's server: initial metadata once the registration is done, so that a client waiting
            # for it knows the event is registered before its next call (e.g. StartTask).
            sent, ending = 0, None
            try:
                context.send_initial_metadata(())
            except Exception:  # noqa: BLE001 - the client is gone already (grpc raises RpcError)
                ending = _Refused(grpc.StatusCode.CANCELLED, "client cancelled", "CANCELLED")
            try:
                while ending is None:
                    try:
                        event = next(events)  # None: nothing happened yet; look at the faults again
                    except StopIteration:
                        break  # the registration is gone (unregistered, task cleared)
                    self._hold_while_stalled()
                    if emu._unavailable:
                        ending = _Refused(grpc.StatusCode.UNAVAILABLE,
                                          "emulator: connection unavailable (fault injection)", "UNAVAILABLE")
                    elif not context.is_active():
                        ending = _Refused(grpc.StatusCode.CANCELLED, "client cancelled", "CANCELLED")
                    elif event is not None:
                        yield event
                        sent += 1
            except Exception as err:  # noqa: BLE001 - a bug in the emulator: tell the client
                _log.exception("emulator failure in the %s stream", method)
                ending = _Refused(grpc.StatusCode.INTERNAL, f"emulator failure in {method}: {err!r}",
                                  f"INTERNAL {type(err).__name__}")
            finally:
                close = getattr(events, "close", None)
                if close is not None:
                    close()
                self._record(method, args, "OK" if ending is None else ending.outcome, count=False, messages=sent)
            if ending is not None and ending.code != grpc.StatusCode.CANCELLED:
                self._abort(context, ending)

        return run

    def intercept_service(self, continuation, handler_call_details):
        handler = continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(f"/{CONTROL_SERVICE}/"):
            return handler
        method = handler_call_details.method.rsplit("/", 1)[-1]
        if handler.unary_unary is not None:
            return grpc.unary_unary_rpc_method_handler(self._unary(method, handler.unary_unary),
                                                       request_deserializer=handler.request_deserializer,
                                                       response_serializer=handler.response_serializer)
        if handler.unary_stream is not None:
            return grpc.unary_stream_rpc_method_handler(self._stream(method, handler.unary_stream),
                                                        request_deserializer=handler.request_deserializer,
                                                        response_serializer=handler.response_serializer)
        return handler  # the NiDAQmx service has no client-streaming methods
