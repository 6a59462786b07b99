"""The managed (lifecycle) node that the hardware-side nodes build on: amplifier, simulator, DAQ driver."""

from __future__ import annotations

from lifecycle_msgs.msg import State, Transition
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from piezo_msgs.msg import Waveform
from piezo_waveform.intake import ERROR, WARN
from piezo_waveform.matched import MatchedPublisher
from piezo_waveform.ros_topics import subscribe_waveform, waveform_qos

__all__ = ["ManagedWaveformNode"]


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
