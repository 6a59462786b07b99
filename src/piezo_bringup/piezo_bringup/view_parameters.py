"""What a client of the live view may change (pure): reachable parameters, their names and values.

With ``view_allow_control: true`` the ``live_view`` node serves the Foxglove WebSocket
protocol's parameters (getParameters / setParameters) and forwards them to the nodes'
own parameter services. This module decides everything that needs no ROS:

- which parameters are reachable: those of the nodes of the view's own namespace whose
  :class:`~piezo_model.parameters.ParameterSpec` is ``dynamic`` (the ones a node accepts while it
  runs), never the view's own;
- their names on the protocol, foxglove_bridge's style: ``<namespace>/<node>.<parameter>``, e.g.
  ``/piezo/trajectory_generator.amplitude_um`` (``/trajectory_generator.amplitude_um`` in the
  root namespace). Any other name is refused with the reason, without a call;
- a client's value as the ROS type the spec says (bool, integer, double, string, list of
  strings), refusing a type mismatch or a float that is not finite with the reason, and a ROS
  value back as a protocol parameter.

Ranges and choices are not checked here: the node checks them, as for any other client, and its
reason is the one reported.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence

from foxglove.websocket import Parameter, ParameterValue

from piezo_bringup.live_view import is_loopback

__all__ = ["ControlRefused", "Reachable", "ViewParameters", "exposure_warning", "protocol_parameter", "ros_value"]

#: The largest integer a ROS integer parameter (int64) holds.
INT64_MAX = 2**63 - 1


def exposure_warning(host: str, port: int, control: bool) -> str | None:
    """What to warn of when the view binds ``host`` (None on loopback): who can see, and with control, change.

    The protocol has no authentication: off loopback, anyone who reaches the port sees the graph;
    with ``view_allow_control`` they can also change the nodes' run-time parameters, which the
    warning says in so many words (the node logs it as an error).
    """
    if is_loopback(host):
        return None
    if control:
        return (f"view_host {host!r} is not loopback and view_allow_control is true: anyone who reaches port {port} "
                "can change the graph's run-time parameters (trajectory, feedforward, monitor) without "
                "authentication; bind 127.0.0.1 or set view_allow_control false")
    return (f"view_host {host!r} is not loopback: anyone who reaches it sees the graph (the Foxglove WebSocket "
            "protocol has no authentication)")


class ControlRefused(ValueError):
    """A client's parameter change that is refused before any call; ``str()`` is the reason."""


@dataclasses.dataclass(frozen=True)
class Reachable:
    """One parameter a client of the view may read and change.

    Attributes
    ----------
    name : str
        Its name on the protocol (``/piezo/trajectory_generator.amplitude_um``).
    node : str
        The node's name (``trajectory_generator``), in the view's namespace.
    spec : ParameterSpec
        The parameter's spec (``piezo_model.parameters``); ``spec.name`` is the ROS name.

    """

    name: str
    node: str
    spec: object


def _kind(value) -> str:
    """What a client sent, in words (for a reason)."""
    if value is None:
        return "no value"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, bytes):
        return "a byte array"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def ros_value(spec, value):
    """A client's ``value`` (a native value, ``Parameter.get_value()``) as the type of ``spec``.

    An integer is taken for a double (JSON has one kind of number: 2 is 2.0), and a whole,
    finite number for an integer; anything else of another type is refused.

    Returns
    -------
    bool, int, float, str or list of str
        The value to set, of the ROS type ``spec.type_name``.

    Raises
    ------
    ControlRefused
        The value is not of the parameter's type, is not finite, or is out of int64.

    """
    name, default = spec.name, spec.default
    if value is None:
        raise ControlRefused(f"{name}: no value given (a parameter cannot be unset)")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ControlRefused(f"{name} must be true or false, got {_kind(value)} {value!r}")
        return value
    if isinstance(default, (int, float)) and not isinstance(value, bool) and isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ControlRefused(f"{name} must be a finite number, got {value!r}")
        if isinstance(default, float):
            try:
                return float(value)
            except OverflowError:       # an integer beyond a double's range
                raise ControlRefused(f"{name}: {value!r} is beyond a double's range") from None
        if isinstance(value, float):
            if not value.is_integer():
                raise ControlRefused(f"{name} must be an integer, got {value!r}")
            value = int(value)
        if not -INT64_MAX - 1 <= value <= INT64_MAX:
            raise ControlRefused(f"{name}: {value!r} does not fit a 64-bit integer")
        return value
    if isinstance(default, (int, float)):
        want = "an integer" if isinstance(default, int) else "a number"
        raise ControlRefused(f"{name} must be {want}, got {_kind(value)} {value!r}")
    if isinstance(default, list):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ControlRefused(f"{name} must be a list of strings, got {_kind(value)} {value!r}")
        return list(value)
    if not isinstance(value, str):
        raise ControlRefused(f"{name} must be a string, got {_kind(value)} {value!r}")
    return value


