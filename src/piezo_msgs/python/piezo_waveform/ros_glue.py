"""The thin ROS side of the block-stream contract: messages, QoS, parameters, diagnostics.

This is the only module of ``piezo_waveform`` that imports rclpy; the rest is pure.
"""

from __future__ import annotations

import array
import gc
import signal
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.lifecycle import LifecycleNode
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from piezo_msgs.msg import Waveform

__all__ = [
    "DiagnosticsReporter", "ManagedWaveformNode", "MatchedPublisher", "declare_parameters", "run_node", "samples_of",
    "waveform_msg", "waveform_qos", "WAVEFORM_QOS_DEPTH",
]

# Reliable, volatile, deep history: a subscriber that falls behind for a few seconds
# (start-up, a GC pause, a busy core) still receives every block, and a node that
# restarts does not get stale history replayed at it.
WAVEFORM_QOS_DEPTH = 1000


def run_node(make_node, name: str, args=None) -> int:
    """The ``main()`` of every node: init, build, spin until SIGINT/SIGTERM, clean up.

    Refused parameters (ValueError/OSError/ParameterException while the node is built)
    print the reason and return 2; errors at run time are not caught here, so they are
    never mistaken for bad parameters. SIGINT (Ctrl-C, ``ros2 launch``) and SIGTERM only set a
    flag that the spin loop checks between callbacks: a KeyboardInterrupt raised inside
    rclpy's message conversion surfaces as a RuntimeError and a non-zero exit (seen at about
    1 stop in 10), so the signal is never allowed to interrupt a callback.
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = []
    previous = {sig: signal.signal(sig, lambda signum, _frame: stop.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = make_node()
    except (ValueError, OSError, ParameterException) as exc:
        print(f"{name}: invalid parameters: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    # Everything built so far (numpy, scipy, control, the node) lives until exit: freezing it
    # keeps the collector's full passes, which otherwise walk it all, from stalling a block by
    # tens of milliseconds at run time.
    gc.freeze()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.2)   # a signal is seen within 0.2 s
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def waveform_qos(depth: int = WAVEFORM_QOS_DEPTH) -> QoSProfile:
    """QoS of every waveform topic (desired_position, amplifier_input, drive, measured_position)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def waveform_msg(first_sample: int, samples: np.ndarray, sample_rate: float, quantity: str, unit: str,
                 stamp=None, frame_id: str = "") -> Waveform:
    """Build a Waveform; the float64 array is copied in one memcpy, never through a list."""
    msg = Waveform()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.first_sample = int(first_sample)
    msg.sample_rate = float(sample_rate)
    msg.quantity = quantity
    msg.unit = unit
    buf = array.array("d")
    buf.frombytes(np.ascontiguousarray(samples, dtype=np.float64).tobytes())
    msg.samples = buf
    return msg


def samples_of(msg: Waveform) -> np.ndarray:
    """The samples of a Waveform as a read-only float64 array (zero copy)."""
    return np.frombuffer(msg.samples, dtype=np.float64)


def declare_parameters(node, specs: dict) -> dict:
    """Declare parameters up front with descriptors; return their values.

    ``specs`` maps name -> (default, description) or (default, description, (low, high)).
    Ranges go into the descriptor, so rclpy itself refuses out-of-range values at start-up
    (from a params file) and at run time (``ros2 param set``), with the range as the reason.
    """
    values = {}
    for name, spec in specs.items():
        default, description = spec[0], spec[1]
        bounds = spec[2] if len(spec) > 2 else None
        descriptor = ParameterDescriptor(description=description)
        if bounds is not None:
            low, high = bounds
            if isinstance(default, bool):
                pass
            elif isinstance(default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
            elif isinstance(default, float):
                descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high),
                                                                      step=0.0)]
        param = node.declare_parameter(name, default, descriptor)
        values[name] = param.value
    return values


