"""Helpers for the daq_driver topic-level tests: the emulator as a process, the driver as a process, a feeder.

The driver runs as ``ros2 run piezo_daq daq_driver`` would start it (graph_helpers.start_executable), the
emulator as ``daq_emulator --port 0`` (piezo_daq.emulator.EmulatorProcess); the test talks to the driver
only over topics and services, and to the emulator only over its gRPC control service (fault injection).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import start_executable, stop_process
from lifecycle_msgs.msg import Transition
from piezo_daq.emulator import EmulatorProcess
from piezo_waveform.ros_glue import samples_of, waveform_msg, waveform_qos

from piezo_msgs.msg import DriveLimits, Waveform

__all__ = ["ACTIVATE", "BLOCK", "CLEANUP", "CONFIGURE", "DEACTIVATE", "FS", "Feeder", "collect", "counter",
           "diag_statuses", "driver", "emulator", "held_total", "measured_samples", "messages", "set_parameters",
           "state", "value", "wait_state"]

#: The driver's rate in these tests: one the emulated PCIe-6361 makes exactly (1e8 / 1600); the driver refuses
#: 63000 Hz, which its 100 MHz timebase runs at 63011.97 Hz (card_rate: refuse).
FS = 62500.0
BLOCK = 1024


@contextlib.contextmanager
def emulator(*args: str, log_path=None):
    """``daq_emulator`` in its own process (plant backend unless told otherwise); stopped afterwards."""
    proc = EmulatorProcess(*args, log_path=log_path)
    try:
        yield proc
    finally:
        proc.stop()


@contextlib.contextmanager
def driver(address: str, *params: str, namespace: str = "/piezo", log_path=None):
    """``daq_driver`` (unconfigured) pointed at ``address``; SIGINT (then SIGKILL) afterwards.

    ``params`` are ``name:=value`` strings (``-p`` each; they win over the defaults here: ``sample_rate_hz`` is
    :data:`FS` unless given). The FIFO holds 32 blocks (0.52 s) unless told
    otherwise: on these shared 2-core machines, with CPU stolen by neighbours and hogs beside the suite,
    the driver and the emulator fall behind a 63 kS/s card for hundreds of milliseconds at times, and an
    underflow the test did not ask for is not what it is about (the feeder leads by 1 s, so the input is
    there).
    """
    args = ["-p", f"grpc_address:={address}", "-p", "prefill_blocks:=32", "-p", f"sample_rate_hz:={FS}"]
    for p in params:
        args += ["-p", p]
    proc = start_executable("piezo_daq", "daq_driver", *args, namespace=namespace, log_path=log_path)
    try:
        yield proc
    finally:
        stop_process(proc)


CONFIGURE = Transition.TRANSITION_CONFIGURE
ACTIVATE = Transition.TRANSITION_ACTIVATE
DEACTIVATE = Transition.TRANSITION_DEACTIVATE
CLEANUP = Transition.TRANSITION_CLEANUP


class Feeder:
    """Publishes ``amplifier_input`` blocks on a wall-clock schedule, ``lead_s`` ahead, as a real-time generator does.

    Parameters
    ----------
    test_node : graph_helpers.TestNode
    topic : str
        ``amplifier_input`` (relative) or an axis' absolute topic.
    signal : callable
        ``signal(index_array) -> volts``.
    n_blocks : int
        Blocks to send; then it stops (the driver holds the last value).
    lead_s : float
        How far ahead of the schedule blocks leave.

    """

    def __init__(self, test_node, topic: str, signal, n_blocks: int, lead_s: float = 1.0, first_sample: int = 0,
                 block: int = BLOCK, fs: float = FS):
        self.node = test_node.node
        self.pub = self.node.create_publisher(Waveform, topic, waveform_qos())
        self.signal = signal
        self.n_blocks = int(n_blocks)
        self.lead_s = lead_s
        self.first = int(first_sample)
        self.block = block
        self.fs = fs
        self.sent = 0
        self.t0 = None
        self.timer = self.node.create_timer(block / fs / 2, self._tick)
        self.overrides: dict[int, np.ndarray] = {}  # block number -> samples to send instead
        self.skip: set[int] = set()  # block numbers never sent

    def _tick(self) -> None:
        if self.pub.get_subscription_count() < 1 or self.sent >= self.n_blocks:
            return
        if self.t0 is None:
            self.t0 = time.monotonic()
        now = time.monotonic()
        while self.sent < self.n_blocks and now + self.lead_s >= self.t0 + self.sent * self.block / self.fs:
            first = self.first + self.sent * self.block
            x = self.overrides.get(self.sent)
            if x is None:
                x = self.signal(first + np.arange(self.block))
            if self.sent not in self.skip:
                self.pub.publish(waveform_msg(first, x, self.fs, "voltage", "V"))
            self.sent += 1

    @property
    def done(self) -> bool:
        return self.sent >= self.n_blocks

    def expected(self, n_blocks: int | None = None) -> np.ndarray:
        """The samples sent (or to be sent), overrides included."""
        n = self.n_blocks if n_blocks is None else n_blocks
        parts = []
        for k in range(n):
            x = self.overrides.get(k)
            parts.append(x if x is not None else self.signal(self.first + k * self.block + np.arange(self.block)))
        return np.concatenate(parts)


def set_parameters(test_node, fqn: str, timeout_s: float = 10.0, **values) -> list:
    """``ros2 param set`` over the node's set_parameters service; returns the results (successful, reason)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return test_node.lifecycle()._call(SetParameters, f"{fqn}/set_parameters", req, timeout_s).results


