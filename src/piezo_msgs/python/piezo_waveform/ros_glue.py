"""The thin ROS side of the block-stream contract: messages, QoS, parameters, diagnostics, lifecycle.

This is the only module of ``piezo_waveform`` that imports rclpy; the rest is pure. A DAQ driver
that replaces the emulators builds on the same pieces: :func:`waveform_qos`, :func:`waveform_msg`,
:class:`~piezo_waveform.intake.BlockIntake` (with :meth:`DiagnosticsReporter.event` as its
report), :class:`ManagedWaveformNode` and :func:`run_node`.
"""

from __future__ import annotations

import array
import gc
import os
import signal
import sys
import time
import traceback

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.msg import State, Transition
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rcl_interfaces.srv import GetParameters
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from piezo_msgs.msg import Waveform
from piezo_waveform.claim import NodeClaim
from piezo_waveform.intake import ERROR, OK, WARN
from piezo_waveform.matched import MatchedPublisher

__all__ = [
    "WAVEFORM_QOS_DEPTH", "DiagnosticsReporter", "DuplicateNodeError", "ManagedWaveformNode", "MatchedPublisher",
    "ParameterHandler", "declare_parameters", "latched_qos", "run_node", "samples_of", "subscribe_waveform",
    "waveform_msg", "waveform_qos",
]

# Reliable, volatile, deep history: a subscriber that falls behind for a few seconds
# (start-up, a GC pause, a busy core) still receives every block, and a node that
# restarts does not get stale history replayed at it.
WAVEFORM_QOS_DEPTH = 1000
EXIT_INVALID_PARAMETERS = 2
EXIT_DUPLICATE = 3
_LEVELS = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR}


def waveform_qos(depth: int = WAVEFORM_QOS_DEPTH) -> QoSProfile:
    """QoS of every waveform topic (desired_position, amplifier_input, drive, measured_position)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def subscribe_waveform(node, topic: str, callback, diag: DiagnosticsReporter | None = None, msg_type=Waveform,
                       raw: bool = False):
    """A waveform subscription (waveform QoS) whose lost messages are reported.

    Blocks lost on the way are seen twice: the sequencer reports the index gap they leave (every
    consumer's :class:`~piezo_waveform.intake.BlockIntake`), and the middleware's message-lost
    status, where the RMW gives it (Fast DDS: samples it knows it lost), is counted here as
    ``messages_lost`` (ERROR) on ``/diagnostics``.
    """
    events = None
    if diag is not None:
        seen = [0]

        def on_lost(info) -> None:
            new = int(info.total_count) - seen[0]
            seen[0] = int(info.total_count)
            if new > 0:
                diag.event("messages_lost", f"{new} messages on {topic} lost before this node read them "
                           f"({info.total_count} so far)", ERROR, new)

        events = SubscriptionEventCallbacks(message_lost=on_lost)
    return node.create_subscription(msg_type, topic, callback, waveform_qos(), event_callbacks=events, raw=raw)


def latched_qos() -> QoSProfile:
    """QoS of a description a late joiner must still get (trajectory, drive_limits): the last one, kept."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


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


# ----------------------------------------------------------------------------- parameters
def parameter_descriptor(spec) -> ParameterDescriptor:
    """Descriptor of a ``piezo_model.parameters.ParameterSpec``: description, range, choices."""
    descriptor = ParameterDescriptor(description=spec.description)
    if spec.choices:
        descriptor.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.range is not None and not isinstance(spec.default, bool):
        low, high = spec.range
        if isinstance(spec.default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        elif isinstance(spec.default, float):
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high),
                                                                  step=0.0)]
    return descriptor


