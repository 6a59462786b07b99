"""The live view over the Foxglove WebSocket protocol, seen by a client of our own.

The graph runs with ``live_view`` (real executables, as ``ros2 run`` finds them); a WebSocket
client (the ``websockets`` package) speaks the protocol itself: it reads the server's info and
advertisements, subscribes to every channel and decodes each message against the JSON schema its
channel advertises. The measured series must be what the same decimation makes of the
measured_position blocks a probe of ours receives. A client that never reads must cost the graph
nothing: no block lost, no underrun, the view's memory bounded, its losses counted on /diagnostics.

Parameters: read-only by default (no capability; a client's setParameters changes nothing, as the
node's own get_parameters shows); with ``view_allow_control: true`` the client gets and sets the
dynamic parameters of the namespace's nodes (``/piezo/<node>.<parameter>``), each change checked
by the node itself, and every refusal is answered with the value kept and reported.

The SDK (foxglove-sdk 0.30) speaks the protocol under the subprotocol name ``foxglove.sdk.v1``
(the same protocol as ``foxglove.websocket.v1``, renamed; it refuses a client that offers only the
old name): our client offers both, as current Foxglove and Lichtblick clients do.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import graph
from piezo_bringup.live_view import MinMaxDecimator
from piezo_bringup.view_parameters import ViewParameters
from piezo_model.parameters import NODE_PARAMETERS
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python
from websockets.sync.client import connect

from piezo_msgs.msg import Waveform

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
CHANNELS = {"desired", "measured", "error", "drive", "current", "hysteresis", "drive_limits", "tracking",
            "diagnostics", "image_trace", "image_retrace"}
#: Sent only while a raster scans (test_live_view_image.py): silent in a graph of one axis.
IMAGE_CHANNELS = {"image_trace", "image_retrace"}
BLOCK = 1024
FS = 63000.0
JSON_TYPES = {"string": str, "integer": int, "number": (int, float), "array": list, "object": dict, "boolean": bool,
              "null": type(None)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def check_against_schema(value, schema: dict, where: str) -> None:
    """The value has the schema's type, required properties and item types (the subset our schemas use)."""
    types = schema.get("type")
    if types is not None:
        types = types if isinstance(types, list) else [types]
        ok = any(isinstance(value, JSON_TYPES[t]) and not (t in ("integer", "number") and isinstance(value, bool))
                 for t in types)
        assert ok, f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        for name in schema.get("required", []):
            assert name in value, f"{where}: required {name!r} missing"
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                check_against_schema(value[name], sub, f"{where}.{name}")
    if isinstance(value, list) and "items" in schema:
        for k, item in enumerate(value):
            check_against_schema(item, schema["items"], f"{where}[{k}]")


