"""The live view's parameter control without ROS: which names are reachable, refusals, value conversions."""

from __future__ import annotations

import json
import math

import pytest
from piezo_bringup.view_parameters import (
    ControlRefused,
    ViewParameters,
    exposure_warning,
    protocol_parameter,
    ros_value,
)
from piezo_model.parameters import NODE_PARAMETERS, ParameterSpec, spec

VIEW = ViewParameters("/piezo", NODE_PARAMETERS)
AMPLITUDE = "/piezo/trajectory_generator.amplitude_um"


def wire(parameter) -> dict:
    """What the SDK sends for a parameter: name, value and the optional type hint."""
    out = {"name": parameter.name, "value": parameter.get_value()}
    if parameter.type is not None:
        out["type"] = parameter.type.name
    return out


def test_only_the_dynamic_parameters_of_the_graphs_nodes_are_reachable_named_namespace_node_dot_parameter():
    expected = {f"/piezo/{node}.{s.name}" for node, table in NODE_PARAMETERS.items() if node != "live_view"
                for s in table if s.dynamic}
    assert set(VIEW.reachable) == expected
    # The nodes that accept changes at run time: the generator, the feedforward and the monitor.
    assert VIEW.nodes == ["feedforward", "tracking_monitor", "trajectory_generator"]
    assert len(VIEW.reachable) == sum(s.dynamic for n in VIEW.nodes for s in NODE_PARAMETERS[n])
    target = VIEW.resolve(AMPLITUDE)
    assert (target.node, target.spec.name, target.spec.range) == ("trajectory_generator", "amplitude_um",
                                                                  (0.0, 1.0e3))
    assert VIEW.resolve("/piezo/feedforward.input_weight_r").spec is spec("feedforward", "input_weight_r")
    # The root namespace: no prefix but the slash.
    root = ViewParameters("/", NODE_PARAMETERS)
    assert root.resolve("/trajectory_generator.amplitude_um").node == "trajectory_generator"
    assert root.name_of("feedforward", "mode") == "/feedforward.mode"


@pytest.mark.parametrize(("name", "reason"), [
    ("/piezo/amplifier.output_voltage_limit_v", "is not dynamic: amplifier reads output_voltage_limit_v at start-up"),
    ("/piezo/tube_sim.seed", "is not dynamic: tube_sim reads seed at start-up only"),
    ("/piezo/trajectory_generator.duration_s", "is not dynamic"),
    ("/piezo/trajectory_generator.no_such_thing", "trajectory_generator has no parameter 'no_such_thing'"),
    ("/piezo/teapot.amplitude_um", "no node 'teapot' with parameters the view reaches"),
    ("/piezo_y/trajectory_generator.amplitude_um", "is not in this view's namespace /piezo"),
    ("/trajectory_generator.amplitude_um", "is not in this view's namespace /piezo"),
    ("trajectory_generator.amplitude_um", "expected /piezo/<node>.<parameter>"),
    ("/piezo/trajectory_generator", "is not a parameter name of this view"),
    ("/piezo/live_view.view_allow_control", "the view's own parameters cannot be changed"),
])
def test_a_name_that_is_not_reachable_is_refused_with_the_reason(name, reason):
    with pytest.raises(ControlRefused) as err:
        VIEW.resolve(name)
    assert reason in str(err.value), str(err.value)
    assert name not in VIEW.reachable


def test_the_views_own_parameters_stay_out_of_reach_even_if_they_were_dynamic():
    tables = {"live_view": (ParameterSpec("view_allow_control", False, "", dynamic=True),),
              "trajectory_generator": NODE_PARAMETERS["trajectory_generator"]}
    view = ViewParameters("/piezo", tables)
    assert "/piezo/live_view.view_allow_control" not in view.reachable
    with pytest.raises(ControlRefused, match="own parameters"):
        view.resolve("/piezo/live_view.view_allow_control")


def test_a_get_selects_the_reachable_names_by_node_and_all_of_them_when_none_are_named():
    got = VIEW.select([AMPLITUDE, "/piezo/amplifier.output_voltage_limit_v", AMPLITUDE,
                       "/piezo/tracking_monitor.range_um", "nonsense"])
    assert {node: [r.name for r in rs] for node, rs in got.items()} == {
        "trajectory_generator": [AMPLITUDE], "tracking_monitor": ["/piezo/tracking_monitor.range_um"]}
    everything = VIEW.select([])
    assert sorted(everything) == VIEW.nodes
    assert sum(len(rs) for rs in everything.values()) == len(VIEW.reachable)


def test_values_become_the_ros_type_of_the_spec():
    amplitude = spec("trajectory_generator", "amplitude_um")
    # An integer for a double (JSON's 2 is 2.0): a float of the same value.
    assert ros_value(amplitude, 2) == 2.0 and type(ros_value(amplitude, 2)) is float
    assert ros_value(amplitude, 1.25) == 1.25
    # Out of range is not refused here: the node checks ranges, as for any client.
    assert ros_value(amplitude, 5000.0) == 5000.0
    harmonics = spec("trajectory_generator", "harmonics")
    assert ros_value(harmonics, 5) == 5 and type(ros_value(harmonics, 5)) is int
    assert ros_value(harmonics, 7.0) == 7 and type(ros_value(harmonics, 7.0)) is int
    learning = spec("feedforward", "ilc_learning_enabled")
    assert ros_value(learning, False) is False
    assert ros_value(spec("trajectory_generator", "trajectory"), "sine") == "sine"
    topics = spec("trajectory_generator", "wait_for_topics")
    assert ros_value(topics, ["drive:1", "amplifier_input"]) == ["drive:1", "amplifier_input"]
    assert ros_value(topics, []) == []


