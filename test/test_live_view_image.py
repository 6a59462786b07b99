"""The live view's raster image, seen by a protocol client: the offline open-loop image, pixel for pixel.

``live_view`` runs alone (its executable, as ``ros2 run`` finds it) in the fast axis' namespace; this
test plays the graph: it publishes the latched ``trajectory`` of a raster's fast axis, the
``desired_position`` blocks of that axis and the height blocks on ``image_topic``, as the generator
and probe_sim do. The client decodes ``view/image_trace`` and ``view/image_retrace`` (Foxglove's
``foxglove.RawImage``, JSON) against their schema, and the heights they give back must be what
``open_loop_image`` makes of the same samples offline. A raster the view's image parameters do not
fit is reported on /diagnostics with the reason, and no image is sent for it.
"""

from __future__ import annotations

import base64

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import start_executable, stop_process, waveform
from piezo_experiments.raster.images import open_loop_image
from piezo_feedforward.raster import RasterAxis, RasterScan
from piezo_waveform.ros_glue import latched_qos, waveform_qos
from test_live_view import ViewClient, free_port

from piezo_msgs.msg import TrajectoryInfo, Waveform

NS = "/piezo_img_x"
HEIGHT_TOPIC = "/piezo_img_z/topography"
FS = 63000.0
BLOCK = 1024


def trajectory_info(scan: RasterScan) -> TrajectoryInfo:
    """The fast axis' description, as the generator fills it."""
    axis = RasterAxis(scan, "raster_fast")
    return TrajectoryInfo(kind="raster_fast", sample_rate=FS, period_samples=axis.period_samples,
                          frequency_hz=axis.cycles_per_period * FS / axis.period_samples,
                          amplitude_um=axis.amplitude_um, offset_um=axis.offset_um)


def _publishers(diags, port: int) -> dict:
    """The ``publishers`` of the last status of the view on ``port``: each stream's writers, as its readers see."""
    values = [v.get("publishers", "") for a in diags for st in a.status if st.name.endswith("live_view")
              for v in [{kv.key: kv.value for kv in st.values}] if v.get("view_port") == str(port)]
    words = values[-1].split() if values else []
    return {k: int(v) for k, v in zip(words[::2], words[1::2])}


def _statuses(diags, key: str) -> list[str]:
    return [st.message for a in diags for st in a.status if st.name.endswith("live_view") and key in st.message]