class ViewClient:
    """A Foxglove WebSocket client in a thread: subscribes to every advertised channel, keeps what comes."""

    def __init__(self, port: int, read: bool = True, sock=None, decode: bool = True):
        self.decode = decode
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, sock=sock, max_size=None,
                          **({} if read else {"max_queue": 1})).__enter__()
        self.server_info = json.loads(self.ws.recv(timeout=10))
        self.channels: dict[int, dict] = {}
        self.messages: dict[str, list] = {}      # channel name (after view/) -> [(log_time_ns, payload)]
        self.errors: list[str] = []
        self.bytes = 0   # message data received: what an outbox that kept everything would hold for a stalled peer
        self.statuses: list[dict] = []     # the server's status messages (its answers to what it refuses)
        self.parameter_values: dict[str, list] = {}    # request id -> the parameters of its parameterValues reply
        self.parameter_updates: list[list] = []        # parameterValues without an id: updates subscribed to
        self._requests = 0
        deadline = time.monotonic() + 10
        while len(self.channels) < len(CHANNELS) and time.monotonic() < deadline:
            frame = self.ws.recv(timeout=10)
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        self.channels[ch["id"]] = ch
        self.by_sub = {}
        subs = []
        for k, (cid, ch) in enumerate(sorted(self.channels.items())):
            self.by_sub[k + 1] = ch
            subs.append({"id": k + 1, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        self.thread = None
        if read:
            self.thread = threading.Thread(target=self._read, daemon=True)
            self.thread.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] in ("status", "serviceCallFailure"):
                        self.statuses.append(op)
                    elif op["op"] == "parameterValues" and "id" in op:
                        self.parameter_values[op["id"]] = op["parameters"]
                    elif op["op"] == "parameterValues":
                        self.parameter_updates.append(op["parameters"])
                elif frame[0] == 0x01:      # Message Data
                    self.bytes += len(frame)
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    ch = self.by_sub[sub]
                    if not self.decode:      # count only: a reader that keeps up without competing for the GIL
                        self.messages.setdefault(ch["topic"].rsplit("/", 1)[-1], []).append((log_time, None))
                        continue
                    payload = json.loads(frame[13:])
                    try:
                        check_against_schema(payload, json.loads(ch["schema"]), ch["topic"])
                    except AssertionError as exc:
                        self.errors.append(str(exc))
                    self.messages.setdefault(ch["topic"].rsplit("/", 1)[-1], []).append((log_time, payload))
        except Exception as exc:  # noqa: BLE001 - the connection closing at the end of the test
            if "close" not in type(exc).__name__.lower() and "Closed" not in str(type(exc)):
                self.errors.append(f"{type(exc).__name__}: {exc}")

    def count(self, name: str) -> int:
        return len(self.messages.get(name, []))

    def send_parameters_op(self, op: str, **fields) -> str:
        """Send getParameters / setParameters (JSON text) with a fresh request id; return the id."""
        self._requests += 1
        request_id = f"req-{self._requests}"
        self.ws.send(json.dumps({"op": op, **fields, "id": request_id}))
        return request_id

    def close(self) -> None:
        self.ws.close()
        if self.thread is not None:
            self.thread.join(5)


def view_graph(test_node, port: int, view_parameters: dict | None = None, **kw):
    # No page unless a test asks for one (its default port, 8080, may be taken on this machine).
    overrides = {"live_view": {"view_port": port, "view_http_port": 0, **(view_parameters or {})}}
    return graph(test_node, overrides=overrides, with_view=True, **kw)


def test_a_protocol_client_gets_every_channel_decoded_against_its_schema_and_the_measured_series_exactly(
        test_node, tmp_path):
    port = free_port()
    measured = test_node.collect(Waveform, "measured_position")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", 1000)
    with view_graph(test_node, port, log_dir=tmp_path) as procs:
        assert test_node.spin_until(lambda: _view_serving(diags, port), 60, procs), "live_view never said it serves"
        client = ViewClient(port)
        try:
            info = client.server_info
            assert info["op"] == "serverInfo" and client.ws.subprotocol == "foxglove.sdk.v1"
            # Read-only (view_allow_control false): no capability at all, so none to publish, call services or
            # get and set parameters.
            assert info["capabilities"] == []
            names = {ch["topic"] for ch in client.channels.values()}
            assert names == {f"/piezo/view/{c}" for c in CHANNELS}
            assert all(ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
                       for ch in client.channels.values())
            # Trying anyway: publish on a graph topic, call a service, set a parameter: each refused.
            client.ws.send(json.dumps({"op": "advertise", "channels": [
                {"id": 7, "topic": "/piezo/amplifier_input", "encoding": "json", "schemaName": "Waveform"}]}))
            client.ws.send(b"\x01" + struct.pack("<I", 7) + b'{"samples": [300.0]}')
            client.ws.send(b"\x02" + struct.pack("<III", 1, 1, 4) + b"json" + b"{}")
            client.ws.send(json.dumps({"op": "setParameters", "parameters": [{"name": AMPLITUDE, "value": 1.0}],
                                       "id": "set-1"}))
            assert test_node.spin_until(lambda: len(client.statuses) >= 4, 30, procs), client.statuses
            errors = [st["message"] for st in client.statuses if st["op"] == "status" and st["level"] == 2]
            failed_calls = [st for st in client.statuses if st["op"] == "serviceCallFailure"]
            assert any("does not support clientPublish" in t for t in errors), client.statuses
            assert any("Unknown channel ID: 7" in t for t in errors), client.statuses
            assert any("does not support parameters" in t for t in errors), client.statuses
            assert [(st["serviceId"], st["callId"]) for st in failed_calls] == [(1, 1)], client.statuses
            # The generator's amplitude is dynamic (a control view would change it): it is as it was.
            assert node_parameter(test_node, "/piezo/trajectory_generator", "amplitude_um") == 2.0
            assert client.parameter_values == {}
            # The diagnostics summary gathers every node's latest status: wait until tube_sim's is in it
            # (its first status may come after the view's first summaries).
            assert test_node.spin_until(lambda: all(client.count(c) >= 2 for c in CHANNELS - IMAGE_CHANNELS)
                                        and client.count("measured") >= 60 and _names_tube_sim(client), 120, procs), \
                {c: client.count(c) for c in CHANNELS}
        finally:
            client.close()
    assert client.errors == []
    # The measured series against the probe's blocks, decimated the same way (bins on the sample grid).
    blocks = {m.first_sample: np.array(m.samples) for m in measured}
    fs = measured[0].sample_rate
    compared = 0
    series = [m for _, m in client.messages["measured"]]
    for prev, msg in zip(series, series[1:]):
        # Only where the view's own stream ran on from the block before (its bins then are whole).
        if prev["first_sample"] + prev["block_samples"] != msg["first_sample"] or not msg["sample_index"]:
            continue
        idx = np.array(msg["sample_index"], dtype=np.int64)
        value = np.array(msg["value"], dtype=float)
        b = msg["bin_samples"]
        assert msg["t_s"] == [n / fs for n in msg["sample_index"]] and msg["sample_rate_hz"] == fs
        lo, hi = int(idx[0]) - int(idx[0]) % b, int(idx[-1]) - int(idx[-1]) % b + b
        starts = range(lo - lo % BLOCK, hi, BLOCK)
        if not all(s in blocks for s in starts):
            continue
        dec = MinMaxDecimator(fs, 2000.0)
        x = np.concatenate([blocks[s] for s in starts])
        ei, ev = dec.add(starts[0], x, fs)
        sel = (ei >= lo) & (ei < hi)
        np.testing.assert_array_equal(idx, ei[sel])
        np.testing.assert_allclose(value, ev[sel], rtol=0, atol=1e-9)
        compared += len(idx)
    assert compared >= 60 * 30, compared     # points of at least 60 blocks were checked
    # 2000 points per second of signal at most, on each series
    for name in ("desired", "measured", "drive"):
        idx = np.concatenate([np.array(m["sample_index"]) for _, m in client.messages[name]])
        seconds = (idx[-1] - idx[0] + 1) / fs
        assert len(idx) <= 2000 * seconds + 2, (name, len(idx), seconds)
    limits = client.messages["drive_limits"][-1][1]
    assert limits["drive_quantity"] == "voltage" and limits["load_capacitance_f"] > 0
    assert _names_tube_sim(client)


def _names_tube_sim(client) -> bool:
    """The client's latest diagnostics summary has a status of tube_sim."""
    summaries = client.messages["diagnostics"]
    return bool(summaries) and any(s["name"].endswith("tube_sim") for s in summaries[-1][1]["statuses"])


def _view_serving(diags, port: int) -> bool:
    """live_view's status on /diagnostics names the port it serves (it listens before its first status)."""
    return _count(diags, "/piezo/live_view", "view_port") == port


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0])


