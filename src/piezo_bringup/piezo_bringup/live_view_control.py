"""The live view's side of ``view_allow_control``: clients' parameter requests forwarded to the nodes.

:class:`ParameterBridge` answers the Foxglove server's get and set requests (on the SDK's thread)
with the nodes' own ``get_parameters`` / ``set_parameters`` services, waiting on each call with a
deadline while the node's executor takes the answers (it never spins from the SDK's thread);
:mod:`piezo_bringup.view_parameters` says which names are reachable and how values convert.
:class:`SubscriptionCounter` and :class:`ControlListener` are the server listeners.
"""

from __future__ import annotations

import collections
import threading
import time

from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter import parameter_value_to_python

from piezo_bringup.view_parameters import ControlRefused, ViewParameters, protocol_parameter, ros_value

__all__ = ["ControlListener", "ParameterBridge", "SubscriptionCounter"]


class SubscriptionCounter:
    """Server listener: how many channel subscriptions the clients hold (for /diagnostics)."""

    def __init__(self):
        self.active = 0
        self.total = 0

    def on_subscribe(self, client, channel) -> None:
        self.active += 1
        self.total += 1

    def on_unsubscribe(self, client, channel) -> None:
        self.active = max(0, self.active - 1)


_ROS_TYPES = {"bool": RosParameter.Type.BOOL, "integer": RosParameter.Type.INTEGER,
              "double": RosParameter.Type.DOUBLE, "string": RosParameter.Type.STRING,
              "string array": RosParameter.Type.STRING_ARRAY}