def protocol_parameter(name: str, spec, value) -> Parameter | None:
    """A ROS parameter's value (of ``spec``'s type) as the protocol's parameter called ``name``.

    A double keeps its type on the wire (``"type": "float64"``, so 2.0 is not taken for the
    integer 2), and an empty list of strings goes as an array without a float hint. None (the
    node has no such value, or a double that is not finite, which JSON cannot carry) gives None.
    """
    default = spec.default
    if value is None:
        return None
    if isinstance(default, bool):
        return Parameter(name, value=ParameterValue.Bool(bool(value)))
    if isinstance(default, int):
        return Parameter(name, value=ParameterValue.Integer(int(value)))
    if isinstance(default, float):
        value = float(value)
        return Parameter(name, value=ParameterValue.Float64(value)) if math.isfinite(value) else None
    if isinstance(default, list):
        # type=None given: left to itself the SDK hints an empty array as float64_array
        return Parameter(name, value=ParameterValue.Array([ParameterValue.String(str(v)) for v in value]), type=None)
    return Parameter(name, value=ParameterValue.String(str(value)))


class ViewParameters:
    """The parameters the clients of one view reach (see the module notes).

    Parameters
    ----------
    namespace : str
        The view's namespace (``/piezo``; ``/`` for the root).
    tables : mapping
        ``{node name: its ParameterSpec table}`` (``piezo_model.parameters.NODE_PARAMETERS``).
    own_node : str
        The view's own name: none of its parameters is ever reachable (a client must not widen
        its own access), dynamic or not.

    """

    def __init__(self, namespace: str, tables: Mapping[str, Sequence], own_node: str = "live_view"):
        self.prefix = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.own_node = own_node
        self.tables = {node: tuple(table) for node, table in tables.items()}
        self.reachable: dict[str, Reachable] = {
            self.name_of(node, spec.name): Reachable(self.name_of(node, spec.name), node, spec)
            for node, table in self.tables.items() if node != own_node for spec in table if spec.dynamic}

    @property
    def nodes(self) -> list[str]:
        """The nodes with at least one reachable parameter, sorted."""
        return sorted({r.node for r in self.reachable.values()})

    def name_of(self, node: str, parameter: str) -> str:
        """The protocol's name of a node's parameter: ``<namespace>/<node>.<parameter>``."""
        return f"{self.prefix}/{node}.{parameter}"

    def resolve(self, name: str) -> Reachable:
        """The reachable parameter that ``name`` names.

        Raises
        ------
        ControlRefused
            With the reason: not a name of the form ``<namespace>/<node>.<parameter>``, another
            namespace, an unknown node or parameter, the view's own, or not dynamic.

        """
        if name in self.reachable:
            return self.reachable[name]
        node_path, dot, parameter = str(name).partition(".")
        expected = f"expected {self.name_of('<node>', '<parameter>')}"
        if not node_path.startswith("/") or not dot or not parameter:
            raise ControlRefused(f"{name!r} is not a parameter name of this view: {expected}")
        namespace, _, node = node_path.rpartition("/")
        if namespace != self.prefix:
            raise ControlRefused(f"{name!r} is not in this view's namespace {self.prefix or '/'}: {expected}")
        if node == self.own_node:
            raise ControlRefused(f"{name!r}: the view's own parameters cannot be changed by its clients")
        table = self.tables.get(node)
        if table is None:
            raise ControlRefused(f"{name!r}: no node {node!r} with parameters the view reaches "
                                 f"(reachable: {', '.join(self.nodes)})")
        spec = next((s for s in table if s.name == parameter), None)
        if spec is None:
            raise ControlRefused(f"{name!r}: {node} has no parameter {parameter!r}")
        raise ControlRefused(f"{name!r} is not dynamic: {node} reads {parameter} at start-up only "
                             "(restart it with the new value)")

    def select(self, names: Iterable[str]) -> dict[str, list[Reachable]]:
        """``{node: [reachable, ...]}`` of a getParameters: every reachable one when ``names`` is empty.

        Names that are not reachable are left out (a get has nothing to refuse), each once, in the
        order asked.
        """
        names = list(names)
        wanted = list(self.reachable) if not names else [n for n in dict.fromkeys(names) if n in self.reachable]
        out: dict[str, list[Reachable]] = {}
        for n in wanted:
            r = self.reachable[n]
            out.setdefault(r.node, []).append(r)
        return out