def _count(diags, node: str, key: str) -> int:
    values = [int(kv.value) for arr in diags for st in arr.status if st.name.startswith(node)
              for kv in st.values if kv.key == key]
    return max(values or [0])


STALL_S = float(os.environ.get("PIEZO_VIEW_STALL_S", "60"))


class _RunningCount:
    """:func:`_count` kept up to date as the list grows: each array is read once (the stall is long)."""

    def __init__(self, diags, node: str, key: str):
        self.diags, self.node, self.key, self.seen, self.value = diags, node, key, 0, 0

    def __call__(self) -> int:
        new, self.seen = self.diags[self.seen:], len(self.diags)
        self.value = max([self.value] + [_count([a], self.node, self.key) for a in new])
        return self.value


def test_a_client_that_never_reads_costs_the_graph_nothing_and_the_view_counts_its_losses(
        test_node, tmp_path):
    port = free_port()
    measured = test_node.collect(Waveform, "measured_position")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", 1000)
    # Batch: the graph as fast as it goes, so a lost block is a hole in the stream, never a late one (a
    # real-time graph on a loaded machine underruns with or without the view). The chain's flow control
    # keeps generator, feedforward, amplifier and tube_sim lossless; a reader outside it that is slower
    # than the chain (this test's, the monitor, on a loaded machine) falls behind by more than the
    # writers' history in a batch this long, so the monitor is left out and the graph's losses are
    # counted where they would happen, at each node's intake.
    # A short queue (128 blocks, about 1 MB): what the view holds is full within the first seconds.
    with view_graph(test_node, port, {"queue_blocks": 128}, log_dir=tmp_path, with_monitor=False) as procs:
        assert test_node.spin_until(lambda: _view_serving(diags, port), 60, procs), "live_view never said it serves"
        # A small receive buffer, and websockets stops reading after one queued message: the server's
        # writes to this client stall within a second or two.
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", port))
        stalled = ViewClient(port, read=False, sock=sock)
        healthy = ViewClient(port, decode=False)
        pid = procs.procs["live_view"].pid
        assert test_node.spin_until(lambda: len(measured) >= 20, 120, procs)
        outbox_full_now = _RunningCount(diags, "/piezo/live_view", "client_outbox_full")
        rss, sent, full, start = [], [], [], time.monotonic()
        while time.monotonic() - start < STALL_S:
            test_node.spin_for(0.5)
            rss.append(_rss_kb(pid))
            sent.append(healthy.bytes)
            full.append(outbox_full_now())
        n_healthy = healthy.count("measured")
        assert test_node.spin_until(lambda: healthy.count("measured") > n_healthy + 20, 30, procs)
        outbox_full = _count(diags, "/piezo/live_view", "client_outbox_full")
        healthy.close()
        stalled.ws.close_socket()
    print(f"stalled {STALL_S:g} s: {len(measured)} measured blocks, RSS of live_view {rss[0]}..{max(rss)} kB "
          f"(first {rss[0]}, last {rss[-1]}), client_outbox_full {outbox_full}, view dropped_blocks "
          f"{_count(diags, '/piezo/live_view', 'dropped_blocks')}; RSS every 0.5 s {rss}")
    half = len(full) // 2
    grown = (max(rss[half:]) - rss[half]) * 1024
    print(f"second half: RSS +{grown / 1e6:.1f} MB, {(sent[-1] - sent[half]) / 1e6:.1f} MB sent to the healthy "
          f"client; outbox-full reports {full[half]} -> {full[-1]}")
    # The graph: every block went through (each node's intake saw its whole input stream: no gap, nothing
    # lost in DDS), and no underrun or late drop.
    assert _count(diags, "/piezo/tube_sim", "blocks_published") > 1000
    for node in ("/piezo/tube_sim", "/piezo/amplifier", "/piezo/feedforward"):
        for key in ("underrun", "late_dropped", "messages_lost", "gap"):
            assert _count(diags, node, key) == 0, (node, key)
    # The view: its count of the stalled client's drops grows through the stall (the server keeps
    # dropping that client's oldest), and it kept serving the healthy client meanwhile.
    assert 1 <= full[half] < full[-1], full
    assert sent[-1] > sent[half] > sent[0], "the healthy client was not served during the stall"
    # Memory bounded: over the second half of the stall the view's RSS grows by far less than what it
    # sent the healthy client (an outbox that kept the stalled client's messages would grow by as much:
    # both clients take every channel). In the first half the view's buffers still fill; over 180 s
    # (PIEZO_VIEW_STALL_S=180) its RSS levels off after about 40 s (here: +28 MB, then flat).
    assert grown < 0.5 * (sent[-1] - sent[half]), (grown, sent[-1] - sent[half], rss)
    assert healthy.errors == []


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    # websockets honours a proxy from the environment; the view is on loopback.
    for key in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(key, raising=False)


