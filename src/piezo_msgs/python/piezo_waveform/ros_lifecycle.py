"""The managed (lifecycle) node that the hardware-side nodes build on: amplifier, simulator, DAQ driver.

It relies on two private internals of rclpy's LifecycleNode, for want of a public way; every node
it builds checks them first (:func:`check_lifecycle_internals`), so that another rclpy fails at
start-up naming what changed rather than misbehaving later.
"""

from __future__ import annotations

import importlib.metadata

from lifecycle_msgs.msg import State, Transition
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from piezo_msgs.msg import Waveform
from piezo_waveform.intake import ERROR, WARN
from piezo_waveform.ros_topics import matched_publisher, subscribe_waveform, waveform_qos

__all__ = ["ManagedWaveformNode", "RclpyInternalsChanged", "check_lifecycle_internals"]


# rclpy 7.1 (Jazzy) has no public way to refuse a change_state request before its state machine
# sees it (an unregistered transition raises in the service callback and ends the process), nor
# to read the current state or the transitions available in it. ManagedWaveformNode therefore
# relies on two private attributes of rclpy.lifecycle.LifecycleNode, checked here on every node
# it builds, so that an rclpy that changes them fails at start-up, naming what changed:
# - ``_service_change_state``: the rclpy.service.Service of ``change_state``, whose ``callback``
#   attribute the executor calls with (request, response), and which may be replaced;
# - ``_state_machine``: ``current_state`` an (id, label) pair, ``available_transitions`` rows
#   that start (transition id, transition label, ...).
class RclpyInternalsChanged(RuntimeError):
    """The installed rclpy lacks the LifecycleNode internals that ManagedWaveformNode relies on."""


def _rclpy_version() -> str:
    try:
        return importlib.metadata.version("rclpy")
    except importlib.metadata.PackageNotFoundError:
        return "(version unknown)"


def _internals_problems(node) -> list[str]:
    problems = []
    service = getattr(node, "_service_change_state", None)
    if service is None:
        problems.append("LifecycleNode._service_change_state (the change_state service) is gone")
    elif not callable(getattr(service, "callback", None)):
        problems.append("_service_change_state.callback is no longer the callable that serves change_state")
    machine = getattr(node, "_state_machine", None)
    if machine is None:
        return problems + ["LifecycleNode._state_machine is gone"]
    try:
        state_id, label = machine.current_state
        if not (isinstance(state_id, int) and isinstance(label, str)):
            raise TypeError(f"got ({type(state_id).__name__}, {type(label).__name__})")
    except (AttributeError, TypeError, ValueError) as exc:
        problems.append(f"_state_machine.current_state is no longer an (id, label) pair ({exc})")
    try:
        rows = [(row[0], row[1]) for row in machine.available_transitions]
        if not all(isinstance(tid, int) and isinstance(name, str) for tid, name in rows):
            raise TypeError("a row does not start (int id, str label)")
    except (AttributeError, TypeError, IndexError) as exc:
        problems.append(f"_state_machine.available_transitions no longer lists (id, label, ...) rows ({exc})")
    return problems


def check_lifecycle_internals(node) -> None:
    """Refuse, naming what changed, a ``node`` whose rclpy lacks the internals relied upon (see above).

    Raises
    ------
    RclpyInternalsChanged
        With every attribute that is missing or behaves differently, and the rclpy version.

    """
    problems = _internals_problems(node)
    if problems:
        raise RclpyInternalsChanged(
            f"rclpy {_rclpy_version()}: ManagedWaveformNode relies on private LifecycleNode internals that "
            f"changed: {'; '.join(problems)}. rclpy 7.1 offers no public replacement; adapt "
            "piezo_waveform/ros_lifecycle.py (ManagedWaveformNode.lifecycle_state and _checked_change_state) to "
            "this rclpy")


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

    - Parameters change only while unconfigured, as on real hardware: what configure built from
      them would not see a change. :meth:`refuse_unless_unconfigured` is the validator's verdict
      (``ParameterHandler(self, table, validate)``).

    ``release`` frees the output and input on cleanup and shutdown; subclasses extend it.
    """

    #: Appended to the refusal of a parameter change outside unconfigured (the subclass's why).
    parameters_fixed_because = ""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.pub = None
        self.sub = None
        self._lifecycle_pub = None
        self._flush_timer = None
        self.diag = None
        check_lifecycle_internals(self)
        original = self._service_change_state.callback

        def checked(req, resp):
            return self._checked_change_state(original, req, resp)

        try:
            self._service_change_state.callback = checked
        except AttributeError as exc:
            raise RclpyInternalsChanged(f"rclpy {_rclpy_version()}: _service_change_state.callback can no "
                                        f"longer be replaced ({exc})") from exc
        if self._service_change_state.callback is not checked:
            raise RclpyInternalsChanged(f"rclpy {_rclpy_version()}: _service_change_state.callback does not keep "
                                        "a replacement, so invalid transitions would reach rclpy unchecked")

    # ------------------------------------------------------------------ state machine
    @property
    def lifecycle_state(self) -> str:
        """Label of the current state: ``unconfigured``, ``inactive``, ``active``, ``finalized``, ..."""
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

    def refuse_unless_unconfigured(self, reasons=()) -> str | None:
        """Why a parameter change is refused: the values' own ``reasons`` first, then any state but unconfigured.

        Parameters
        ----------
        reasons : iterable of str
            What is wrong with the values themselves (e.g. ``piezo_model.parameters.validate_all``).

        Returns
        -------
        str or None
            The reason to refuse the whole change, or None to accept it.

        """
        reasons = list(reasons)
        if reasons:
            return "; ".join(reasons)
        state = self.lifecycle_state
        if state != "unconfigured":
            because = f", {self.parameters_fixed_because}" if self.parameters_fixed_because else ""
            return (f"{self.get_name()} parameters change only while unconfigured (now {state}: deactivate and clean "
                    f"up first){because}")
        return None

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
        self.pub = matched_publisher(self, self._lifecycle_pub, topic, min_subscribers, self.diag)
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
