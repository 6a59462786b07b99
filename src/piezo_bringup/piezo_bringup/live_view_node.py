"""``live_view``: the running graph in a browser, over the Foxglove WebSocket protocol.

Serves the Foxglove WebSocket protocol (the Foxglove SDK, ``foxglove-sdk``) on
``view_host:view_port`` (127.0.0.1:8765): open it in the Foxglove app or Lichtblick
(``ws://127.0.0.1:8765``) with the shipped layout ``config/foxglove_layout.json``. Channels, all
JSON with a JSON schema (Foxglove has no schema of its own for a sampled series), named under the
node's namespace (``/piezo/view/...``):

- ``view/desired``, ``view/measured``, ``view/error`` [um], ``view/drive`` [V, or C in the charge
  modes], ``view/current`` [A]: one message per block, decimated to at most ``max_points_per_s``
  points per second with the min and max of each bin, each point with its sample index n and its
  time n / fs (:mod:`piezo_bringup.live_view`);
- ``view/hysteresis``: drive against measured position at the same samples;
- ``view/drive_limits`` (the latched ``drive_limits``, sent again every second for late clients),
  ``view/tracking`` (each ``tracking`` report), ``view/diagnostics`` (the latest status of every
  node on ``/diagnostics``, twice a second).

The raster image (``topography``) is not carried yet.

A page of our own (``web/`` of this package, bundled at build time from pinned npm packages, installed
to ``share/piezo_bringup/web``) is served on ``http://view_host:view_http_port`` (127.0.0.1:8080; 0:
none) by a thread of its own: only the bundle's files and ``config.json`` (which tells the page the
WebSocket port), nothing else (:func:`piezo_bringup.live_view.page_file_for`). The page speaks the same
protocol to the same server as any other client.

It never slows the graph: the subscriptions (waveform QoS) only copy each block into a bounded
queue, and one thread of its own decodes, decimates, encodes and sends. A full queue drops its
oldest block (``dropped_blocks`` on ``/diagnostics``); the drive limits, the diagnostics summary and
the tracking report each keep their latest value in a slot of their own, sent first, which no
flood of blocks pushes out; each client has a bounded outbox in the
server (``client_backlog_messages``) that loses its oldest messages when the client does not read
(``client_outbox_full`` counts the server's reports of it).

Clients can neither publish nor call services: with ``view_allow_control: false`` (the default) no
capability at all is advertised, and the server refuses a client's parameter requests itself.
With ``view_allow_control: true`` it advertises the protocol's parameters (the SDK adds
``parametersSubscribe`` to ``parameters``), and nothing else. A client then reaches only the
``dynamic`` parameters of the nodes of the view's namespace (those the nodes accept while they
run; never the view's own), named ``<namespace>/<node>.<parameter>``
(``/piezo/trajectory_generator.amplitude_um``; :mod:`piezo_bringup.view_parameters`):

- getParameters reads them from the nodes (``<ns>/<node>/get_parameters``); a node that is not
  running is absent from the answer; an empty list of names asks for all;
- setParameters forwards each change, as the parameter's ROS type, to the node's own
  ``set_parameters``, which checks it as for any client (ranges, choices, its own rules); the
  answer is what the node holds afterwards (read again), so a refused change shows the old value.
  A name that is not reachable, or a value of the wrong type or not finite, is refused without a
  call. Every refusal (the node's reason, or the view's) is counted on ``/diagnostics``
  (``parameter_refused``, the latest reasons in ``last_parameter_refused``), logged (one line per
  request, at most one a second) and sent to the clients as a warning status; accepted changes
  are logged and counted (``parameter_changes``).

The SDK calls the view on a thread of its own: the view sends the requests from there and waits for
the answers, at most ``view_control_timeout_s`` (5 s) per request and as long for the re-read, while the
node's executor takes them (it never spins from the SDK's thread); a node that does not answer in
time leaves the values as they were (the last ones read), and that is reported too. Clients that
subscribe to parameter updates hear of changes made through the view, not of others
(``ros2 param set``).

Binding anything but loopback prints a warning: the protocol has no authentication; with
``view_allow_control: true`` it is an error-level warning, as anyone who reaches the port can then
change the graph's parameters.
"""