AMPLITUDE = "/piezo/trajectory_generator.amplitude_um"
VOLTAGE_LIMIT = "/piezo/amplifier.output_voltage_limit_v"


def node_parameter(test_node, fqn: str, name: str):
    """A node's parameter as its own get_parameters service gives it (the test node's rclpy client)."""
    res = test_node.lifecycle()._call(GetParameters, f"{fqn}/get_parameters", GetParameters.Request(names=[name]),
                                      30.0)
    return parameter_value_to_python(res.values[0])


def _reply(test_node, client, request_id: str, procs) -> dict:
    """The parameterValues answer to a request, as {name: value}."""
    assert test_node.spin_until(lambda: request_id in client.parameter_values, 30, procs), \
        (request_id, client.statuses)
    return {p["name"]: p["value"] for p in client.parameter_values[request_id]}


def _view_statuses(diags) -> list[dict]:
    """live_view's statuses on /diagnostics, as {key: value} (message included), in order."""
    return [{"message": st.message, **{kv.key: kv.value for kv in st.values}} for arr in diags for st in arr.status
            if st.name.startswith("/piezo/live_view")]


def _peak_about_offset(blocks, offset_um: float) -> float:
    return float(max(np.max(np.abs(np.asarray(m.samples) - offset_um)) for m in blocks))


