"""``live_view``: the running graph in a browser, over the Foxglove WebSocket protocol.

Serves the Foxglove WebSocket protocol (the Foxglove SDK, ``foxglove-sdk``) on
``view_host:view_port`` (127.0.0.1:8765): open it in the Foxglove app or Lichtblick
(``ws://127.0.0.1:8765``) with the shipped layout ``config/foxglove_layout.json`` (a raster's:
``config/foxglove_raster_layout.json``). Channels, all JSON with a JSON schema
(:mod:`piezo_bringup.live_view_schemas`), named under the node's namespace (``/piezo/view/...``):

- ``view/desired``, ``view/measured``, ``view/error`` [um], ``view/drive`` [V, or C in the charge
  modes], ``view/current`` [A]: one message per run of contiguous blocks (the sender wakes at most
  ``SEND_RATE_HZ`` times a second and joins what came since), decimated to at most ``max_points_per_s``
  points per second with the min and max of each bin, each point with its sample index n and its
  time n / fs (:mod:`piezo_bringup.live_view`);
- ``view/hysteresis``: drive against measured position at the same samples;
- ``view/drive_limits`` (the latched ``drive_limits``, sent again every second for late clients),
  ``view/tracking`` (each ``tracking`` report), ``view/diagnostics`` (the latest status of every
  node on ``/diagnostics``, twice a second).

- ``view/image_trace``, ``view/image_retrace``: the raster image as it builds, twice a second
  while it changes, as Foxglove's own ``foxglove.RawImage`` (JSON, ``32FC1``: the heights scaled
  to 0..1 over the image's range, which the message carries) for the Foxglove app's Image panel
  and for the page: the height of ``image_topic`` (``/piezo_z/topography``) in the pixel the
  namespace's desired x and the sample's time give, the offline open-loop image's pixels
  (:mod:`piezo_bringup.live_image`). Only when the namespace's ``trajectory`` is ``raster_fast``:
  run the view in the fast axis' namespace (``piezo-experiment raster --view`` does).

A page of our own (``web/`` of this package, bundled at build time from pinned npm packages, installed
to ``share/piezo_bringup/web``) is served on ``http://view_host:view_http_port`` (127.0.0.1:8080; 0:
none) by a thread of its own: only the bundle's files and ``config.json`` (which tells the page the
WebSocket port), nothing else (:func:`piezo_bringup.live_view.page_file_for`). The page speaks the same
protocol to the same server as any other client.

It never slows the graph: the subscriptions (waveform QoS, raw, spun by rclpy's events executor)
only read each block's fields into a bounded queue, and one thread of its own decodes, decimates, encodes and
sends. At start the producers count the view among their readers
(:func:`piezo_bringup.graph.positioning_graph`). A full queue drops its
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

import json
import logging
import queue
import threading
import time

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.websocket import Capability, StatusLevel
from piezo_model.parameters import LIVE_VIEW, NODE_PARAMETERS
from piezo_waveform import WARN
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    declare_parameters,
    latched_qos,
    run_node,
    subscribe_waveform,
)
from rclpy.node import Node

from piezo_bringup.live_image import DIRECTIONS, LiveRasterImage, raster_geometry
from piezo_bringup.live_view import DropOldestQueue, LiveViewCore, merge_contiguous, parse_waveform_cdr
from piezo_bringup.live_view_control import ControlListener, ParameterBridge, SubscriptionCounter
from piezo_bringup.live_view_page import PAGE_FILES, PageServer, page_folder
from piezo_bringup.live_view_schemas import CHANNELS, DRIVE_LIMITS_SCHEMA, TRACKING_FIELDS, finite_or_none
from piezo_bringup.view_parameters import ViewParameters, exposure_warning
from piezo_msgs.msg import DriveLimits, TrackingReport, TrajectoryInfo

__all__ = ["CHANNELS", "LiveView", "main"]

#: The sender's wake-ups per second at most (the page redraws at 10 Hz).
SEND_RATE_HZ = 10.0

try:      # orjson encodes the view's floats 20x faster (measured); json where it is not installed
    import orjson

    def encode_json(message) -> bytes:
        """A message as JSON bytes (a float that is not finite becomes null: the core sends None there)."""
        return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
except ImportError:  # pragma: no cover - a real install without orjson
    def encode_json(message) -> bytes:
        """A message as JSON bytes."""
        return json.dumps(message).encode("utf-8")


class _OutboxFullCounter(logging.Handler):
    """Counts the SDK's reports that a client's outbox is full (it then drops that client's oldest messages)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if "outbox" in text and "full" in text:
            self.count += 1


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
        self.image = LiveRasterImage()    # the sender thread's, as the core
        # Each stream's reader, for its publisher count on /diagnostics: the writers this side has
        # matched (a writer may count this reader before, and what it sends meanwhile may not arrive).
        self.readers: dict = {}
        self.queue = DropOldestQueue(p["queue_blocks"])
        self.outbox_full = _OutboxFullCounter()
        sdk_log = logging.getLogger("foxglove")
        sdk_log.addHandler(self.outbox_full)
        sdk_log.setLevel(logging.INFO)
        foxglove.set_log_level(logging.INFO)   # the SDK's own log, forwarded to Python's
        ns = self.get_namespace().rstrip("/")
        self._serve(ns, control)
        self.page = self._serve_page(ns) if p["view_http_port"] else None
        self.sent = 0
        self.statuses: dict[str, dict] = {}
        self.drive_limits: dict | None = None
        self._reported = {"dropped_blocks": 0, "client_outbox_full": 0}
        self.image_reason = ""
        self.image_warnings: queue.SimpleQueue = queue.SimpleQueue()    # sender thread -> /diagnostics
        self.diag.provide(self._status_values)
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
            self.readers[stream] = subscribe_waveform(self, topic, lambda m, s=stream: self._on_block(s, m),
                                                      self.diag, raw=True)
        self.create_subscription(DriveLimits, "drive_limits", self._on_limits, latched_qos())
        self.create_subscription(TrajectoryInfo, "trajectory", self._on_trajectory, latched_qos())
        if p["image_topic"]:
            self.readers["height"] = subscribe_waveform(self, p["image_topic"], self._on_height, self.diag, raw=True)
        self.create_subscription(TrackingReport, "tracking", self._on_tracking, 100)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self.create_timer(0.5, self._tick)

    def _serve(self, ns: str, control: bool) -> None:
        """The channels and the Foxglove WebSocket server (with control: the parameters capability only)."""
        p = self.params
        self.fox_context = foxglove.Context()
        self.channels = {name: foxglove.Channel(f"{ns}/view/{name}", schema=schema, context=self.fox_context)
                         for name, schema in CHANNELS.items()}
        # Never publishing or services: subscriptions only, and with control the parameters alone.
        self.bridge = None
        self.parameter_changes = 0
        if control:
            self.bridge = ParameterBridge(self, ViewParameters(ns or "/", NODE_PARAMETERS, self.get_name()),
                                          p["view_control_timeout_s"])
            self.listener = ControlListener(self.bridge, self.get_logger())
            capabilities = [Capability.Parameters]
        else:
            self.listener = SubscriptionCounter()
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

    def _serve_page(self, ns: str) -> PageServer:
        """The page's HTTP server (the WebSocket server stopped if it cannot start)."""
        p = self.params
        folder = page_folder()
        try:
            page = PageServer(p["view_host"], p["view_http_port"], folder, {"view_port": self.port,
                                                                            "namespace": ns or "/"})
        except OSError as exc:
            self.server.stop()
            raise OSError(f"cannot serve the page on {p['view_host']}:{p['view_http_port']}: {exc}") from exc
        if page.built:
            self.get_logger().info(f"the view's page on http://{p['view_host']}:{page.port}/")
        else:
            self.diag.condition(WARN, f"the view's page was not built ({folder} lacks one of "
                                      f"{', '.join(PAGE_FILES)}: make build needs node and npm); it answers 503")
        return page

    def _status_values(self) -> dict:
        """The view's values on /diagnostics."""
        page = self.page
        return {"view_port": self.port, "view_http_port": page.port if page else 0,
                "page_requests": page.requests if page else 0,
                "queued_blocks": len(self.queue), "dropped_blocks": self.queue.dropped, "sent_messages": self.sent,
                "subscriptions": self.listener.active,
                "image_placed_samples": self.image.placed, "image_unplaced_samples": self.image.unplaced,
                "gap_samples": " ".join(f"{k} {v}" for k, v in self.core.gap_samples.items())
                + f" height {self.image.gap_samples}",
                "publishers": " ".join(f"{k} {r.get_publisher_count()}" for k, r in self.readers.items()),
                "image": self.image_reason or "imaging",
                **({"parameter_changes": self.parameter_changes} if self.bridge is not None else {})}

    # ------------------------------------------------------------------ ROS side: copy and queue only
    def _put(self, item) -> None:
        if item[0] in ("block", "height"):     # a stream: every block counts, in order
            self.queue.put(item)
        else:                     # a state: its latest value, never pushed out by a flood of blocks
            self.queue.put_latest(item[0], item)

    # The waveforms come serialized (raw subscriptions): reading five fields here is cheaper than
    # rclpy's message objects, and the view is the one node that takes three full-rate streams.
    def _parsed(self, raw: bytes, topic: str):
        try:
            return parse_waveform_cdr(raw)
        except ValueError as exc:
            self.diag.event("bad_message", f"{topic}: {exc}", WARN)
            return None

    def _on_block(self, stream: str, raw: bytes) -> None:
        parsed = self._parsed(raw, stream)
        if parsed is not None:
            first, rate, quantity, unit, samples = parsed
            self._put(("block", stream, first, samples, rate, quantity, unit))

    def _on_height(self, raw: bytes) -> None:
        parsed = self._parsed(raw, self.params["image_topic"])
        if parsed is not None:
            first, rate, _, _, samples = parsed
            self._put(("height", first, samples, rate))

    def _on_trajectory(self, msg: TrajectoryInfo) -> None:
        self._put(("trajectory", {f: getattr(msg, f) for f in ("kind", "sample_rate", "frequency_hz",
                                                               "period_samples", "amplitude_um", "offset_um")}))

    def _on_limits(self, msg: DriveLimits) -> None:
        self.drive_limits = {f: getattr(msg, f) for f in DRIVE_LIMITS_SCHEMA["properties"]}
        self._put(("limits", dict(self.drive_limits)))

    def _on_tracking(self, msg: TrackingReport) -> None:
        # JSON has no NaN (a browser's JSON.parse refuses it): a value that is not finite goes as null.
        self._put(("tracking", {f: finite_or_none(getattr(msg, f)) for f in TRACKING_FIELDS}))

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
        self._put(("image",))
        while not self.image_warnings.empty():
            self.diag.event("image_geometry", self.image_warnings.get(), WARN)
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
        # At most SEND_RATE_HZ wake-ups a second, each taking all that is queued, a stream's blocks
        # joined: a few messages per series and wake-up instead of one per block (the CPU per message,
        # not per sample, is the view's cost).
        next_wake = time.monotonic()
        while not self.stopping.is_set():
            self.stopping.wait(max(0.0, next_wake - time.monotonic()))
            next_wake = time.monotonic() + 1.0 / SEND_RATE_HZ
            for item in merge_contiguous(self.queue.get_all(timeout_s=0.2)):
                try:
                    self._send(item)
                except Exception as exc:  # noqa: BLE001 - the view must not die on one bad message
                    self.get_logger().error(f"live view: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0)

    def _log(self, name: str, message: dict, log_time_ns: int | None = None) -> None:
        self.channels[name].log(encode_json(message),
                                log_time=log_time_ns if log_time_ns is not None else time.time_ns())
        self.sent += 1

    def _send(self, item) -> None:
        kind = item[0]
        if kind == "block":
            _, stream, first, samples, fs, quantity, unit = item
            # The messages' log time is the block's own time on the sample clock (first_sample / fs).
            stamp = int(round(first / fs * 1e9))
            for name, message in self.core.add(stream, first, samples, fs, quantity, unit):
                self._log(name, message, stamp)
            if stream == "desired" and self.image.pending:
                self.image.place_ready(self.core.desired.take, self.core.desired.end)
        elif kind == "height":
            _, first, samples, fs = item
            self.image.add_height(first, samples, fs, self.core.desired.take, self.core.desired.end or first)
        elif kind == "trajectory":
            t = item[1]
            try:
                geometry = raster_geometry(t["kind"], t["sample_rate"], t["frequency_hz"], t["period_samples"],
                                           t["amplitude_um"], t["offset_um"], self.params["image_lines"],
                                           self.params["image_pixels_per_line"])
                self.image_reason = ""
            except ValueError as exc:
                geometry, self.image_reason = None, str(exc)
                if t["kind"] == "raster_fast":      # a raster the view's image parameters do not fit: say so
                    self.image_warnings.put(f"no raster image: {exc}")
            self.image.set_geometry(geometry)
            self.image.place_ready(self.core.desired.take, self.core.desired.end or 0)
        elif kind == "image":
            if self.image.geometry is not None and self.image.changed:
                for direction in DIRECTIONS:
                    message = self.image.message(direction)
                    stamp = message["timestamp"]["sec"] * 1_000_000_000 + message["timestamp"]["nsec"]
                    self._log(f"image_{direction}", message, stamp)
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

    def prepare_stop(self, drain_s: float = 3.0) -> None:
        """On SIGINT: send what is queued first (bounded), so a client sees the run's end.

        In a batch run every process runs flat out and the view, which nothing waits for, may be
        behind when the graph stops; the CPU is free then.
        """
        deadline = time.monotonic() + drain_s
        while len(self.queue) and time.monotonic() < deadline:
            time.sleep(0.02)
        self._put(("image",))      # the image as it ends
        while self.queue.pending() and time.monotonic() < deadline:
            time.sleep(0.02)

    def destroy_node(self) -> None:
        self.stopping.set()
        self.worker.join(timeout=2.0)
        self.server.stop()
        if self.page is not None:
            self.page.stop()
        logging.getLogger("foxglove").removeHandler(self.outbox_full)
        super().destroy_node()


def _executor():
    """The events executor of rclpy where there is one, else the default one.

    Jazzy's events executor takes a message for half the CPU (measured: 7.5 % against 16 % of a
    core for three streams at 63 kS/s).
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor as EventsExecutor
    return EventsExecutor()


def main(args=None) -> int:
    return run_node(LiveView, "live_view", args, executor_factory=_executor)


if __name__ == "__main__":
    raise SystemExit(main())
