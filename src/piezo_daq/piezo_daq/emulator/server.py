"""The emulator's gRPC server: NI's ``nidaqmx_grpc.NiDAQmx`` service over the device model, and fault injection.

:class:`DaqmxEmulator` serves :mod:`~piezo_daq.emulator.servicer` (completed by
:mod:`~piezo_daq.emulator.attribute_rpcs`) through :mod:`~piezo_daq.emulator.interceptor`, with the
control service of :mod:`~piezo_daq.emulator.control_service` beside it, on one loopback port. What is
implemented, and how DAQmx errors are sent (as NI's server sends them: ``UNKNOWN``, ``ni-error``
trailing metadata; a read that times out is a successful call whose ``status`` carries -200284 with
the partial data), is in those modules. The DAQmx events are server-streaming RPCs; they go through
the interceptor as the unary calls do (logged, counted, fault injection, UNIMPLEMENTED).

A second service, ``piezo_daq.EmulatorControl`` (JSON over gRPC, same port), injects faults into a
running emulator, in-process or in another process: stall every call, stop the sample clock, force an
underflow, answer UNAVAILABLE, drop the connection (optionally restoring it), reset, fire an edge on a PFI line.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent import futures

import grpc
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc

from piezo_daq.emulator.attribute_rpcs import IMPLEMENTED_RPCS  # noqa: F401 - completes the servicer
from piezo_daq.emulator.control_service import control_handler
from piezo_daq.emulator.device import DeviceModel
from piezo_daq.emulator.interceptor import CallInterceptor, RpcRecord
from piezo_daq.emulator.servicer import SERVICE, NiDaqmxServicer
from piezo_daq.emulator.spec import Backend, DeviceSpec

__all__ = ["DaqmxEmulator"]

_log = logging.getLogger("piezo_daq.emulator")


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
    max_workers : int
        Threads serving calls; every open event stream holds one for its lifetime.
    log_rpcs : bool
        Keep a log of every call (:attr:`rpc_log`); the counts (:attr:`rpc_counts`) are always kept.
    unimplemented_rpcs : sequence of str
        Methods to answer with ``UNIMPLEMENTED`` although the emulator serves them, as an older NI gRPC
        Device Server that lacks them does (e.g. ``("RegisterEveryNSamplesEvent",)``).
    pfi_periods : mapping, optional
        ``{"Dev1/PFI0": period_s}``: a square wave on a PFI line for the start triggers armed on it; without
        it (or :meth:`fire_pfi`) a task triggered from a PFI line waits, as a card with nothing wired there
        (:mod:`~piezo_daq.emulator.triggers`).

    Examples
    --------
    >>> with DaqmxEmulator() as emu:
    ...     channel = grpc.insecure_channel(emu.address)

    """

    #: Commands of the control service (also the fault-injection methods of this class).
    COMMANDS = ("stall", "freeze_clock", "resume_clock", "force_underflow", "force_overflow", "set_unavailable",
                "drop_connection", "set_time_scale", "reset", "reset_backends", "state", "fire_pfi",
                "set_di_lines")

    def __init__(self, devices: Sequence[DeviceSpec] = (DeviceSpec(),), *,
                 backends: Mapping[str, Backend] | None = None, time_scale: float = 1.0, clock: str = "wall",
                 host: str = "127.0.0.1", port: int = 0,
                 max_workers: int = 16, driver_version: tuple[int, int, int] = (25, 5, 0), log_rpcs: bool = False,
                 rpc_log_size: int = 100_000, unimplemented_rpcs: Sequence[str] = (),
                 pfi_periods: Mapping[str, float] | None = None):
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError("the emulator binds to loopback only")
        self.model = DeviceModel(devices, backends=backends, time_scale=time_scale, clock=clock,
                                 driver_version=driver_version, pfi_periods=pfi_periods)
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
        served = {m.name for m in SERVICE.methods}
        unknown = sorted(set(unimplemented_rpcs) - served)
        if unknown:
            raise ValueError(f"not methods of {SERVICE.full_name}: {', '.join(unknown)}")
        self.unimplemented_rpcs = frozenset(unimplemented_rpcs)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> int:
        """Start serving; returns the bound port (a free one if ``port=0``)."""
        if self._server is None:
            self._server = self._make_server(self._port or self._requested_port)
        return self._port

    def _make_server(self, port: int) -> grpc.Server:
        server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=self._max_workers, thread_name_prefix="daqmx-emu"),
            interceptors=[CallInterceptor(self)],
            handlers=[control_handler(self)],
            options=[("grpc.max_receive_message_length", 64 * 1024 * 1024),
                     ("grpc.max_send_message_length", 64 * 1024 * 1024),
                     ("grpc.so_reuseport", 0),
                     # clients may use keepalive pings to detect a dead connection
                     ("grpc.keepalive_permit_without_calls", 1),
                     ("grpc.http2.min_recv_ping_interval_without_data_ms", 100),
                     ("grpc.http2.max_ping_strikes", 0)])
        pb_grpc.add_NiDAQmxServicer_to_server(NiDaqmxServicer(self.model), server)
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

    def fire_pfi(self, line: str = "PFI0", edge: str = "rising", device: str = "Dev1") -> int:
        """An edge on a PFI line of ``device`` now (what a wire there would bring); returns the tasks it started."""
        return self.model.fire_pfi(line, edge, device)

    def set_di_lines(self, levels: dict, device: str = "Dev1") -> None:
        """Levels on digital input lines (``{"port0/line3": True}``), as a wire there gives (``emulator.digital``)."""
        self.model.set_input_lines(levels, device)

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