class ParameterBridge:
    """The clients' parameter requests, forwarded to the nodes' parameter services (module notes).

    Called on the SDK's thread: it sends requests (``call_async``) and waits on their futures,
    never spinning, while the node's executor takes the answers. What it changed and refused is
    queued in ``outcomes`` for the node's thread to count and report.
    """

    def __init__(self, node: Node, control: ViewParameters, timeout_s: float):
        self.control = control
        self.timeout_s = float(timeout_s)
        prefix = control.prefix
        self.getters = {n: node.create_client(GetParameters, f"{prefix}/{n}/get_parameters") for n in control.nodes}
        self.setters = {n: node.create_client(SetParameters, f"{prefix}/{n}/set_parameters") for n in control.nodes}
        self.last_read: dict[str, object] = {}     # protocol name -> last value a node gave (a timeout answers it)
        self.outcomes: collections.deque = collections.deque()   # ("changed" | "refused" | "unread", text, count)
        self._lock = threading.Lock()      # one request at a time, whichever client sent it

    def _await(self, calls: dict) -> dict:
        """``{key: (client, future)}`` -> ``{key: response or None}`` (None: no answer within the timeout)."""
        deadline = time.monotonic() + self.timeout_s
        out = {}
        for key, (client, future) in calls.items():
            answered = threading.Event()
            future.add_done_callback(lambda _f, e=answered: e.set())
            if answered.wait(max(0.0, deadline - time.monotonic())) and future.result() is not None:
                out[key] = future.result()
            else:
                client.remove_pending_request(future)
                future.cancel()
                out[key] = None
        return out

    def _read(self, selection: dict) -> dict:
        """``{node: [reachable, ...]}`` -> ``{protocol name: value}`` of the nodes that answered."""
        calls = {node: (self.getters[node], self.getters[node].call_async(
                     GetParameters.Request(names=[r.spec.name for r in targets])))
                 for node, targets in selection.items() if self.getters[node].service_is_ready()}
        values = {}
        for node, response in self._await(calls).items():
            if response is None:
                self.outcomes.append(("unread", f"{self.control.prefix}/{node} did not answer get_parameters within "
                                                f"{self.timeout_s:g} s", 1))
                continue
            for r, value in zip(selection[node], response.values):
                value = parameter_value_to_python(value)
                if value is not None:
                    values[r.name] = self.last_read[r.name] = value
        return values

    def _answer(self, selection: dict, values: dict) -> list:
        return [p for node, targets in selection.items() for r in targets
                if r.name in values and (p := protocol_parameter(r.name, r.spec, values[r.name])) is not None]

    def get(self, names: list[str]) -> list:
        """The protocol's getParameters: the current values of the reachable ones among ``names``."""
        with self._lock:
            selection = self.control.select(names)
            return self._answer(selection, self._read(selection))

    def set(self, parameters: list, client_id: int) -> list:
        """The protocol's setParameters: forward, then answer with what the nodes hold afterwards."""
        with self._lock:
            refused: list[str] = []
            plan: dict[str, list] = {}      # node -> [(reachable, ROS value)]: the changes to send
            shown: dict[str, list] = {}     # node -> [reachable]: every reachable one named, to answer with
            for p in parameters:
                try:
                    target = self.control.resolve(p.name)
                except ControlRefused as exc:
                    refused.append(str(exc))
                    continue
                if target not in shown.setdefault(target.node, []):
                    shown[target.node].append(target)
                try:
                    plan.setdefault(target.node, []).append((target, ros_value(target.spec, p.get_value())))
                except ControlRefused as exc:
                    refused.append(str(exc))
                except Exception as exc:  # noqa: BLE001 - a value the SDK cannot decode (bad base64)
                    refused.append(f"{p.name!r}: {exc}")
            calls = {}
            for node, changes in plan.items():
                if not self.setters[node].service_is_ready():
                    refused += [f"{r.name}: {self.control.prefix}/{node} is not running" for r, _ in changes]
                    continue
                msgs = [RosParameter(r.spec.name, _ROS_TYPES[r.spec.type_name], v).to_parameter_msg()
                        for r, v in changes]
                calls[node] = (self.setters[node], self.setters[node].call_async(SetParameters.Request(
                    parameters=msgs)))
            silent = set()
            for node, response in self._await(calls).items():
                if response is None:
                    silent.add(node)
                    refused += [f"{r.name} = {v!r}: {self.control.prefix}/{node} did not answer within "
                                f"{self.timeout_s:g} s" for r, v in plan[node]]
                    continue
                for (r, v), result in zip(plan[node], response.results):
                    if result.successful:
                        self.last_read[r.name] = v      # what the node holds now, should the re-read not answer
                        self.outcomes.append(("changed", f"{r.name} = {v!r} (client {client_id})", 1))
                    else:
                        refused.append(f"{r.name} = {v!r}: {result.reason or 'refused by the node'}")
            if refused:
                self.outcomes.append(("refused", f"client {client_id}: " + "; ".join(refused), len(refused)))
            # What the nodes hold now (read again); of a node that did not answer, the values last read.
            values = {r.name: self.last_read[r.name] for targets in shown.values() for r in targets
                      if r.name in self.last_read}
            values.update(self._read({node: targets for node, targets in shown.items() if node not in silent}))
            return self._answer(shown, values)


class ControlListener(SubscriptionCounter):
    """Server listener with the protocol's parameters (``view_allow_control: true``)."""

    def __init__(self, bridge: ParameterBridge, log):
        super().__init__()
        self.bridge = bridge
        self.log = log

    def on_get_parameters(self, client, param_names, request_id=None) -> list:
        try:
            return self.bridge.get(list(param_names))
        except Exception as exc:  # noqa: BLE001 - the SDK's thread must not die on one request
            self.log.error(f"getParameters failed: {type(exc).__name__}: {exc}")
            return []

    def on_parameters_subscribe(self, param_names) -> None:
        # Nothing to start: the SDK sends its subscribers the values each setParameters answers with
        # (without this method it logs an AttributeError for every subscription).
        pass

    def on_parameters_unsubscribe(self, param_names) -> None:
        pass

    def on_set_parameters(self, client, parameters, request_id=None) -> list:
        try:
            return self.bridge.set(list(parameters), client.id)
        except Exception as exc:  # noqa: BLE001
            self.log.error(f"setParameters failed: {type(exc).__name__}: {exc}")
            return []