def declare_parameters(node, table, read_at_start_only: bool = True) -> dict:
    """Declare a node's parameters up front from its table; return their values.

    Ranges go into the descriptors, so rclpy itself refuses out-of-range values at start-up (from a
    params file or ``-p``). These parameters are read once: a change at run time (``ros2 param set``)
    is refused with that reason rather than stored and ignored. Nodes whose parameters may change
    while they run use :class:`ParameterHandler` instead.
    """
    values = {}
    for spec in table:
        if isinstance(spec.default, list) and not spec.default:
            # rclpy would take [] for a byte array: declare the type; unset, the value is the default []
            value = node.declare_parameter(spec.name, Parameter.Type.STRING_ARRAY,
                                           parameter_descriptor(spec)).value
            values[spec.name] = [] if value is None else list(value)
        else:
            values[spec.name] = node.declare_parameter(spec.name, spec.default, parameter_descriptor(spec)).value
    if not read_at_start_only:
        return values
    names = sorted(values)

    def refuse(params):
        return SetParametersResult(successful=False, reason=f"{[p.name for p in params]} cannot change while "
                                   f"{node.get_name()} runs (its parameters {names} are read at start-up): "
                                   "restart it with the new value")

    node.add_on_set_parameters_callback(refuse)
    return values


class ParameterHandler:
    """Validate, then apply: the set-parameters pattern of ros2/demos.

    ``validate(changes)`` runs in the on-set callback and returns the reason to refuse the whole
    set, or None; rclpy then stores the values, and ``apply(changes)`` runs in the post-set
    callback, so nothing is applied that was refused. ``values`` always holds the accepted values.

    Parameters
    ----------
    node : rclpy.node.Node
    table : iterable of ParameterSpec
    validate : callable
        ``validate(changes: dict) -> str | None``.
    apply : callable, optional
        ``apply(changes: dict) -> None``.

    """

    def __init__(self, node, table, validate, apply=None):
        self.node = node
        self.table = tuple(table)
        self.values = declare_parameters(node, self.table, read_at_start_only=False)
        self._validate = validate
        self._apply = apply
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _on_set(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        try:
            reason = self._validate(changes)
        except Exception as exc:  # noqa: BLE001 - a validator bug must refuse, not kill the service
            reason = f"cannot check {sorted(changes)}: {type(exc).__name__}: {exc}"
        if reason:
            self.node.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        changes = {p.name: p.value for p in params}
        self.values.update(changes)
        if self._apply is not None:
            self._apply(changes)


# ---------------------------------------------------------------------------- diagnostics
class DiagnosticsReporter:
    """Publishes this node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

    Events (a gap, a saturation, a refused block) are counted per kind (values ``<kind>``, and
    ``last_<kind>`` with the latest detail) and logged (throttled to one line per second per
    severity). A status is published every ``period_s`` (its own timer),
    and at once when an event comes; if the last status left less than ``burst_interval_s`` ago,
    the event's status goes out when that interval has passed. A burst of bad blocks therefore
    gives at most 1 / burst_interval_s statuses per second, each carrying every count, and no event
    is left unpublished. The published level is the worst of the events since the last status and
    the node's persistent condition (:meth:`condition`, e.g. "waiting for drive limits"), which
    stays until changed.
    """

    def __init__(self, node, name: str, period_s: float = 1.0, hardware_id: str = "",
                 burst_interval_s: float = 0.1):
        self.node = node
        self.name = name
        self.hardware_id = hardware_id
        self.period_s = float(period_s)
        self.burst_interval_s = float(burst_interval_s)
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", 100)
        self.counts: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self.level = DiagnosticStatus.OK
        self.message = "ok"
        self._condition = (DiagnosticStatus.OK, "")
        self._last = 0.0
        self._pending = False
        self.timer = node.create_timer(self.burst_interval_s, self._tick)

    @staticmethod
    def _level(level) -> bytes:
        return _LEVELS.get(level, level) if isinstance(level, int) else level

    def event(self, kind: str, message: str, level=WARN, count: int = 1) -> None:
        """Count an event of ``kind``, log it, and publish soon (see class notes)."""
        level = self._level(level)
        self.counts[kind] = self.counts.get(kind, 0) + int(count)
        # Several events may share one status (bursts): the message is the worst of them (the
        # latest among equals), and each kind's latest detail stays in the values (``last_<kind>``).
        self.values[f"last_{kind}"] = message
        if level >= self.level:
            self.message = f"{kind}: {message}"
        self.level = max(self.level, level)
        log = self.node.get_logger()
        # Two call sites: rclpy keys throttling state by call site and refuses a severity
        # change at one.
        if level >= DiagnosticStatus.ERROR:
            log.error(f"{kind}: {message}", throttle_duration_sec=1.0)
        else:
            log.warning(f"{kind}: {message}", throttle_duration_sec=1.0)
        self.publish(force=True)

    def condition(self, level=OK, message: str = "") -> None:
        """Set the persistent part of the status (OK and '' clears it)."""
        new = (self._level(level), message)
        if new != self._condition:
            self._condition = new
            if message:
                log = self.node.get_logger()
                (log.error if new[0] >= DiagnosticStatus.ERROR else
                 log.warning if new[0] >= DiagnosticStatus.WARN else log.info)(message)
            self.publish(force=True)

    def set_value(self, key: str, value) -> None:
        self.values[key] = str(value)

    def _tick(self) -> None:
        self.publish(force=self._pending)

    def publish(self, force: bool = False) -> None:
        now = time.monotonic()
        wait = self.burst_interval_s if force else self.period_s
        if now - self._last < wait:
            self._pending = self._pending or force
            return
        self._last = now
        self._pending = False
        level = max(self.level, self._condition[0])
        message = self.message if self.level >= self._condition[0] or not self._condition[1] else self._condition[1]
        status = DiagnosticStatus(level=level, name=f"{self.node.get_fully_qualified_name()}: {self.name}",
                                  message=message, hardware_id=self.hardware_id)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counts.items())]
        status.values += [KeyValue(key=k, value=v) for k, v in sorted(self.values.items())]
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [status]
        self.pub.publish(arr)
        # After reporting, events fall back to OK until the next one; the condition stays.
        self.level = DiagnosticStatus.OK
        self.message = self._condition[1] or "ok"