from __future__ import annotations

import collections
import http.server
import json
import logging
import math
import os
import socket
import threading
import time
from pathlib import Path

import foxglove
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.websocket import Capability, StatusLevel
from piezo_model.parameters import LIVE_VIEW, NODE_PARAMETERS
from piezo_waveform import WARN
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    declare_parameters,
    latched_qos,
    run_node,
    samples_of,
    subscribe_waveform,
)
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter import parameter_value_to_python

from piezo_bringup.live_view import (
    PAGE_CONFIG,
    DropOldestQueue,
    LiveViewCore,
    content_type_for,
    page_file_for,
)
from piezo_bringup.view_parameters import (
    ControlRefused,
    ViewParameters,
    exposure_warning,
    protocol_parameter,
    ros_value,
)
from piezo_msgs.msg import DriveLimits, TrackingReport, Waveform

_NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}
_INTEGERS = {"type": "array", "items": {"type": "integer"}}


def _schema(title: str, properties: dict) -> dict:
    return {"title": title, "type": "object", "properties": properties, "required": sorted(properties)}


SERIES_SCHEMA = _schema("piezo.view.Series", {
    "series": {"type": "string"}, "quantity": {"type": "string"}, "unit": {"type": "string"},
    "sample_rate_hz": {"type": "number"}, "bin_samples": {"type": "integer"}, "first_sample": {"type": "integer"},
    "block_samples": {"type": "integer"},
    "sample_index": _INTEGERS, "t_s": _NUMBERS, "value": _NUMBERS})
HYSTERESIS_SCHEMA = _schema("piezo.view.Hysteresis", {
    "sample_index": _INTEGERS, "t_s": _NUMBERS, "drive": _NUMBERS, "drive_unit": {"type": "string"},
    "measured_um": _NUMBERS})
DRIVE_LIMITS_SCHEMA = _schema("piezo.view.DriveLimits", {
    "drive_quantity": {"type": "string"}, "drive_unit": {"type": "string"}, "gain": {"type": "number"},
    "output_voltage_limit_v": {"type": "number"}, "output_current_limit_a": {"type": "number"},
    "load_capacitance_f": {"type": "number"}, "input_range_v": {"type": "number"}})
TRACKING_FIELDS = ("first_sample", "samples_compared", "samples_missing", "periods", "sample_rate", "range_um",
                   "rms_error_percent", "max_error_percent", "rms_error_um", "max_error_um",
                   "hysteresis_width_percent", "hysteresis_width_um")
TRACKING_SCHEMA = _schema("piezo.view.TrackingReport", {
    f: {"type": "integer" if f in ("first_sample", "samples_compared", "samples_missing", "periods")
        else ["number", "null"]}     # null: not finite (a window with no sample compared gives NaN)
    for f in TRACKING_FIELDS})
DIAGNOSTICS_SCHEMA = _schema("piezo.view.Diagnostics", {
    "worst_level": {"type": "integer"},
    "statuses": {"type": "array", "items": _schema("piezo.view.DiagnosticStatus", {
        "name": {"type": "string"}, "level": {"type": "integer"}, "message": {"type": "string"},
        "values": {"type": "object"}})}})

#: Channel (under ``<namespace>/view/``) -> its JSON schema.
CHANNELS = {**{s: SERIES_SCHEMA for s in ("desired", "measured", "error", "drive", "current")},
            "hysteresis": HYSTERESIS_SCHEMA, "drive_limits": DRIVE_LIMITS_SCHEMA, "tracking": TRACKING_SCHEMA,
            "diagnostics": DIAGNOSTICS_SCHEMA}