@pytest.mark.parametrize(("node", "name", "value", "reason"), [
    ("trajectory_generator", "amplitude_um", math.nan, "amplitude_um must be a finite number, got nan"),
    ("trajectory_generator", "amplitude_um", math.inf, "amplitude_um must be a finite number, got inf"),
    ("trajectory_generator", "amplitude_um", -math.inf, "must be a finite number"),
    ("trajectory_generator", "amplitude_um", "2.0", "amplitude_um must be a number, got a string '2.0'"),
    ("trajectory_generator", "amplitude_um", True, "amplitude_um must be a number, got a boolean True"),
    ("trajectory_generator", "amplitude_um", 10**400, "beyond a double's range"),
    ("trajectory_generator", "amplitude_um", None, "no value given"),
    ("trajectory_generator", "amplitude_um", [1.0], "must be a number, got a list"),
    ("feedforward", "ilc_learning_enabled", "true", "ilc_learning_enabled must be true or false, got a string "
                                                    "'true'"),
    ("feedforward", "ilc_learning_enabled", 1, "must be true or false, got an integer 1"),
    ("trajectory_generator", "harmonics", 3.5, "harmonics must be an integer, got 3.5"),
    ("trajectory_generator", "harmonics", math.nan, "must be a finite number"),
    ("trajectory_generator", "harmonics", 2**63, "does not fit a 64-bit integer"),
    ("trajectory_generator", "harmonics", False, "harmonics must be an integer, got a boolean False"),
    ("trajectory_generator", "trajectory", 3, "trajectory must be a string, got an integer 3"),
    ("trajectory_generator", "wait_for_topics", ["a", 2], "must be a list of strings"),
    ("trajectory_generator", "wait_for_topics", "amplifier_input", "must be a list of strings, got a string"),
    ("trajectory_generator", "frame_id", {"k": 1}, "frame_id must be a string, got an object"),
])
def test_a_value_of_another_type_or_not_finite_is_refused_with_the_reason(node, name, value, reason):
    with pytest.raises(ControlRefused) as err:
        ros_value(spec(node, name), value)
    assert reason in str(err.value), str(err.value)


def test_ros_values_go_back_with_the_type_the_protocol_needs():
    amplitude = spec("trajectory_generator", "amplitude_um")
    # A whole double keeps its float64 hint: the client must not take it for an integer.
    assert wire(protocol_parameter(AMPLITUDE, amplitude, 2.0)) == {"name": AMPLITUDE, "value": 2.0,
                                                                  "type": "Float64"}
    assert wire(protocol_parameter("h", spec("trajectory_generator", "harmonics"), 3)) == {"name": "h", "value": 3}
    assert wire(protocol_parameter("b", spec("feedforward", "ilc_learning_enabled"), True)) == {
        "name": "b", "value": True}
    assert wire(protocol_parameter("s", spec("trajectory_generator", "trajectory"), "sine")) == {
        "name": "s", "value": "sine"}
    topics = spec("trajectory_generator", "wait_for_topics")
    assert wire(protocol_parameter("t", topics, ["a", "b"])) == {"name": "t", "value": ["a", "b"]}
    # An empty list of strings: no float64_array hint (the SDK's guess for an empty array).
    assert wire(protocol_parameter("t", topics, [])) == {"name": "t", "value": []}
    # Nothing to send: no value, or a double JSON cannot carry.
    assert protocol_parameter(AMPLITUDE, amplitude, None) is None
    assert protocol_parameter(AMPLITUDE, amplitude, math.nan) is None
    # And round trip: what goes out comes back in as the same ROS value.
    for name, value in (("amplitude_um", 1.5), ("harmonics", 9), ("trajectory", "chirp"), ("wait_for_topics", ["x"])):
        s = spec("trajectory_generator", name)
        back = protocol_parameter("p", s, value).get_value()
        assert ros_value(s, json.loads(json.dumps(back))) == value


def test_off_loopback_the_warning_says_who_can_see_and_with_control_who_can_change_the_parameters():
    for host in ("127.0.0.1", "127.0.0.5", "::1", "localhost"):
        assert exposure_warning(host, 8765, control=True) is None
    seen = exposure_warning("0.0.0.0", 8765, control=False)
    assert "'0.0.0.0' is not loopback" in seen and "sees the graph" in seen and "change" not in seen
    changed = exposure_warning("192.168.1.20", 9000, control=True)
    assert "'192.168.1.20' is not loopback and view_allow_control is true" in changed
    assert "anyone who reaches port 9000 can change the graph's run-time parameters" in changed
    assert "without authentication" in changed