def state(test_node, fqn: str) -> str:
    return test_node.lifecycle().state(fqn)


def wait_state(test_node, fqn: str, wanted: str, timeout_s: float = 10.0) -> bool:
    """Spin until the node reports ``wanted`` (its lifecycle state label)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if state(test_node, fqn) == wanted:
            return True
        test_node.spin_for(0.1)
    return False


def collect(test_node):
    """Subscribe /diagnostics, measured_position and drive_limits; returns the three lists."""
    from piezo_waveform.ros_glue import latched_qos

    diags = test_node.collect(DiagnosticArray, "/diagnostics", qos=100)
    measured = test_node.collect(Waveform, "measured_position")
    limits = test_node.collect(DriveLimits, "drive_limits", qos=latched_qos())
    return diags, measured, limits


def diag_statuses(diags: list, name_part: str = "daq_driver") -> list:
    return [s for arr in diags for s in arr.status if name_part in s.name]


def counter(diags: list, key: str, name_part: str = "daq_driver") -> int:
    """Largest value seen of an integer key (an event count or a counter) in the driver's statuses."""
    best = 0
    for st in diag_statuses(diags, name_part):
        for kv in st.values:
            if kv.key == key:
                with contextlib.suppress(ValueError):
                    best = max(best, int(float(kv.value.split()[0])))
    return best


def value(diags: list, key: str, name_part: str = "daq_driver") -> str | None:
    """The last value of a key in the driver's statuses."""
    out = None
    for st in diag_statuses(diags, name_part):
        for kv in st.values:
            if kv.key == key:
                out = kv.value
    return out


def held_total(diags: list, name_part: str = "daq_driver") -> int:
    """Most samples the driver reported holding (all axes): input that was not there when due."""
    best = 0
    for st in diag_statuses(diags, name_part):
        for kv in st.values:
            if kv.key == "held_samples":
                best = max(best, sum(int(x) for x in kv.value.split()))
    return best


def messages(diags: list, name_part: str = "daq_driver") -> list[str]:
    return [s.message for s in diag_statuses(diags, name_part)]


def measured_samples(blocks: list) -> tuple[np.ndarray, np.ndarray]:
    """(indices, samples) of received measured blocks, sorted by index; asserts no block came twice."""
    firsts = [int(b.first_sample) for b in blocks]
    assert len(set(firsts)) == len(firsts), f"a measured block came twice: {sorted(firsts)}"
    order = np.argsort(firsts)
    idx = np.concatenate([int(blocks[i].first_sample) + np.arange(len(blocks[i].samples)) for i in order])
    val = np.concatenate([samples_of(blocks[i]) for i in order])
    return idx, val
