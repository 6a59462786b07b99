"""LifecycleClient.transition: a refusal of a resent request is read against the node's state."""

from types import SimpleNamespace

from lifecycle_msgs.msg import Transition
from piezo_bringup.lifecycle_client import LifecycleClient


class SlowNode(LifecycleClient):
    """A node whose configure outlasts the client's resend: the late first request takes it, the
    resend is refused (configure is not available in inactive), and that refusal is the answer."""

    def __init__(self, states, success):
        super().__init__(node=None)
        self.states, self.success, self.calls = list(states), success, 0

    def state(self, fqn, timeout_s=10.0):
        return self.states.pop(0)

    def _call(self, service_type, name, request, timeout_s, attempt_s=2.0):
        self.calls += 1
        return SimpleNamespace(success=self.success)


def test_a_refused_resend_after_the_node_reached_the_goal_is_taken():
    assert SlowNode(["unconfigured", "inactive"], success=False).transition("/n", Transition.TRANSITION_CONFIGURE)


def test_a_real_refusal_stays_false():
    # configure refused (bad parameters): still unconfigured
    assert not SlowNode(["unconfigured", "unconfigured"], False).transition("/n", Transition.TRANSITION_CONFIGURE)
    # configure asked of a node already inactive: refused, and nothing was taken
    assert not SlowNode(["inactive", "inactive"], False).transition("/n", Transition.TRANSITION_CONFIGURE)


def test_a_success_needs_no_second_look():
    node = SlowNode(["inactive"], success=True)
    assert node.transition("/n", Transition.TRANSITION_ACTIVATE) and node.states == [] and node.calls == 1
