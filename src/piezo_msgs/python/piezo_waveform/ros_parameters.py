"""Declaring a node's parameters from its table, and validating every change to them.

A table is a sequence of ``piezo_model.parameters.ParameterSpec``; only its attributes (name,
default, description, range, choices, dynamic) are read here, so this module needs nothing of
``piezo_model``.
"""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.parameter import Parameter

__all__ = ["ParameterHandler", "declare_parameters", "outside_choices", "parameter_descriptor"]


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


def outside_choices(table, values) -> list[str]:
    """Reasons against each of ``values`` (``{name: value}``) that is not one of its parameter's ``choices``.

    Names without choices in ``table`` pass. Each reason names the valid choices.
    """
    choices = {spec.name: tuple(spec.choices) for spec in table if spec.choices}
    return [f"{name} must be one of {list(choices[name])}, got {value!r}"
            for name, value in values.items() if name in choices and value not in choices[name]]


def _declare(node, spec):
    if isinstance(spec.default, list) and not spec.default:
        # rclpy would take [] for a byte array: declare the type; unset, the value is the default []
        value = node.declare_parameter(spec.name, Parameter.Type.STRING_ARRAY, parameter_descriptor(spec)).value
        return [] if value is None else list(value)
    return node.declare_parameter(spec.name, spec.default, parameter_descriptor(spec)).value


def declare_parameters(node, table, read_at_start_only: bool = True) -> dict:
    """Declare a node's parameters up front from its table; return their values.

    Ranges go into the descriptors, so rclpy itself refuses out-of-range values at start-up (from a
    params file or ``-p``); a value outside a parameter's ``choices`` is refused the same way, at
    start-up and at run time, with a reason that names the choices (rclpy's descriptors have no
    field for them). With ``read_at_start_only`` the parameters are read once: a change at run
    time (``ros2 param set``) is refused with that reason rather than stored and ignored. Nodes
    whose parameters may change while they run use :class:`ParameterHandler` instead.

    Raises
    ------
    rclpy.exceptions.InvalidParameterValueException
        A value given at start-up is outside its range or its choices.

    """
    table = tuple(table)

    def refuse_outside_choices(params):
        reasons = outside_choices(table, {p.name: p.value for p in params})
        return SetParametersResult(successful=not reasons, reason="; ".join(reasons))

    # Registered before the declarations: rclpy runs it on each declared value, so a bad value
    # from -p or a params file ends the start-up.
    node.add_on_set_parameters_callback(refuse_outside_choices)
    values = {spec.name: _declare(node, spec) for spec in table}
    if read_at_start_only:
        names = sorted(values)

        def refuse(params):
            return SetParametersResult(successful=False, reason=f"{[p.name for p in params]} cannot change while "
                                       f"{node.get_name()} runs (its parameters {names} are read at start-up): "
                                       "restart it with the new value")

        node.add_on_set_parameters_callback(refuse)
        # rclpy runs the callback added last first: a value outside the choices is refused for that reason.
        node.remove_on_set_parameters_callback(refuse_outside_choices)
        node.add_on_set_parameters_callback(refuse_outside_choices)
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
        self._dynamic = {spec.name for spec in self.table if spec.dynamic}
        self._validate = validate
        self._apply = apply
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def refuse_fixed(self, changes) -> str | None:
        """Why ``changes`` cannot be applied while the node streams: parameters not ``dynamic``, or None."""
        fixed = sorted(name for name in changes if name not in self._dynamic)
        return f"{fixed} cannot change while streaming (restart the node)" if fixed else None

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