def test_with_control_a_client_changes_a_dynamic_parameter_and_every_other_change_is_refused_with_the_reason(
        test_node, tmp_path):
    port = free_port()
    desired = test_node.collect(Waveform, "desired_position")
    diags = test_node.collect(DiagnosticArray, "/diagnostics", 1000)
    # A batch graph keeps this machine's cores busy: the nodes' answers get all the time they need (this test
    # is about values; the 5 s default bounds the wait of a client).
    with view_graph(test_node, port, {"view_allow_control": True, "view_control_timeout_s": 30.0},
                    log_dir=tmp_path) as procs:
        assert test_node.spin_until(lambda: _view_serving(diags, port), 60, procs), "live_view never said it serves"
        client = ViewClient(port, decode=False)
        try:
            # The parameters, and nothing else: no publishing, services, connection graph or assets.
            # (The SDK advertises parametersSubscribe with parameters: updates of the same values.)
            assert sorted(client.server_info["capabilities"]) == ["parameters", "parametersSubscribe"]
            old = node_parameter(test_node, "/piezo/trajectory_generator", "amplitude_um")
            offset = node_parameter(test_node, "/piezo/trajectory_generator", "offset_um")
            assert old == 2.0
            # Read until the view's first request went through (a request right after discovery can be lost).
            got: dict = {}

            def read_amplitude() -> bool:
                got.update(_reply(test_node, client, client.send_parameters_op(
                    "getParameters", parameterNames=[AMPLITUDE, VOLTAGE_LIMIT]), procs))
                return AMPLITUDE in got
            assert test_node.spin_until(read_amplitude, 60, procs), client.statuses
            # The value the node holds; the amplifier's limit is not reachable, so it is absent.
            assert got == {AMPLITUDE: old}
            # All names: exactly the dynamic parameters of the generator, the feedforward and the monitor
            # (read until each node's service is ready on the view's side: one CI run under load had only
            # the generator's and the monitor's at the first full read).
            reachable = set(ViewParameters("/piezo", NODE_PARAMETERS).reachable)
            everything: dict = {}

            def read_all() -> bool:
                everything.clear()
                everything.update(_reply(test_node, client, client.send_parameters_op(
                    "getParameters", parameterNames=[]), procs))
                return set(everything) >= reachable
            assert test_node.spin_until(read_all, 60, procs), sorted(reachable - set(everything))
            assert set(everything) == reachable
            assert everything["/piezo/feedforward.mode"] == "dc_gain"
            assert everything["/piezo/tracking_monitor.range_um"] == 4.0

            # A valid change: the reply, the node and its stream all show it (and a subscriber of its updates).
            client.ws.send(json.dumps({"op": "subscribeParameterUpdates", "parameterNames": [AMPLITUDE]}))
            assert test_node.spin_until(lambda: len(desired) >= 30, 60, procs)
            reply = _reply(test_node, client, client.send_parameters_op(
                "setParameters", parameters=[{"name": AMPLITUDE, "value": 1}]), procs)   # an integer for a double
            assert reply == {AMPLITUDE: 1.0}
            assert node_parameter(test_node, "/piezo/trajectory_generator", "amplitude_um") == 1.0
            assert test_node.spin_until(lambda: [{"name": AMPLITUDE, "type": "float64", "value": 1.0}]
                                        in client.parameter_updates, 30, procs), client.parameter_updates
            # The generator runs up to max_blocks_ahead (512) blocks ahead of the measured stream: the change is
            # in its blocks after those. Before it, the 2 um triangle; 700 blocks on, the 1 um one.
            after = len(desired)
            assert test_node.spin_until(lambda: len(desired) >= after + 700, 120, procs)
            blocks = sorted(desired, key=lambda m: m.first_sample)
            assert _peak_about_offset(blocks[7:28], offset) == pytest.approx(2.0, rel=0.02)
            assert _peak_about_offset(blocks[-100:], offset) == pytest.approx(1.0, rel=0.02)

            # Out of range (finite but absurd): the node refuses; the reply shows the value it keeps.
            reply = _reply(test_node, client, client.send_parameters_op(
                "setParameters", parameters=[{"name": AMPLITUDE, "value": 5000.0}]), procs)
            assert reply == {AMPLITUDE: 1.0}
            assert node_parameter(test_node, "/piezo/trajectory_generator", "amplitude_um") == 1.0
            assert test_node.spin_until(lambda: any(
                "amplitude_um = 5000.0" in st.get("last_parameter_refused", "") for st in _view_statuses(diags)), 30,
                procs), _view_statuses(diags)[-1:]
            refusal = next(st for st in _view_statuses(diags)
                           if "amplitude_um = 5000.0" in st.get("last_parameter_refused", ""))
            assert "1000" in refusal["last_parameter_refused"], refusal    # the node's reason names its range
            assert int(refusal["parameter_refused"]) == 1 and int(refusal["parameter_changes"]) == 1, refusal

            # Not dynamic (the amplifier reads its limit at start-up), and a string for a double: refused
            # by the view without a call; nothing changes.
            reply = _reply(test_node, client, client.send_parameters_op("setParameters", parameters=[
                {"name": VOLTAGE_LIMIT, "value": 1000.0}, {"name": AMPLITUDE, "value": "3"}]), procs)
            assert reply == {AMPLITUDE: 1.0}
            assert node_parameter(test_node, "/piezo/amplifier", "output_voltage_limit_v") == 300.0
            assert node_parameter(test_node, "/piezo/trajectory_generator", "amplitude_um") == 1.0
            assert test_node.spin_until(lambda: int(_view_statuses(diags)[-1].get("parameter_refused", 0)) == 3, 30,
                                        procs), _view_statuses(diags)[-1:]
            last = _view_statuses(diags)[-1]["last_parameter_refused"]
            assert "output_voltage_limit_v' is not dynamic" in last and "amplitude_um must be a number" in last, last
            assert int(_view_statuses(diags)[-1]["parameter_changes"]) == 1
            # The clients are told too (a warning status with the reason).
            assert test_node.spin_until(lambda: sum("parameter change refused" in st.get("message", "")
                                                    for st in client.statuses) == 2, 30, procs), client.statuses
        finally:
            client.close()
    assert client.errors == []
    # Every callback of the SDK's was there (a missing one is logged as "Callback failed").
    assert "Callback failed" not in (tmp_path / "live_view.log").read_text()