class MatchedPublisher:
    """Holds messages until the publisher has matched ``min_subscribers`` subscriptions.

    Waveform topics are volatile (a restarted node must not be fed stale history), so a
    block published before a subscriber is matched is lost to it. At start-up the graph's
    entities appear in any order; a producer therefore keeps its first blocks (up to
    ``max_queue``) until its own publisher reports enough matched readers, then sends
    them in order. Call :meth:`flush` from a timer so a short stream is not stranded.
    """

    def __init__(self, publisher, min_subscribers: int = 1, max_queue: int = 4096):
        self.publisher = publisher
        self.min_subscribers = int(min_subscribers)
        self.max_queue = int(max_queue)
        self.queue: list = []
        self.dropped = 0
        self._open = self.min_subscribers <= 0

    def publish(self, msg) -> None:
        if not self._open:
            self.queue.append(msg)
            if len(self.queue) > self.max_queue:
                self.queue.pop(0)
                self.dropped += 1
            self.flush()
            return
        self.publisher.publish(msg)

    def flush(self) -> None:
        if not self._open and self.publisher.get_subscription_count() >= self.min_subscribers:
            self._open = True
        if self._open and self.queue:
            queue, self.queue = self.queue, []
            for msg in queue:
                self.publisher.publish(msg)


class ManagedWaveformNode(LifecycleNode):
    """Lifecycle plumbing of a hardware-side node (amplifier, simulator, or a DAQ driver).

    One waveform output, a lifecycle publisher held back until its readers are matched
    (:class:`MatchedPublisher`), opened at configure; one waveform input, subscribed only
    while active, so that upstream matches (and starts sending) only then. ``release``
    frees both on cleanup and shutdown; subclasses extend it for their own resources.
    """

    def __init__(self, name: str):
        super().__init__(name)
        self.pub = None
        self.sub = None
        self._lifecycle_pub = None
        self._flush_timer = None

    def open_output(self, topic: str, min_subscribers: int) -> None:
        self._lifecycle_pub = self.create_lifecycle_publisher(Waveform, topic, waveform_qos())
        self.pub = MatchedPublisher(self._lifecycle_pub, min_subscribers)
        self._flush_timer = self.create_timer(0.05, self.pub.flush)

    def subscribe_input(self, topic: str, callback) -> None:
        self.sub = self.create_subscription(Waveform, topic, callback, waveform_qos())

    def unsubscribe_input(self) -> None:
        if self.sub is not None:
            self.destroy_subscription(self.sub)
            self.sub = None

    def release(self) -> None:
        self.unsubscribe_input()
        if self.pub is not None:
            self.destroy_timer(self._flush_timer)
            self.destroy_lifecycle_publisher(self._lifecycle_pub)
            self.pub = None

    def on_cleanup(self, state):
        self.release()
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        self.release()
        return super().on_shutdown(state)


def choice_validator(choices: dict):
    """An on-set-parameters callback refusing values outside ``choices`` (name -> allowed set)."""

    def validate(params):
        for p in params:
            if p.name in choices and p.value not in choices[p.name]:
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} must be one of {sorted(choices[p.name])}, got {p.value!r}")
        return SetParametersResult(successful=True)

    return validate


class DiagnosticsReporter:
    """Publishes this node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

    Events (a gap, a saturation, a rejected block) are counted and the latest message
    kept; a status is published at most every ``period_s`` and immediately on an error,
    so a burst of bad blocks cannot flood the topic.
    """

    def __init__(self, node, name: str, period_s: float = 1.0, hardware_id: str = ""):
        self.node = node
        self.name = name
        self.hardware_id = hardware_id
        self.period_s = period_s
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self.counts: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self.level = DiagnosticStatus.OK
        self.message = "ok"
        self._last = 0.0

    def event(self, kind: str, message: str, level: bytes = DiagnosticStatus.WARN, count: int = 1) -> None:
        """Count an event of ``kind``, log it, and publish (immediately if it is an error)."""
        self.counts[kind] = self.counts.get(kind, 0) + int(count)
        self.level = max(self.level, level)
        self.message = f"{kind}: {message}"
        log = self.node.get_logger()
        # Two call sites: rclpy keys throttling state by call site and refuses a severity
        # change at one.
        if level >= DiagnosticStatus.ERROR:
            log.error(f"{kind}: {message}", throttle_duration_sec=1.0)
        else:
            log.warning(f"{kind}: {message}", throttle_duration_sec=1.0)
        self.publish(force=level >= DiagnosticStatus.WARN)

    def set_value(self, key: str, value) -> None:
        self.values[key] = str(value)

    def publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        status = DiagnosticStatus(level=self.level, name=f"{self.node.get_fully_qualified_name()}: {self.name}",
                                  message=self.message, hardware_id=self.hardware_id)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
        status.values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [status]
        self.pub.publish(arr)
        # After reporting, fall back to OK until the next event.
        self.level = DiagnosticStatus.OK
