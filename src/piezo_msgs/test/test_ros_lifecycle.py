"""ManagedWaveformNode's reliance on rclpy's private LifecycleNode internals: present, used, and loud when gone."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest
import rclpy
import rclpy.lifecycle.node
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from piezo_waveform.ros_lifecycle import ManagedWaveformNode, RclpyInternalsChanged, check_lifecycle_internals
from rclpy.executors import SingleThreadedExecutor

ANSWER_TIMEOUT_S = 30.0  # discovery and one service round trip in this process; generous for a loaded machine


def _request_change(node, client, executor, transition: Transition) -> bool:
    """One change_state request over DDS; the node's answer."""
    assert client.wait_for_service(timeout_sec=ANSWER_TIMEOUT_S)
    future = client.call_async(ChangeState.Request(transition=transition))
    deadline = time.monotonic() + ANSWER_TIMEOUT_S
    while not future.done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert future.done(), "change_state was not answered"
    return bool(future.result().success)


def test_the_internals_relied_upon_exist_and_refuse_invalid_transitions_over_the_service(context):
    node = ManagedWaveformNode("internals_probe", context=context)
    caller = rclpy.create_node("internals_caller", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(caller)
    try:
        check_lifecycle_internals(node)
        assert node.lifecycle_state == "unconfigured"
        client = caller.create_client(ChangeState, "/internals_probe/change_state")
        configure = Transition(id=Transition.TRANSITION_CONFIGURE)
        assert _request_change(node, client, executor, configure)
        assert node.lifecycle_state == "inactive"
        # rclpy alone raises in its service callback here; the replaced callback answers "no".
        assert not _request_change(node, client, executor, configure)
        assert not _request_change(node, client, executor, Transition(label="no_such_transition"))
        assert node.lifecycle_state == "inactive"
        assert _request_change(node, client, executor, Transition(label="activate"))
        assert node.lifecycle_state == "active"
    finally:
        executor.shutdown()
        caller.destroy_node()
        node.destroy_node()


def _machine(current_state=(1, "unconfigured"), available_transitions=((1, "configure", 1, "unconfigured", 10,
                                                                          "configuring"),)):
    return SimpleNamespace(current_state=current_state, available_transitions=available_transitions)


def _service():
    return SimpleNamespace(callback=lambda req, resp: resp)


@pytest.mark.parametrize(("node", "named"), [
    (SimpleNamespace(_state_machine=_machine()), "_service_change_state"),
    (SimpleNamespace(_service_change_state=SimpleNamespace(), _state_machine=_machine()), "callback"),
    (SimpleNamespace(_service_change_state=_service()), "_state_machine"),
    (SimpleNamespace(_service_change_state=_service(), _state_machine=SimpleNamespace(available_transitions=())),
     "current_state"),
    (SimpleNamespace(_service_change_state=_service(), _state_machine=_machine(current_state="unconfigured")),
     "current_state"),
    (SimpleNamespace(_service_change_state=_service(), _state_machine=SimpleNamespace(current_state=(1, "x"))),
     "available_transitions"),
    (SimpleNamespace(_service_change_state=_service(), _state_machine=_machine(available_transitions=[("1", 2)])),
     "available_transitions"),
], ids=["no service", "no callback", "no state machine", "no current_state", "current_state not a pair",
        "no available_transitions", "rows of another shape"])
def test_an_rclpy_without_the_internals_is_refused_naming_what_changed(node, named):
    with pytest.raises(RclpyInternalsChanged, match=named) as caught:
        check_lifecycle_internals(node)
    assert "rclpy" in str(caught.value) and "ros_lifecycle.py" in str(caught.value)


def test_a_managed_node_on_such_an_rclpy_fails_at_construction(context, monkeypatch):
    original = rclpy.lifecycle.node.LifecycleNodeMixin.__init__

    def without_change_state_service(self, *args, **kwargs):
        original(self, *args, **kwargs)
        del self._service_change_state

    monkeypatch.setattr(rclpy.lifecycle.node.LifecycleNodeMixin, "__init__", without_change_state_service)
    with pytest.raises(RclpyInternalsChanged, match="_service_change_state"):
        ManagedWaveformNode("internals_missing", context=context)


def test_the_internals_of_a_healthy_fake_pass():
    check_lifecycle_internals(SimpleNamespace(_service_change_state=_service(), _state_machine=_machine()))


class _FixedWhileConfigured(ManagedWaveformNode):
    parameters_fixed_because = "as the probe's hardware is made at configure"


def test_parameters_change_only_while_unconfigured_with_the_reason(context):
    node = _FixedWhileConfigured("unconfigured_only", context=context)
    try:
        assert node.refuse_unless_unconfigured() is None
        assert node.refuse_unless_unconfigured(["a is bad", "b is bad"]) == "a is bad; b is bad"
        node.trigger_configure()
        assert node.lifecycle_state == "inactive"
        assert node.refuse_unless_unconfigured() == (
            "unconfigured_only parameters change only while unconfigured (now inactive: deactivate and clean up "
            "first), as the probe's hardware is made at configure")
        assert node.refuse_unless_unconfigured(["a is bad"]) == "a is bad"   # the values' own reason comes first
        node.trigger_activate()
        assert "(now active:" in node.refuse_unless_unconfigured()
        node.trigger_deactivate()
        node.trigger_cleanup()
        assert node.lifecycle_state == "unconfigured"
        assert node.refuse_unless_unconfigured() is None
    finally:
        node.destroy_node()