# ------------------------------------------------------------------------------ lifecycle
class ManagedWaveformNode(LifecycleNode):
    """Lifecycle plumbing of a hardware-side node (amplifier, simulator, or a DAQ driver).

    - One waveform output, a lifecycle publisher held back until its readers are matched
      (:class:`MatchedPublisher`), opened at configure; one waveform input, subscribed only while
      active, so that upstream matches (and starts sending) only then.
    - Every change_state request is checked against the transitions available in the current
      state: an invalid one (configure twice, activate when active, ...) is refused with the
      reason logged and on ``/diagnostics``, and the node stays where it is. rclpy itself raises
      from the service callback for an unregistered transition, which would end the process.
    - :meth:`prepare_stop` (called by :func:`run_node` on SIGINT/SIGTERM) takes an active node
      through deactivate first, so whatever stops the process, the output is ramped to zero
      (the subclass's ``on_deactivate``) before it exits.

    ``release`` frees the output and input on cleanup and shutdown; subclasses extend it.
    """

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.pub = None
        self.sub = None
        self._lifecycle_pub = None
        self._flush_timer = None
        self.diag = None
        original = self._service_change_state.callback
        self._service_change_state.callback = lambda req, resp: self._checked_change_state(original, req, resp)

    # ------------------------------------------------------------------ state machine
    @property
    def lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def _checked_change_state(self, original, req, resp):
        state = self.lifecycle_state
        available = {t[0]: t[1] for t in self._state_machine.available_transitions}
        wanted = req.transition.id
        if req.transition.label:
            by_label = {label: tid for tid, label in available.items()}
            wanted = by_label.get(req.transition.label, -1)
        if wanted not in available:
            name = req.transition.label or _TRANSITION_NAMES.get(req.transition.id, str(req.transition.id))
            reason = (f"transition {name!r} is not available in state {state!r} (available: "
                      f"{sorted(available.values()) or 'none'}); staying {state}")
            self.get_logger().warning(f"change_state refused: {reason}")
            if self.diag is not None:
                self.diag.event("lifecycle_refused", reason, WARN)
            resp.success = False
            return resp
        try:
            return original(req, resp)
        except Exception as exc:  # noqa: BLE001 - never let a transition take the process down
            self.get_logger().error(f"change_state {wanted} failed: {type(exc).__name__}: {exc}")
            if self.diag is not None:
                self.diag.event("lifecycle_error", f"{type(exc).__name__}: {exc}", ERROR)
            resp.success = False
            return resp

    def prepare_stop(self) -> None:
        """Before the process exits: an active node deactivates (the subclass ramps its output to zero)."""
        if self.lifecycle_state == "active":
            self.get_logger().info("stopping: deactivating first")
            self.trigger_deactivate()
        if self._lifecycle_pub is not None:
            # Let the reliable protocol deliver the last blocks (the ramp) before the process ends.
            self._lifecycle_pub.wait_for_all_acked(Duration(seconds=1.0))

    # ------------------------------------------------------------------ streams
    def open_output(self, topic: str, min_subscribers: int) -> None:
        self._lifecycle_pub = self.create_lifecycle_publisher(Waveform, topic, waveform_qos())
        self.pub = MatchedPublisher(self._lifecycle_pub, min_subscribers)
        self._flush_timer = self.create_timer(0.05, self.pub.flush)

    def subscribe_input(self, topic: str, callback) -> None:
        self.sub = subscribe_waveform(self, topic, callback, self.diag)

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
            self._lifecycle_pub = None

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if state.state_id == State.PRIMARY_STATE_ACTIVE:
            self.on_deactivate(state)
        self.release()
        return super().on_shutdown(state)


