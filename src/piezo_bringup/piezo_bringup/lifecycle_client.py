"""Take managed (lifecycle) nodes through their transitions over ``<node>/change_state`` and ``get_state``."""

from __future__ import annotations

import time

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

from piezo_bringup.errors import GraphError

__all__ = ["LifecycleClient"]

#: The primary state each transition ends in when it succeeds (lifecycle_msgs' state machine).
_GOAL_STATE = {
    Transition.TRANSITION_CONFIGURE: "inactive",
    Transition.TRANSITION_ACTIVATE: "active",
    Transition.TRANSITION_DEACTIVATE: "inactive",
    Transition.TRANSITION_CLEANUP: "unconfigured",
    Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: "finalized",
    Transition.TRANSITION_INACTIVE_SHUTDOWN: "finalized",
    Transition.TRANSITION_ACTIVE_SHUTDOWN: "finalized",
}


class LifecycleClient:
    """Takes managed nodes through their transitions over ``<node>/change_state`` (lifecycle_msgs)."""

    def __init__(self, node, executor=None):
        self.node = node
        self.executor = executor

    def _spin(self, timeout_s: float) -> None:
        if self.executor is not None:
            self.executor.spin_once(timeout_sec=timeout_s)
        else:
            rclpy.spin_once(self.node, timeout_sec=timeout_s)

    def _call(self, service_type, name: str, request, timeout_s: float, attempt_s: float = 2.0):
        """Call a service, retrying: a request sent right after discovery can be lost."""
        client = self.node.create_client(service_type, name)
        deadline = time.monotonic() + timeout_s
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise GraphError(f"{name} not available after {timeout_s:.0f} s")
            while True:
                future = client.call_async(request)
                end = time.monotonic() + min(attempt_s, max(0.1, deadline - time.monotonic()))
                while not future.done() and time.monotonic() < end:
                    self._spin(0.02)
                if future.done():
                    return future.result()
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise GraphError(f"{name}: no answer after {timeout_s:.0f} s")
        finally:
            self.node.destroy_client(client)

    def state(self, fqn: str, timeout_s: float = 10.0) -> str:
        return self._call(GetState, f"{fqn}/get_state", GetState.Request(), timeout_s).current_state.label

    def transition(self, fqn: str, transition_id: int, timeout_s: float = 10.0) -> bool:
        """Request one transition; True if the node took it (False: refused, see the node's log).

        A request is sent again when its answer is late (see :meth:`_call`); a transition that
        takes longer than that (a configure on a loaded machine) then answers the first request
        late and refuses the second, as it is no longer available. So a refusal is checked against
        the node's state: if it went from another state to this transition's goal, it took it.
        """
        goal = _GOAL_STATE.get(transition_id)
        before = self.state(fqn, timeout_s) if goal is not None else None
        req = ChangeState.Request()
        req.transition = Transition(id=transition_id)
        if self._call(ChangeState, f"{fqn}/change_state", req, timeout_s).success:
            return True
        return goal is not None and before != goal and self.state(fqn, timeout_s) == goal

    def activate(self, fqn: str, timeout_s: float = 30.0) -> None:
        """Configure (if unconfigured) then activate; re-reads the state if a reply was lost."""
        steps = {"unconfigured": Transition.TRANSITION_CONFIGURE, "inactive": Transition.TRANSITION_ACTIVATE}
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.state(fqn, timeout_s)
            if state == "active":
                return
            if state not in steps or time.monotonic() > deadline:
                raise GraphError(f"{fqn} is {state!r}, cannot be made active (see its log)")
            took = self.transition(fqn, steps[state], max(1.0, deadline - time.monotonic()))
            if not took and self.state(fqn, timeout_s) == state:
                raise GraphError(f"{fqn}: {'configure' if state == 'unconfigured' else 'activate'} refused "
                                 "(see the node's log for why)")

    def deactivate(self, fqn: str, timeout_s: float = 3.0) -> bool:
        """Deactivate an active node (it ramps its output to zero); False if it could not be reached."""
        try:
            if self.state(fqn, timeout_s) != "active":
                return True
            return self.transition(fqn, Transition.TRANSITION_DEACTIVATE, timeout_s)
        except GraphError:
            return False

    def activate_all(self, fqns, timeout_s: float = 30.0, alive=None) -> None:
        """Take several managed nodes to *active* at once (each step sent to all, then awaited).

        Falls back to :meth:`activate` one by one if a concurrent step does not complete.
        ``alive`` (callable) is checked while waiting, so a node that died is reported at once.
        """
        fqns = list(fqns)
        clients = {f: self.node.create_client(ChangeState, f"{f}/change_state") for f in fqns}
        try:
            deadline = time.monotonic() + timeout_s
            for f, c in clients.items():
                while not c.wait_for_service(timeout_sec=0.2):
                    if alive is not None:
                        alive()
                    if time.monotonic() > deadline:
                        raise GraphError(f"{f}/change_state not available after {timeout_s:.0f} s")
            for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                futures = {}
                for f, c in clients.items():
                    req = ChangeState.Request()
                    req.transition = Transition(id=tid)
                    futures[f] = c.call_async(req)
                end = time.monotonic() + 2.0
                while time.monotonic() < end and not all(x.done() for x in futures.values()):
                    self._spin(0.02)
                if not all(x.done() and x.result().success for x in futures.values()):
                    break
            else:
                return
        finally:
            for c in clients.values():
                self.node.destroy_client(c)
        for f in fqns:  # slow path: state by state, with retries (also reports a refused configure)
            self.activate(f, timeout_s)
