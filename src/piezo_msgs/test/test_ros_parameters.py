"""declare_parameters and ParameterHandler: a value outside a parameter's choices is refused, naming them."""

from __future__ import annotations

import dataclasses

import pytest
import rclpy
from piezo_waveform.ros_parameters import ParameterHandler, declare_parameters, outside_choices
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter


@dataclasses.dataclass(frozen=True)
class Spec:
    """The attributes of piezo_model.parameters.ParameterSpec that declaration reads."""

    name: str
    default: object
    description: str = ""
    range: tuple | None = None
    choices: tuple | None = None
    dynamic: bool = False


TABLE = (Spec("storage", "mcap", choices=("mcap", "sqlite3")), Spec("chunk_s", 1.0, range=(0.1, 10.0)),
         Spec("gain", 2.0, dynamic=True))


def _node(context, name: str, **overrides):
    return rclpy.create_node(name, context=context, start_parameter_services=False, enable_rosout=False,
                             parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_outside_choices_names_the_valid_ones():
    assert outside_choices(TABLE, {"storage": "sqlite3", "chunk_s": 99.0}) == []   # ranges are rclpy's job
    assert outside_choices(TABLE, {"storage": "bogus"}) == ["storage must be one of ['mcap', 'sqlite3'], got 'bogus'"]


@pytest.mark.parametrize("read_at_start_only", [True, False], ids=["read at start", "handler"])
def test_a_start_up_value_outside_the_choices_is_refused_naming_them(context, read_at_start_only):
    node = _node(context, "choices_start", storage="bogus")
    try:
        with pytest.raises(InvalidParameterValueException) as caught:
            declare_parameters(node, TABLE, read_at_start_only)
        assert "storage must be one of ['mcap', 'sqlite3'], got 'bogus'" in str(caught.value)
    finally:
        node.destroy_node()
    node = _node(context, "choices_start_ok", storage="sqlite3")
    try:
        assert declare_parameters(node, TABLE, read_at_start_only) == {"storage": "sqlite3", "chunk_s": 1.0,
                                                                        "gain": 2.0}
    finally:
        node.destroy_node()


def test_a_run_time_value_outside_the_choices_is_refused_naming_them_before_anything_else(context):
    node = _node(context, "choices_run_time")
    try:
        declare_parameters(node, TABLE)
        bad = node.set_parameters([Parameter("storage", value="bogus")])[0]
        assert not bad.successful and "one of ['mcap', 'sqlite3']" in bad.reason, bad.reason
        good = node.set_parameters([Parameter("storage", value="sqlite3")])[0]
        assert not good.successful and "read at start-up" in good.reason, good.reason   # a valid choice, still fixed
        assert node.get_parameter("storage").value == "mcap"
    finally:
        node.destroy_node()


def test_a_handler_refuses_a_value_outside_the_choices_even_when_its_validator_accepts_it(context):
    node = _node(context, "choices_handler")
    applied = []
    try:
        handler = ParameterHandler(node, TABLE, validate=lambda changes: None, apply=applied.append)
        bad = node.set_parameters([Parameter("storage", value="bogus")])[0]
        assert not bad.successful and "one of ['mcap', 'sqlite3']" in bad.reason, bad.reason
        assert applied == [] and handler.values["storage"] == "mcap"
        assert node.set_parameters([Parameter("storage", value="sqlite3")])[0].successful
        assert applied == [{"storage": "sqlite3"}] and handler.values["storage"] == "sqlite3"
    finally:
        node.destroy_node()


def test_a_handler_names_the_parameters_that_are_not_dynamic(context):
    node = _node(context, "fixed_while_streaming")
    try:
        handler = ParameterHandler(node, TABLE, validate=lambda changes: None)
        assert handler.refuse_fixed({"gain": 3.0}) is None
        assert handler.refuse_fixed({"gain": 3.0, "storage": "sqlite3", "chunk_s": 2.0}) == (
            "['chunk_s', 'storage'] cannot change while streaming (restart the node)")
    finally:
        node.destroy_node()