def test_the_image_channels_carry_the_offline_open_loop_image_and_a_misfit_raster_is_reported(test_node, tmp_path):
    scan = RasterScan(lines=8, pixels_per_line=16, line_rate_hz=FS / 400, scan_size_um=(4.0, 3.0),
                      offset_um=(0.5, -1.0), flyback_lines=2, sample_rate_hz=FS)
    rng = np.random.default_rng(7)
    n = 5 * BLOCK        # the frame (4000 samples) and 1120 samples of the next one
    height = 0.1 + rng.normal(0.0, 0.02, n)
    x = scan.fast.samples(0, n)
    port = free_port()
    diags = test_node.collect(DiagnosticArray, "/diagnostics", 1000)
    info = test_node.node.create_publisher(TrajectoryInfo, f"{NS}/trajectory", latched_qos())
    desired = test_node.node.create_publisher(Waveform, f"{NS}/desired_position", waveform_qos())
    heights = test_node.node.create_publisher(Waveform, HEIGHT_TOPIC, waveform_qos())
    proc = start_executable("piezo_bringup", "live_view", "-p", f"view_port:={port}", "-p", "view_http_port:=0",
                            "-p", f"image_topic:={HEIGHT_TOPIC}", "-p", "image_lines:=10",
                            "-p", "image_pixels_per_line:=16", namespace=NS, log_path=tmp_path / "view.log")
    client = None
    try:
        # image_lines 10 and a frame of 10 lines: no flyback left, refused with the reason.
        info.publish(trajectory_info(scan))
        assert test_node.spin_until(lambda: _statuses(diags, "no raster image") or proc.poll() is not None, 60)
        assert proc.poll() is None, (tmp_path / "view.log").read_text()
        assert "image_lines 10 + at least one flyback line" in _statuses(diags, "no raster image")[-1]
        stop_process(proc)
        port = free_port()      # a port of its own: a client must not reach the first view, were it still closing
        proc = start_executable("piezo_bringup", "live_view", "-p", f"view_port:={port}", "-p", "view_http_port:=0",
                                "-p", f"image_topic:={HEIGHT_TOPIC}", "-p", "image_lines:=8",
                                "-p", "image_pixels_per_line:=16", namespace=NS, log_path=tmp_path / "view.log")
        readers = (info, desired, heights)
        assert test_node.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in readers)
                                    or proc.poll() is not None, 60), (tmp_path / "view.log").read_text()
        # And the view's readers have matched these writers from their side: a writer counts a reader
        # before that reader knows the writer, and what it sends meanwhile may never arrive (one run lost
        # desired block 0 of the burst: height block 0 had no x, 1024 samples unplaced).
        assert test_node.spin_until(lambda: _publishers(diags, port) == {"desired": 1, "drive": 0, "measured": 0,
                                                                         "height": 1}
                                    or proc.poll() is not None, 60), _publishers(diags, port)
        client = _connect(port, test_node)
        # All at once, as a batch run's burst: the view must take every height block (none replaced).
        for k in range(0, n, BLOCK):
            desired.publish(waveform(k, x[k:k + BLOCK], FS))
        for k in range(0, n, BLOCK):
            heights.publish(waveform(k, height[k:k + BLOCK], FS, "height", "um"))

        def latest(direction):
            got = client.messages.get(f"image_{direction}", [])
            return got[-1][1] if got else None

        assert test_node.spin_until(lambda: all(latest(d) and latest(d)["last_sample"] == n - 1
                                                for d in ("trace", "retrace")) or proc.poll() is not None, 60), \
            {d: latest(d) and latest(d)["last_sample"] for d in ("trace", "retrace")}
    finally:
        if client is not None:
            client.close()
        stop_process(proc)
    assert client.errors == []
    ch = {c["topic"]: c for c in client.channels.values()}[f"{NS}/view/image_trace"]
    assert ch["schemaName"] == "foxglove.RawImage" and ch["encoding"] == "json"
    frame = scan.index(0, scan.frame_samples)
    nxt = scan.index(scan.frame_samples, n - scan.frame_samples)       # the next frame's line 0 (and part of 1)
    for direction in ("trace", "retrace"):
        m = latest(direction)
        assert (m["width"], m["height"], m["encoding"], m["frame_id"]) == (16, 8, "32FC1", "raster")
        values = np.frombuffer(base64.b64decode(m["data"]), dtype="<f4").reshape(8, 16)[::-1].astype(float)
        span = m["height_max_um"] - m["height_min_um"]
        live = m["height_min_um"] + values * span
        offline = open_loop_image(scan, frame, height[:scan.frame_samples], direction).height_um
        newer = open_loop_image(scan, nxt, height[scan.frame_samples:], direction).height_um
        renewed = np.isfinite(newer).any(axis=1)          # lines the next frame has begun: its samples only
        offline[renewed] = newer[renewed]
        assert renewed[:3].all() and not renewed[3:].any()
        # The next frame's line 2 has its trace and 120 of its 200 retrace samples: some pixels wait.
        filled = np.isfinite(offline)
        assert m["pixels_filled"] == np.count_nonzero(filled) >= 128 - 16
        np.testing.assert_allclose(live[filled], offline[filled], rtol=0, atol=2e-7 * span)
        assert np.isnan(values[~filled]).all() and np.isfinite(values[filled]).all()
        assert m["unplaced_samples"] == 0 and m["placed_samples"] == n - 2 * 400


def _connect(port: int, test_node) -> ViewClient:
    """A client, once the server takes connections (the process may still be starting)."""
    last = None
    for _ in range(300):
        try:
            return ViewClient(port)
        except OSError as exc:      # refused: not listening yet
            last = exc
            test_node.spin_for(0.1)
    raise AssertionError(f"the view never took a connection on port {port}: {last}")