def _finite_or_none(value):
    """``value``, or None where it is a float that is not finite."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


class _OutboxFullCounter(logging.Handler):
    """Counts the SDK's reports that a client's outbox is full (it then drops that client's oldest messages)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "outbox" in text and "full" in text:
            self.count += 1


class _Subscriptions:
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


class _ControlListener(_Subscriptions):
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


#: What the build puts in the bundle's folder (web/dist): the page asks for these.
_PAGE_FILES = ("index.html", "bundle.js", "bundle.css", "style.css")


def page_folder() -> Path:
    """The installed bundle of the page (``PIEZO_VIEW_PAGE_DIR`` overrides it, e.g. for a page being edited)."""
    if os.environ.get("PIEZO_VIEW_PAGE_DIR"):
        return Path(os.environ["PIEZO_VIEW_PAGE_DIR"])
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("piezo_bringup")) / "web"


class PageServer:
    """The page's HTTP server in a thread: the bundle's files (read at start) and ``config.json``, nothing else."""

    def __init__(self, host: str, port: int, folder: Path, config: dict):
        files = {}
        if folder.is_dir():
            files = {f.name: f.read_bytes() for f in folder.iterdir() if f.is_file()}
        self.files = files
        self.built = all(name in files for name in _PAGE_FILES)
        files[PAGE_CONFIG] = json.dumps(config).encode()
        missing = (b"The live view's page was not built: run `make build` with node and npm installed "
                   b"(the Foxglove WebSocket server runs all the same).\n")
        served = self

        class Handler(http.server.BaseHTTPRequestHandler):
            server_version = "piezo-live-view"

            def do_GET(self):  # noqa: N802 - the name http.server calls
                self._answer(body=True)

            def do_HEAD(self):  # noqa: N802
                self._answer(body=False)

            def _answer(self, body: bool) -> None:
                # Not built: the page's own names answer 503 with the reason, anything else 404.
                name = page_file_for(self.path, served.files if served.built else [*served.files, *_PAGE_FILES])
                if name is None:
                    code, data, kind = 404, b"not found\n", "text/plain; charset=utf-8"
                elif not served.built and name != PAGE_CONFIG:
                    code, data, kind = 503, missing, "text/plain; charset=utf-8"
                else:
                    code, data, kind = 200, served.files[name], content_type_for(name)
                served.requests += 1
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                if body:
                    self.wfile.write(data)

            def log_message(self, format, *args):  # noqa: A002 - quiet: no line per request
                pass

        self.requests = 0
        server_class = http.server.ThreadingHTTPServer
        if ":" in host:          # an IPv6 address (::1)
            server_class = type("ThreadingHTTPServer6", (server_class,), {"address_family": socket.AF_INET6})
        self.httpd = server_class((host, port), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="live_view_page", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=2.0)


