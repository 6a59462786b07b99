"""The card through NI's ``nidaqmx`` API: one continuous AO task, one AI task on its clock (pure: no rclpy).

:class:`DaqmxDevice` is the :class:`~piezo_daq.device_seam.DeviceIO` the driver streams through. It uses
only the public ``nidaqmx`` API, against the local NI-DAQmx driver (``grpc_address: ''``) or an NI gRPC
Device Server (``grpc_options``; the ``daq_emulator`` speaks the same protocol):

- AO: ``add_ao_voltage_chan`` (all axes in one task), continuous sample clock at ``sample_rate_hz``,
  regeneration off, an output buffer of ``prefill_blocks + 4`` blocks;
- AI: ``add_ai_voltage_chan``, sample clock ``/<dev>/ao/SampleClock``, started by the digital edge
  ``/<dev>/ao/StartTrigger``: AI sample n and AO sample n are the same tick; the height channel
  (``height_channel``), if any, is one more channel of this task (its own range and terminal
  configuration), after the sensors: read with them, tick for tick;
- ``AnalogMultiChannelWriter/Reader`` with ``verify_array_shape`` off (the driver shapes its arrays
  itself; it saves two calls per block over gRPC).

gRPC calls get deadlines (:class:`RpcPolicy`; ``nidaqmx`` sets none, so a hung server would block a
call for ever): a call that waits on the device gets its DAQmx timeout plus ``rpc_timeout_s``, every
other call ``rpc_timeout_s``. Errors become :class:`~piezo_daq.device_seam.DeviceFault` (streaming) or
:class:`ConfigureError` (configure), with what to do in the message.
"""

from __future__ import annotations

import collections
import contextlib
import re

import grpc
import numpy as np

from piezo_daq.device_seam import DeviceFault
from piezo_daq.parameters import DriverSettings

__all__ = ["ConfigureError", "DaqmxDevice", "RpcPolicy", "classify", "open_channel", "preload"]

NIDAQMX_PIN = "nidaqmx[grpc]==1.7.0"


class ConfigureError(ValueError):
    """The device cannot be opened as configured; the message says what to install, start or set."""


def preload() -> bool:
    """Import nidaqmx and its gRPC stubs now, if installed (True): before ``run_node`` freezes the collector.

    Imported later (at configure), their thousands of objects would stay in the collector's reach, and a
    full pass over them stalls the I/O thread for tens of milliseconds: enough to underflow the FIFO.
    """
    try:
        _nidaqmx()
        import nidaqmx._grpc_interpreter  # noqa: F401
        import nidaqmx._stubs.nidaqmx_pb2_grpc  # noqa: F401
    except (ConfigureError, ImportError):
        return False
    return True


def _nidaqmx():
    try:
        import nidaqmx  # the one optional heavy dependency: the node reports its absence at configure
        import nidaqmx.stream_readers  # noqa: F401
        import nidaqmx.stream_writers  # noqa: F401
        import nidaqmx.system  # noqa: F401
    except ImportError as exc:
        raise ConfigureError(f"the nidaqmx Python package is not installed ({exc}): pip install "
                             f"'{NIDAQMX_PIN}'") from None
    return nidaqmx


# --------------------------------------------------------------------------------- gRPC channel
class _CallDetails(collections.namedtuple("_CallDetails", ("method", "timeout", "metadata", "credentials",
                                                           "wait_for_ready", "compression")),
                   grpc.ClientCallDetails):
    pass


class RpcPolicy(grpc.UnaryUnaryClientInterceptor):
    """Gives every call a deadline (nidaqmx sets none) and counts calls per method.

    Calls that block on the device (read, write, wait) get their own DAQmx timeout plus ``margin_s``;
    every other call ``default_timeout_s``. A DAQmx timeout < 0 (wait for ever) keeps no deadline.
    """

    BLOCKING = {"ReadAnalogF64": "timeout", "ReadAnalogScalarF64": "timeout", "WriteAnalogF64": "timeout",
                "WriteAnalogScalarF64": "timeout", "WaitUntilTaskDone": "time_to_wait"}

    def __init__(self, default_timeout_s: float | None = 5.0, margin_s: float = 2.0):
        self.default_timeout_s = default_timeout_s
        self.margin_s = margin_s
        self.counts: collections.Counter[str] = collections.Counter()

    def intercept_unary_unary(self, continuation, call_details, request):
        method = call_details.method.rsplit("/", 1)[-1]
        self.counts[method] += 1
        timeout = call_details.timeout
        if timeout is None and self.default_timeout_s is not None:
            field = self.BLOCKING.get(method)
            if field is None:
                timeout = self.default_timeout_s
            else:
                t = getattr(request, field)
                timeout = None if t < 0 else t + self.margin_s
        details = _CallDetails(call_details.method, timeout, call_details.metadata, call_details.credentials,
                               call_details.wait_for_ready, call_details.compression)
        return continuation(details, request)