_TRANSITION_NAMES = {Transition.TRANSITION_CONFIGURE: "configure", Transition.TRANSITION_CLEANUP: "cleanup",
                     Transition.TRANSITION_ACTIVATE: "activate", Transition.TRANSITION_DEACTIVATE: "deactivate",
                     Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: "shutdown",
                     Transition.TRANSITION_INACTIVE_SHUTDOWN: "shutdown",
                     Transition.TRANSITION_ACTIVE_SHUTDOWN: "shutdown"}


# --------------------------------------------------------------------------- duplicates
class DuplicateNodeError(RuntimeError):
    """A node of the same fully qualified name already runs in this domain."""


def find_running(context, names, namespace: str, wait_s: float = 1.0) -> list[str]:
    """Fully qualified names of ``names`` in ``namespace`` that a live node already holds.

    Waits ``wait_s`` for discovery, then asks each candidate's parameter service: a node that was
    SIGKILLed stays in the DDS graph until its lease expires, but it no longer answers.
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    probe = rclpy.create_node(f"_piezo_probe_{os.getpid()}", context=context, start_parameter_services=False,
                              enable_rosout=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    try:
        wanted = set(names)
        deadline = time.monotonic() + wait_s
        found: set = set()
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            found = {(n_ns.rstrip("/") or "", n) for n, n_ns in probe.get_node_names_and_namespaces()}
            found = {n for s, n in found if s == ns and n in wanted}
        alive = []
        for name in sorted(found):
            client = probe.create_client(GetParameters, f"{ns}/{name}/get_parameters")
            try:
                if client.wait_for_service(timeout_sec=1.0):
                    future = client.call_async(GetParameters.Request(names=["use_sim_time"]))
                    end = time.monotonic() + 1.5
                    while not future.done() and time.monotonic() < end:
                        executor.spin_once(timeout_sec=0.05)
                    if future.done():
                        alive.append(f"{ns}/{name}")
            finally:
                probe.destroy_client(client)
        return alive
    finally:
        executor.shutdown()
        probe.destroy_node()


# --------------------------------------------------------------------------------- main()
#: Set (to 1) by a launcher that has just checked the namespace for a running graph itself; its
#: nodes then skip their own check, which costs each node a second of discovery at start-up.
NAMESPACE_CHECKED_ENV = "PIEZO_NAMESPACE_CHECKED"


def run_node(make_node, name: str, args=None, duplicate_check_s: float = 1.0) -> int:
    """The ``main()`` of every node: init, refuse a duplicate, build, spin until SIGINT/SIGTERM, stop safely.

    - Refused parameters (ValueError/OSError/ParameterException while the node is built) print the
      reason and return 2.
    - A live node of the same name in the same namespace (a second graph) prints the reason and
      returns 3; nothing of the running one is touched. (Skipped when the launcher that started
      this node has checked the namespace itself: ``PIEZO_NAMESPACE_CHECKED`` in the environment.)
    - SIGINT (Ctrl-C, ``ros2 launch``) and SIGTERM only set a flag that the spin loop checks
      between callbacks: a KeyboardInterrupt raised inside rclpy's message conversion surfaces as a
      RuntimeError and a non-zero exit (seen at about 1 stop in 10), so the signal never interrupts
      a callback. A second signal while stopping is ignored: the stop (a ramp to zero) completes.
    - An exception escaping a callback is logged with its traceback and reported on
      ``/diagnostics`` (``callback_error``), and the node keeps running: every callback fails closed.
    - Before exit, ``node.prepare_stop()`` runs if the node has one (managed nodes deactivate,
      ramping their output to zero).
    """
    stop: list = []
    previous = {sig: signal.signal(sig, lambda signum, _frame: stop.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    claim = None
    try:
        context = rclpy.get_default_context()
        node_name, namespace = _planned_name(name, args)
        fqn = "/".join(["", *namespace.strip("/").split("/"), node_name]).replace("//", "/")
        # On this machine the claim answers at once (a lock the process holds while it lives);
        # nodes of the same name on other hosts are found by DDS discovery, below.
        claim = NodeClaim(context.get_domain_id(), fqn)
        holder = claim.acquire()
        running = [fqn] if holder is not None else []
        if not running and duplicate_check_s > 0 and not os.environ.get(NAMESPACE_CHECKED_ENV):
            running = find_running(context, [node_name], namespace, duplicate_check_s)
        if running:
            where = f" (process {holder} on this machine)" if holder else ""
            print(f"{name}: refused to start: {running[0]} is already running in this ROS domain "
                  f"(ROS_DOMAIN_ID={_domain()}){where}. Change it with `ros2 param set {running[0]} ...`, or start "
                  "this one in another namespace (--ros-args -r __ns:=/other).", file=sys.stderr, flush=True)
            return EXIT_DUPLICATE
        try:
            node = make_node()
        except (ValueError, OSError, ParameterException) as exc:
            print(f"{name}: invalid parameters: {exc}", file=sys.stderr, flush=True)
            return EXIT_INVALID_PARAMETERS
        # Everything built so far (numpy, scipy, the node) lives until exit: freezing it keeps the
        # collector's full passes, which otherwise walk it all, from stalling a block by tens of
        # milliseconds at run time.
        gc.freeze()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            _spin(executor, node, lambda: bool(stop))
            if hasattr(node, "prepare_stop") and rclpy.ok():
                node.prepare_stop()
                # Deliver what the stop published (the ramp, a last status).
                end = time.monotonic() + 0.2
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.02)
        except ExternalShutdownException:
            pass
        finally:
            executor.shutdown()
    finally:
        if node is not None:
            node.destroy_node()
        if claim is not None:
            claim.release()
        rclpy.try_shutdown()
        # Not the previous handlers: a Ctrl-C now (a second one, or a launcher's late SIGINT) would
        # raise KeyboardInterrupt in a process that is exiting anyway and print a traceback.
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
    return 0


def _spin(executor, node, stopped) -> None:
    while not stopped() and rclpy.ok():
        try:
            executor.spin_once(timeout_sec=0.2)   # a signal is seen within 0.2 s
        except (ExternalShutdownException, KeyboardInterrupt):
            raise
        except Exception as exc:  # noqa: BLE001 - fail closed: report, keep the node alive
            text = "".join(traceback.format_exception(exc)).rstrip()
            node.get_logger().error(f"callback raised {type(exc).__name__}: {exc}\n{text}")
            diag = getattr(node, "diag", None)
            if diag is not None:
                diag.event("callback_error", f"{type(exc).__name__}: {exc}", ERROR)


def _planned_name(default_name: str, args) -> tuple[str, str]:
    """(node name, namespace) the node will get from ``__node:=`` / ``__ns:=`` remaps on the command line."""
    argv = list(sys.argv if args is None else args)
    name, namespace = default_name, "/"
    for i, a in enumerate(argv):
        if a in ("-r", "--remap") and i + 1 < len(argv):
            key, _, value = argv[i + 1].partition(":=")
            if key in ("__node", "__name"):
                name = value
            elif key == "__ns":
                namespace = value
    return name, namespace


def _domain() -> str:
    return os.environ.get("ROS_DOMAIN_ID", "0")