class LiveView(Node):
    """Decimates the graph's streams and serves them over the Foxglove WebSocket protocol."""

    def __init__(self):
        super().__init__("live_view")
        self.params = p = declare_parameters(self, LIVE_VIEW)
        self.diag = DiagnosticsReporter(self, "live_view")
        control = bool(p["view_allow_control"])
        exposed = exposure_warning(p["view_host"], p["view_port"], control)
        if exposed:
            if control:       # more than a warning: anyone on the network may drive the graph
                self.get_logger().error(exposed)
            self.diag.condition(WARN, exposed)
        self.core = LiveViewCore(p["max_points_per_s"], p["history_samples"])
        self.queue = DropOldestQueue(p["queue_blocks"])
        self.outbox_full = _OutboxFullCounter()
        sdk_log = logging.getLogger("foxglove")
        sdk_log.addHandler(self.outbox_full)
        sdk_log.setLevel(logging.INFO)
        foxglove.set_log_level(logging.INFO)   # the SDK's own log, forwarded to Python's
        self.fox_context = foxglove.Context()
        ns = self.get_namespace().rstrip("/")
        self.channels = {name: foxglove.Channel(f"{ns}/view/{name}", schema=schema, context=self.fox_context)
                         for name, schema in CHANNELS.items()}
        # Never publishing or services: subscriptions only, and with control the parameters alone.
        self.bridge = None
        self.parameter_changes = 0
        if control:
            self.bridge = ParameterBridge(self, ViewParameters(ns or "/", NODE_PARAMETERS, self.get_name()),
                                          p["view_control_timeout_s"])
            self.listener = _ControlListener(self.bridge, self.get_logger())
            capabilities = [Capability.Parameters]
        else:
            self.listener = _Subscriptions()
            capabilities = []
        try:
            self.server = foxglove.start_server(
                name=f"piezo {ns or '/'} live_view", host=p["view_host"], port=p["view_port"],
                capabilities=capabilities, server_listener=self.listener, context=self.fox_context,
                message_backlog_size=p["client_backlog_messages"])
        except Exception as exc:  # noqa: BLE001 - the SDK's error types are its own: say where it failed
            raise OSError(f"cannot serve on {p['view_host']}:{p['view_port']}: {exc}") from exc
        self.port = self.server.port
        self.get_logger().info(f"Foxglove WebSocket server on ws://{p['view_host']}:{self.port} "
                               f"(channels {ns}/view/...)")
        self.page = None
        if p["view_http_port"]:
            folder = page_folder()
            try:
                self.page = PageServer(p["view_host"], p["view_http_port"], folder,
                                       {"view_port": self.port, "namespace": ns or "/"})
            except OSError as exc:
                self.server.stop()
                raise OSError(f"cannot serve the page on {p['view_host']}:{p['view_http_port']}: {exc}") from exc
            if self.page.built:
                self.get_logger().info(f"the view's page on http://{p['view_host']}:{self.page.port}/")
            else:
                self.diag.condition(WARN, f"the view's page was not built ({folder} lacks one of "
                                          f"{', '.join(_PAGE_FILES)}: make build needs node and npm); it answers 503")
        self.sent = 0
        self.statuses: dict[str, dict] = {}
        self.drive_limits: dict | None = None
        self._reported = {"dropped_blocks": 0, "client_outbox_full": 0}
        self.diag.provide(lambda: {"view_port": self.port, "view_http_port": self.page.port if self.page else 0,
                                   "page_requests": self.page.requests if self.page else 0,
                                   "queued_blocks": len(self.queue), "sent_messages": self.sent,
                                   "subscriptions": self.listener.active,
                                   **({"parameter_changes": self.parameter_changes} if control else {})})
        if control:
            reach = self.bridge.control
            self.get_logger().info(f"clients may change the run-time parameters of {', '.join(reach.nodes)} in "
                                   f"{ns or '/'} (named {reach.name_of('<node>', '<parameter>')})")
            self.create_timer(0.1, self._report_control)
        self.stopping = threading.Event()
        self.worker = threading.Thread(target=self._work, name="live_view_sender", daemon=True)
        self.worker.start()
        for topic, stream in (("desired_position", "desired"), ("drive", "drive"),
                              ("measured_position", "measured")):
            subscribe_waveform(self, topic, lambda m, s=stream: self._on_block(s, m), self.diag)
        self.create_subscription(DriveLimits, "drive_limits", self._on_limits, latched_qos())
        self.create_subscription(TrackingReport, "tracking", self._on_tracking, 100)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self.create_timer(0.5, self._tick)

    # ------------------------------------------------------------------ ROS side: copy and queue only
    def _put(self, item) -> None:
        if item[0] == "block":
            self.queue.put(item)
        else:                     # a state: its latest value, never pushed out by a flood of blocks
            self.queue.put_latest(item[0], item)

    def _on_block(self, stream: str, msg: Waveform) -> None:
        self._put(("block", stream, int(msg.first_sample), np.array(samples_of(msg)), float(msg.sample_rate),
                   msg.quantity, msg.unit))

    def _on_limits(self, msg: DriveLimits) -> None:
        self.drive_limits = {f: getattr(msg, f) for f in DRIVE_LIMITS_SCHEMA["properties"]}
        self._put(("limits", dict(self.drive_limits)))

    def _on_tracking(self, msg: TrackingReport) -> None:
        # JSON has no NaN (a browser's JSON.parse refuses it): a value that is not finite goes as null.
        self._put(("tracking", {f: _finite_or_none(getattr(msg, f)) for f in TRACKING_FIELDS}))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            level = st.level if isinstance(st.level, int) else int.from_bytes(st.level, "little")
            self.statuses[st.name] = {"name": st.name, "level": level, "message": st.message,
                                      "values": {kv.key: kv.value for kv in st.values}}

    def _tick(self) -> None:
        statuses = sorted(self.statuses.values(), key=lambda s: s["name"])
        self._put(("diagnostics", {"worst_level": max([s["level"] for s in statuses] or [0]), "statuses": statuses}))
        if self.drive_limits is not None:     # again for clients that came later (the protocol keeps nothing)
            self._put(("limits", dict(self.drive_limits)))
        for kind, now, text in (("dropped_blocks", self.queue.dropped, "oldest blocks dropped from the view's "
                                 "queue (the sender fell behind)"),
                                ("client_outbox_full", self.outbox_full.count, "a client does not read: the server "
                                 "drops its oldest messages")):
            new = now - self._reported[kind]
            if new > 0:
                self._reported[kind] = now
                self.diag.event(kind, f"{text} ({now} so far)", WARN, count=new)

    def _report_control(self) -> None:
        """What the clients' parameter requests changed and what was refused: logged, counted, reported."""
        while self.bridge.outcomes:
            kind, text, count = self.bridge.outcomes.popleft()
            if kind == "changed":
                self.parameter_changes += 1
                self.get_logger().info(f"parameter changed by a view client: {text}")
            elif kind == "unread":
                self.get_logger().warning(f"a view client's parameters: {text}", throttle_duration_sec=1.0)
            else:
                # One event per request, whatever it refused: the log line is throttled, the count is not.
                self.diag.event("parameter_refused", text, WARN, count=count)
                self.server.publish_status(f"parameter change refused: {text}", StatusLevel.Warning)

    # ------------------------------------------------------------------ sender thread
    def _work(self) -> None:
        while not self.stopping.is_set():
            item = self.queue.get(timeout_s=0.2)
            if item is None:
                continue
            try:
                self._send(item)
            except Exception as exc:  # noqa: BLE001 - the view must not die on one bad message
                self.get_logger().error(f"live view: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0)

    def _log(self, name: str, message: dict, log_time_ns: int | None = None) -> None:
        self.channels[name].log(message, log_time=log_time_ns if log_time_ns is not None else time.time_ns())
        self.sent += 1

    def _send(self, item) -> None:
        kind = item[0]
        if kind == "block":
            _, stream, first, samples, fs, quantity, unit = item
            # The messages' log time is the block's own time on the sample clock (first_sample / fs).
            stamp = int(round(first / fs * 1e9))
            for name, message in self.core.add(stream, first, samples, fs, quantity, unit):
                self._log(name, message, stamp)
        elif kind == "limits":
            limits = item[1]
            self.core.set_drive_limits(limits["drive_quantity"], limits["drive_unit"], limits["load_capacitance_f"])
            self._log("drive_limits", limits)
        elif kind == "tracking":
            report = item[1]
            stamp = int(round(report["first_sample"] / report["sample_rate"] * 1e9)) if report["sample_rate"] else None
            self._log("tracking", report, stamp)
        elif kind == "diagnostics":
            self._log("diagnostics", item[1])

    def destroy_node(self) -> None:
        self.stopping.set()
        self.worker.join(timeout=2.0)
        self.server.stop()
        if self.page is not None:
            self.page.stop()
        logging.getLogger("foxglove").removeHandler(self.outbox_full)
        super().destroy_node()


def main(args=None) -> int:
    return run_node(LiveView, "live_view", args)


if __name__ == "__main__":
    raise SystemExit(main())