def open_channel(address: str, rpc_timeout_s: float = 5.0, connect_timeout_s: float = 2.0):
    """An insecure channel to ``address`` whose calls are bounded; returns ``(channel, raw_channel, policy)``."""
    backoff_ms = int(1000 * connect_timeout_s)
    options = [("grpc.min_reconnect_backoff_ms", backoff_ms),  # bounds a connect attempt (default 20 s)
               ("grpc.max_reconnect_backoff_ms", max(backoff_ms, 2000)),
               ("grpc.max_receive_message_length", 64 * 1024 * 1024),
               ("grpc.max_send_message_length", 64 * 1024 * 1024)]
    raw = grpc.insecure_channel(address, options=options)
    policy = RpcPolicy(default_timeout_s=rpc_timeout_s, margin_s=rpc_timeout_s)
    return grpc.intercept_channel(raw, policy), raw, policy


def _wait_connected(channel: grpc.Channel, timeout_s: float) -> str:
    """Connect; the state reached: READY, TRANSIENT_FAILURE (refused: at once) or the last one at the timeout."""
    import threading

    seen = threading.Condition()
    last: list = [None]

    def on_state(state):
        with seen:
            last[0] = state
            seen.notify_all()

    channel.subscribe(on_state, try_to_connect=True)
    try:
        with seen:
            seen.wait_for(lambda: last[0] in (grpc.ChannelConnectivity.READY,
                                              grpc.ChannelConnectivity.TRANSIENT_FAILURE), timeout_s)
            return last[0].name if last[0] is not None else "IDLE"
    finally:
        channel.unsubscribe(on_state)


# ---------------------------------------------------------------------------------- error mapping
def _codes(*names: str) -> set[int]:
    from nidaqmx.error_codes import DAQmxErrors

    return {DAQmxErrors[n].value for n in names if n in DAQmxErrors.__members__}


_UNDERFLOW = ("GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES", "GEN_STOPPED_TO_PREVENT_INTERMEDIATE_BUFFER_REGEN_OF_OLD_"
              "SAMPLES", "OUTPUT_FIFO_UNDERFLOW", "OUTPUT_FIFO_UNDERFLOW_2", "DAC_UNDERFLOW")
_OVERFLOW = ("SAMPLES_NO_LONGER_AVAILABLE", "INPUT_FIFO_OVERFLOW", "INPUT_FIFO_OVERFLOW_2", "INPUT_FIFO_OVERFLOW_3",
             "ACQ_STOPPED_TO_PREVENT_INTERMEDIATE_BUFFER_OVERFLOW")
_STALL = ("SAMPLES_NOT_YET_AVAILABLE", "SAMPLES_CAN_NOT_YET_BE_WRITTEN", "WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE")
_TRANSPORT = {"UNAVAILABLE", "DEADLINE_EXCEEDED", "CANCELLED", "UNKNOWN", "INTERNAL", "RESOURCE_EXHAUSTED", "ABORTED",
              "DATA_LOSS"}


def classify(exc: BaseException, what: str) -> DeviceFault:
    """A ``nidaqmx`` exception from ``what`` (``write``, ``read`` ...) as the driver's DeviceFault."""
    from nidaqmx.errors import DaqError, DaqReadError, RpcError

    if isinstance(exc, DaqError):
        code = int(exc.error_code)
        text = f"{what}: DAQmx error {code}: {str(exc).splitlines()[0]}"
        read = int(getattr(exc, "samps_per_chan_read", 0) or 0) if isinstance(exc, DaqReadError) else 0
        if code in _codes(*_UNDERFLOW):
            return DeviceFault("ao_underflow", text, True, code)
        if code in _codes(*_OVERFLOW):
            return DeviceFault("ai_overflow", text, True, code, read)
        if code in _codes(*_STALL):
            return DeviceFault("clock_stalled", text + " (the sample clock does not run)", True, code, read)
        return DeviceFault("device_error", text, True, code, read)
    if isinstance(exc, RpcError):
        name = getattr(exc.rpc_code, "name", str(exc.rpc_code))
        text = f"{what}: gRPC {name}: {exc.description}"
        return DeviceFault("connection_lost" if name in _TRANSPORT else "device_error", text, name not in _TRANSPORT)
    if isinstance(exc, grpc.RpcError):
        return DeviceFault("connection_lost", f"{what}: gRPC {exc.code().name}: {exc.details()}", False)
    return DeviceFault("device_error", f"{what}: {type(exc).__name__}: {exc}", True)


def _configure_error(exc: BaseException, what: str, where: str) -> ConfigureError:
    from nidaqmx.errors import DaqError, DaqNotFoundError, RpcError

    if isinstance(exc, DaqNotFoundError):
        return ConfigureError("grpc_address is '' (use the local NI-DAQmx driver), but NI-DAQmx is not installed on "
                              "this machine: install the NI-DAQmx driver from ni.com (Linux: NI's ni-daqmx "
                              "package), or set grpc_address to host:port of an NI gRPC Device Server (or of a "
                              "`ros2 run piezo_daq daq_emulator`)")
    if isinstance(exc, RpcError):
        name = getattr(exc.rpc_code, "name", str(exc.rpc_code))
        return ConfigureError(f"{what} on {where}: gRPC {name}: {exc.description}")
    if isinstance(exc, DaqError):
        return ConfigureError(f"{what} on {where}: DAQmx error {exc.error_code}: {str(exc).splitlines()[0]}")
    return ConfigureError(f"{what} on {where}: {type(exc).__name__}: {exc}")


# ----------------------------------------------------------------------------------------- device
class DaqmxDevice:
    """The AO and AI tasks of the driver on one card (module notes). Implements the driver's DeviceIO.

    Parameters
    ----------
    settings : DriverSettings
    task_prefix : str
        Task names are ``<prefix>_ao`` / ``<prefix>_ai`` (unique per node: a server may serve several).
    connect_timeout_s : float
        How long configure waits for a gRPC server to answer.

    """

    def __init__(self, settings: DriverSettings, task_prefix: str = "piezo_daq", connect_timeout_s: float = 2.0):
        self.s = settings
        self.prefix = re.sub(r"[^A-Za-z0-9_]", "_", task_prefix).strip("_") or "piezo_daq"
        self.connect_timeout_s = connect_timeout_s
        self.where = f"the NI gRPC Device Server at {settings.grpc_address}" if settings.grpc_address else \
            "the local NI-DAQmx driver"
        self.channel = self._raw = self.policy = None
        self.ao = self.ai = None
        self.writer = self.reader = None
        self.rate_hz = settings.sample_rate_hz
        self.timebase_hz = 0.0
        self.product_type = ""
        self._bufs: dict[int, np.ndarray] = {}
        self._finite = False  # the AO timing was left finite by a ramp

    # ------------------------------------------------------------------ configure / cleanup
    def open(self) -> None:
        """Connect, check the device and channels, create and configure both tasks. ConfigureError with why."""
        nidaqmx = _nidaqmx()
        s = self.s
        if s.grpc_address:
            self.channel, self._raw, self.policy = open_channel(s.grpc_address, s.rpc_timeout_s,
                                                                self.connect_timeout_s)
            reached = _wait_connected(self._raw, self.connect_timeout_s)
            if reached != "READY":
                self._close_channel()
                why = "connection refused or failed" if reached == "TRANSIENT_FAILURE" else \
                    f"no answer within {self.connect_timeout_s:g} s"
                raise ConfigureError(f"cannot reach an NI gRPC Device Server at {s.grpc_address} ({why}): start the "
                                     "server there (NI gRPC Device Server, or `ros2 run piezo_daq daq_emulator --port "
                                     "N`), or fix grpc_address")
        try:
            self._check_device(nidaqmx)
            self._create_tasks(nidaqmx)
        except ConfigureError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 - whatever nidaqmx raises becomes a reason to refuse configure
            self.close()
            raise _configure_error(exc, "opening the device", self.where) from None

    def _options(self, name: str = "", attach: bool = False):
        import nidaqmx
        from nidaqmx.grpc_session_options import SessionInitializationBehavior as Init

        if not self.s.grpc_address:
            return None
        behavior = Init.ATTACH_TO_SERVER_SESSION if attach else Init.INITIALIZE_SERVER_SESSION
        return nidaqmx.GrpcSessionOptions(grpc_channel=self.channel, session_name=name,
                                          initialization_behavior=behavior)

    def _system(self, nidaqmx):
        opts = self._options()
        return nidaqmx.system.System.remote(opts) if opts is not None else nidaqmx.system.System.local()

    def _check_device(self, nidaqmx) -> None:
        s = self.s
        system = self._system(nidaqmx)
        names = list(system.devices.device_names)
        match = [n for n in names if n.casefold() == s.device.casefold()]
        if not match:
            listed = ", ".join(f"{n} ({system.devices[n].product_type})" for n in names) or "none"
            raise ConfigureError(f"device {s.device!r} not found on {self.where}; devices there: {listed}")
        dev = system.devices[match[0]]
        self.product_type = dev.product_type
        for kind, wanted, have in (("AO", s.ao_channels, dev.ao_physical_chans.channel_names),
                                   ("AI", s.ai_channels + ((s.height_channel,) if s.has_height else ()),
                                    dev.ai_physical_chans.channel_names)):
            known = {c.casefold() for c in have}
            for ch in wanted:
                if ch.casefold() not in known:
                    raise ConfigureError(f"{kind} channel {ch!r} does not exist: {match[0]} ({self.product_type}) "
                                         f"has {kind} channels {', '.join(have) or 'none'}")

    def _new_task(self, nidaqmx, name: str):
        from nidaqmx.errors import RpcError

        if not self.s.grpc_address:
            return nidaqmx.Task(name)
        try:
            return nidaqmx.Task(name, grpc_options=self._options(name))
        except RpcError as exc:
            if getattr(exc.rpc_code, "name", "") != "ALREADY_EXISTS":
                raise
        # A task of this name survives on the server (a driver that lost its connection): clear it.
        stale = nidaqmx.Task(name, grpc_options=self._options(name, attach=True))
        stale.close()
        return nidaqmx.Task(name, grpc_options=self._options(name))

    def _create_tasks(self, nidaqmx) -> None:
        from nidaqmx.constants import AcquisitionType, RegenerationMode, TerminalConfiguration
        from nidaqmx.stream_readers import AnalogMultiChannelReader
        from nidaqmx.stream_writers import AnalogMultiChannelWriter

        s = self.s
        self.ao = self._new_task(nidaqmx, f"{self.prefix}_ao")
        try:
            self.ao.ao_channels.add_ao_voltage_chan(", ".join(s.ao_channels), min_val=-s.ao_range_v,
                                                    max_val=s.ao_range_v)
        except Exception as exc:  # noqa: BLE001 - e.g. a range the card does not have
            raise _configure_error(exc, f"adding AO channel(s) {', '.join(s.ao_channels)} at +-{s.ao_range_v:g} V",
                                   self.where) from None
        self._continuous_ao()
        self.ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
        self.ai = self._new_task(nidaqmx, f"{self.prefix}_ai")
        try:
            self.ai.ai_channels.add_ai_voltage_chan(", ".join(s.ai_channels),
                                                    terminal_config=TerminalConfiguration[s.ai_terminal_config],
                                                    min_val=-s.ai_range_v, max_val=s.ai_range_v)
        except Exception as exc:  # noqa: BLE001
            raise _configure_error(exc, f"adding AI channel(s) {', '.join(s.ai_channels)} at +-{s.ai_range_v:g} V, "
                                   f"{s.ai_terminal_config}", self.where) from None
        if s.has_height:
            try:
                self.ai.ai_channels.add_ai_voltage_chan(
                    s.height_channel, terminal_config=TerminalConfiguration[s.height_terminal_config],
                    min_val=-s.height_range_v, max_val=s.height_range_v)
            except Exception as exc:  # noqa: BLE001
                raise _configure_error(exc, f"adding the height channel {s.height_channel} at +-{s.height_range_v:g} "
                                       f"V, {s.height_terminal_config}", self.where) from None
        self.ai.timing.cfg_samp_clk_timing(s.sample_rate_hz, source=f"/{s.device}/ao/SampleClock",
                                           sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=s.ai_buffer_samples)
        self.ai.in_stream.input_buf_size = s.ai_buffer_samples
        self.ai.triggers.start_trigger.cfg_dig_edge_start_trig(f"/{s.device}/ao/StartTrigger")
        self.rate_hz = float(self.ao.timing.samp_clk_rate)
        try:  # what the rate is divided from, for the nearest rates it makes exactly (0: not said)
            self.timebase_hz = float(self.ao.timing.samp_clk_timebase_rate)
        except Exception:  # noqa: BLE001 - optional: a device without the attribute still streams
            self.timebase_hz = 0.0
        self.writer = AnalogMultiChannelWriter(self.ao.out_stream)
        self.reader = AnalogMultiChannelReader(self.ai.in_stream)
        self.writer.verify_array_shape = False
        self.reader.verify_array_shape = False

    def _continuous_ao(self) -> None:
        from nidaqmx.constants import AcquisitionType

        self.ao.timing.cfg_samp_clk_timing(self.s.sample_rate_hz, sample_mode=AcquisitionType.CONTINUOUS,
                                           samps_per_chan=self.s.ao_buffer_samples)

    def describe(self) -> str:
        return f"{self.product_type} {self.s.device!r} via {self.where}"

    def _close_channel(self) -> None:
        if self._raw is not None:
            self._raw.close()
        self.channel = self._raw = None

    def close(self) -> None:
        """Clear both tasks and close the connection (cleanup); errors are swallowed: the device may be gone."""
        from nidaqmx.errors import Error

        for task in (self.ao, self.ai):
            if task is not None:
                with contextlib.suppress(Error, grpc.RpcError):
                    task.close()
        self.ao = self.ai = self.writer = self.reader = None
        self._close_channel()

    def drop(self) -> None:
        """Forget the tasks without calls (the connection is lost); the next open clears them on the server."""
        # A gRPC task is not cleared when collected (nidaqmx warns only for local ones).
        self.ao = self.ai = self.writer = self.reader = None
        self._close_channel()

    def reopen(self) -> None:
        """After a lost connection: connect again and recreate the tasks (stale ones on the server cleared)."""
        self.drop()
        self.open()

    # ------------------------------------------------------------------ streaming (DeviceIO)
    def start(self, prefill: np.ndarray) -> None:
        try:
            if self._finite:
                self._continuous_ao()
                self._finite = False
            self.writer.write_many_sample(np.ascontiguousarray(prefill, dtype=np.float64),
                                          timeout=self.s.io_timeout_s)
            self.ai.start()  # armed: waits for the AO start trigger
            self.ao.start()
        except Exception as exc:  # noqa: BLE001
            raise classify(exc, "start") from None

    def write(self, block: np.ndarray) -> None:
        try:
            self.writer.write_many_sample(np.ascontiguousarray(block, dtype=np.float64), timeout=self.s.io_timeout_s)
        except Exception as exc:  # noqa: BLE001
            raise classify(exc, "write") from None

    def read(self, out: np.ndarray, n: int) -> int:
        # A buffer of exactly n samples per channel: grouped by channel, row i starts at i * n whatever the
        # server's convention for a larger array.
        buf = self._bufs.get(n)
        if buf is None:
            buf = self._bufs[n] = np.zeros((out.shape[0], n))
        try:
            k = self.reader.read_many_sample(buf, number_of_samples_per_channel=n, timeout=self.s.io_timeout_s)
        except Exception as exc:  # noqa: BLE001
            fault = classify(exc, "read")
            if fault.samples_read:
                out[:, :fault.samples_read] = buf[:, :fault.samples_read]
            if fault.kind == "clock_stalled":
                fault = self._why_no_samples(fault)
            raise fault from None
        out[:, :k] = buf[:, :k]
        return int(k)

    def _why_no_samples(self, fault: DeviceFault) -> DeviceFault:
        """A read timed out: if the AO task stopped (its clock is the AI's), report why it stopped instead."""
        try:
            self.ao.is_task_done()
        except Exception as exc:  # noqa: BLE001 - the AO task's latched error, e.g. -200290
            cause = classify(exc, "write")
            cause.samples_read = fault.samples_read
            return cause
        return fault

    def generated(self) -> int | None:
        try:
            return int(self.ao.out_stream.total_samp_per_chan_generated)
        except Exception as exc:  # noqa: BLE001
            fault = classify(exc, "generated")
            if not fault.alive:
                raise fault from None
            return None

    def stop(self) -> None:
        """Stop both tasks (an error latched in a task, such as the underflow, is not raised again)."""
        from nidaqmx.errors import DaqError, RpcError

        for task in (self.ao, self.ai):
            try:
                task.stop()
            except DaqError:
                pass
            except RpcError as exc:
                raise classify(exc, "stop") from None

    def ramp(self, ramp: np.ndarray) -> None:
        """Generate ``ramp`` once as a finite generation, wait for it, go back to continuous timing."""
        from nidaqmx.constants import AcquisitionType

        n = ramp.shape[1]
        try:
            self._finite = True
            self.ao.timing.cfg_samp_clk_timing(self.s.sample_rate_hz, sample_mode=AcquisitionType.FINITE,
                                               samps_per_chan=n)
            self.writer.write_many_sample(np.ascontiguousarray(ramp, dtype=np.float64), timeout=self.s.io_timeout_s)
            self.ao.start()
            self.ao.wait_until_done(timeout=n / self.rate_hz + self.s.io_timeout_s)
            self.ao.stop()
            self._continuous_ao()
            self._finite = False
        except Exception as exc:  # noqa: BLE001
            fault = classify(exc, "ramp")
            if fault.alive:
                with contextlib.suppress(Exception):
                    self.ao.stop()
            raise fault from None
