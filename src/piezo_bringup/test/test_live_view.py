"""The live view's core: min/max decimation on the sample grid, alignment by first_sample, the bounded queue."""

from __future__ import annotations

import numpy as np
import pytest
from piezo_bringup.live_view import (
    DropOldestQueue,
    LiveViewCore,
    MinMaxDecimator,
    bin_samples_for,
    decimate_min_max,
    is_loopback,
)

from piezo_bringup import live_view

FS = 63000.0
BLOCK = 1024


def stream(seconds: float, seed: int = 3) -> np.ndarray:
    """A noisy 50 Hz triangle with sparse one-sample spikes (peaks a plain subsampler would miss)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    t = np.arange(n) / FS
    x = 2.0 * (2.0 * np.abs(2.0 * ((50.0 * t) % 1.0) - 1.0) - 1.0) + 0.01 * rng.standard_normal(n)
    spikes = rng.choice(n, size=n // 5000, replace=False)
    x[spikes] += rng.choice([-5.0, 5.0], size=len(spikes))
    return x


def blocks_of(x: np.ndarray, first: int, size: int = BLOCK):
    for k in range(0, len(x), size):
        yield first + k, x[k:k + size]


def run(dec: MinMaxDecimator, x: np.ndarray, first: int, size: int = BLOCK):
    parts = [dec.add(f, b, FS) for f, b in blocks_of(x, first, size)] + [dec.flush()]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def test_63_kS_per_s_in_1024_sample_blocks_gives_at_most_2000_points_per_second():
    assert bin_samples_for(FS, 2000.0) == 63
    x = stream(3.0)
    first = 5 * BLOCK   # a stream that started earlier: blocks are on the 1024 grid, bins on the 63 grid
    idx, _ = run(MinMaxDecimator(FS, 2000.0), x, first)
    # In every whole second of signal (and every 0.1 s slice) no more than 2000 points per second.
    for width_s in (1.0, 0.1):
        w = int(width_s * FS)
        starts = np.arange(first, first + len(x) - w, w // 3)
        counts = [np.count_nonzero((idx >= s) & (idx < s + w)) for s in starts]
        assert max(counts) <= 2000 * width_s + 2, (width_s, max(counts))   # +2: a bin cut by the window edge
    # and about that many: two per bin (a constant bin would give one)
    assert len(idx) / (len(x) / FS) == pytest.approx(2000.0, rel=0.01)


def test_every_blocks_min_and_max_survive_and_timestamps_are_sample_index_over_fs():
    x = stream(1.0, seed=11)
    first = 7 * BLOCK
    idx, val = run(MinMaxDecimator(FS, 2000.0), x, first)
    assert np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(val, x[idx - first])   # every point is a sample, at its own index
    for f, b in blocks_of(x, first):
        # The bins that cover the block (the first and last may reach into its neighbours): their
        # points hold the extremes of those bins exactly, so the block's own min and max are kept
        # (or a sample beyond them in the same bin, in a neighbouring block).
        lo, hi = f - f % 63, f + len(b) + (-(f + len(b))) % 63
        inside = (idx >= lo) & (idx < hi)
        span = x[max(lo, first) - first:hi - first]
        assert val[inside].max() == span.max() >= b.max() and val[inside].min() == span.min() <= b.min(), f
        # and where the block's extreme is its bin's, that very sample is a point
        for k in (int(np.argmax(b)), int(np.argmin(b))):
            n = f + k
            bin_ = x[max(first, n - n % 63) - first:n - n % 63 + 63 - first]
            if b[k] in (bin_.max(), bin_.min()):
                assert n in idx, n
    core = LiveViewCore(2000.0)
    for f, b in blocks_of(x[:4 * BLOCK], first):
        (_, msg), *_ = core.add("measured", f, b, FS)
        assert msg["t_s"] == [n / FS for n in msg["sample_index"]]   # exactly, not within a tolerance
        assert msg["bin_samples"] == 63 and msg["sample_rate_hz"] == FS


@pytest.mark.parametrize("size", [1024, 1000, 63, 17, 5000])
def test_streaming_in_blocks_equals_one_long_array(size):
    x = stream(0.7, seed=size)
    first = 123457
    idx, val = run(MinMaxDecimator(FS, 2000.0), x, first, size)
    whole_i, whole_v = decimate_min_max(first, x, 63)
    np.testing.assert_array_equal(idx, whole_i)
    np.testing.assert_array_equal(val, whole_v)


def test_a_gap_closes_the_open_bin_and_the_grid_stays_absolute():
    dec = MinMaxDecimator(FS, 2000.0)
    a = np.arange(100.0)                       # samples 0..99: bin 0 complete, bin 1 (63..99) open
    i1, _ = dec.add(0, a, FS)
    assert i1.tolist() == [0, 62]
    i2, v2 = dec.add(200, -np.arange(10.0), FS)    # a gap: the open bin 63..125 closes with what it had
    assert i2.tolist() == [63, 99] and v2.tolist() == [63.0, 99.0]
    i3, _ = dec.flush()                        # samples 200..209 lie in bin 3 (189..251)
    assert i3.tolist() == [200, 209]


def test_error_is_aligned_by_first_sample_and_current_is_C_L_dV_dt_across_blocks():
    core = LiveViewCore(max_points_per_s=2 * FS)   # one sample per bin: nothing decimated away
    core.set_drive_limits("voltage", "V", 2.0e-6)
    desired = np.linspace(0.0, 1.0, 300)
    drive = 10.0 * np.sin(np.arange(300) / 20.0)
    measured = desired + 0.1
    for f in (0, 100, 200):
        core.add("desired", 1000 + f, desired[f:f + 100], FS)
    for f in (0, 100, 200):
        out = dict(core.add("drive", 1000 + f, drive[f:f + 100], FS, "voltage", "V"))
    current = np.array(out["current"]["value"], dtype=float)
    # i = C_L (V[n] - V[n-1]) fs, with V[n-1] from the block before at the block's first sample
    np.testing.assert_allclose(current, 2.0e-6 * np.diff(drive[199:300]) * FS, rtol=1e-12)
    # measured arrives in other blocks than desired: the error pairs the same sample indices
    out = dict(core.add("measured", 1050, measured[50:250], FS))
    np.testing.assert_allclose(out["error"]["value"], 0.1, rtol=1e-12)
    assert out["error"]["sample_index"] == list(range(1050, 1250))
    loop = out["hysteresis"]
    np.testing.assert_array_equal(loop["drive"], drive[np.array(loop["sample_index"]) - 1000])
    np.testing.assert_array_equal(loop["measured_um"], measured[np.array(loop["sample_index"]) - 1000])


def test_the_bounded_queue_drops_the_oldest_and_counts_it():
    q = DropOldestQueue(3)
    assert [q.put(k) for k in range(5)] == [0, 0, 0, 1, 1]
    assert q.dropped == 2 and len(q) == 3
    assert [q.get(0.0) for _ in range(4)] == [2, 3, 4, None]


def test_a_flood_of_blocks_never_pushes_out_the_latest_states_and_a_state_replaced_is_not_a_drop():
    q = DropOldestQueue(4)
    q.put_latest("limits", ("limits", 1))
    for k in range(10_000):                  # the sender far behind: 9,996 blocks dropped
        q.put(("block", k))
        if k == 5000:
            q.put_latest("diagnostics", ("diagnostics", "old"))
        if k == 9000:
            q.put_latest("diagnostics", ("diagnostics", "new"))
    assert q.dropped == 9996 and len(q) == 4
    # The states first (oldest change first), the newest value of each, then the last blocks.
    assert [q.get(0.0) for _ in range(7)] == [("limits", 1), ("diagnostics", "new"), ("block", 9996),
                                             ("block", 9997), ("block", 9998), ("block", 9999), None]


def test_only_loopback_addresses_count_as_loopback():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.3.4.5", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "192.168.1.20", "10.0.0.1", "myhost.example"))


@pytest.mark.parametrize(("file", "namespace", "images"), [("foxglove_layout.json", "/piezo", False),
                                                         ("foxglove_raster_layout.json", "/piezo_x", True)])
def test_the_shipped_layouts_name_only_channels_the_view_advertises(file, namespace, images):
    import json
    from pathlib import Path

    from piezo_bringup.live_view_node import CHANNELS

    layout = json.loads((Path(__file__).resolve().parents[1] / "config" / file).read_text())
    advertised = {f"{namespace}/view/{name}" for name in CHANNELS}
    named = set()
    for panel in layout["configById"].values():
        paths = [p["value"] for p in panel.get("paths", [])] + [panel.get("xAxisPath", {}).get("value", "")]
        paths += [panel.get("topicPath", ""), panel.get("imageMode", {}).get("imageTopic", "")]
        for path in filter(None, paths):
            named.add(path.split(".", 1)[0])
    assert named and named <= advertised, named - advertised
    # each series the node sends is on some panel (and the raster's layout shows both images)
    series = ("desired", "measured", "error", "drive", "current", "hysteresis") + \
        (("image_trace", "image_retrace") if images else ())
    assert {f"{namespace}/view/{s}" for s in series} <= named
    # and every panel the mosaic shows has a config
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


# ---------------------------------------------------------------- the page's HTTP server, without the server
BUNDLE = ("index.html", "bundle.js", "bundle.css", "style.css", "config.json")


@pytest.mark.parametrize(("request_path", "expected"), [
    ("/", "index.html"),
    ("", "index.html"),
    ("/index.html", "index.html"),
    ("/bundle.js?v=3#top", "bundle.js"),
    ("/config.json", "config.json"),
    ("/%62undle.css", "bundle.css"),          # percent-encoded letters are the same name
    ("http://127.0.0.1:8080/bundle.js", "bundle.js"),      # the absolute form a proxy sends
])
def test_page_file_for_names_only_the_bundles_files(request_path, expected):
    assert live_view.page_file_for(request_path, BUNDLE) == expected


@pytest.mark.parametrize("request_path", [
    "/../index.html", "/../../etc/passwd", "/%2e%2e/setup.py", "/..%2findex.html", "/web/index.html",
    "/dist/", "/.built", "/..", "/.", "/index.html/", "/bundle.js%00.html", "/..\\index.html", "//etc/passwd",
    "*", "/missing.js", "/INDEX.HTML",
])
def test_page_file_for_refuses_folders_hidden_names_and_anything_outside_the_bundle(request_path):
    assert live_view.page_file_for(request_path, BUNDLE) is None


def test_content_type_for_the_bundles_kinds_of_file():
    assert [live_view.content_type_for(n) for n in ("index.html", "bundle.js", "bundle.css", "config.json",
                                                    "shot.PNG", "README", "x.wasm")] == [
        "text/html; charset=utf-8", "text/javascript; charset=utf-8", "text/css; charset=utf-8",
        "application/json", "image/png", "application/octet-stream", "application/octet-stream"]


def test_a_block_lost_on_the_way_is_counted_per_stream_in_samples():
    core = LiveViewCore(2000.0)
    for first in (0, 1024, 4096, 5120):                # 2048 samples missing between the second and third
        core.add("measured", first, np.zeros(1024), FS)
    core.add("desired", 0, np.zeros(1024), FS)
    core.add("desired", 512, np.zeros(1024), FS)       # an overlap (a restarted stream) is no loss
    assert core.gap_samples == {"desired": 0, "drive": 0, "measured": 2048}


def test_contiguous_blocks_of_a_stream_are_joined_in_place_and_the_decimation_is_unchanged():
    from piezo_bringup.live_view import merge_contiguous

    rng = np.random.default_rng(3)
    d = [rng.normal(size=1024) for _ in range(4)]
    items = [("block", "desired", 0, d[0], FS, "position", "um"), ("limits", {"a": 1}),
             ("block", "measured", 0, d[1], FS, "position", "um"),
             ("block", "desired", 1024, d[2], FS, "position", "um"),
             ("height", 0, d[3], FS), ("height", 1024, d[3], FS),
             ("block", "desired", 4096, d[3], FS, "position", "um")]      # a gap: a run of its own
    out = merge_contiguous(items)
    assert [(i[0], i[1] if i[0] == "block" else None) for i in out] == [
        ("block", "desired"), ("limits", None), ("block", "measured"), ("height", None), ("block", "desired")]
    np.testing.assert_array_equal(out[0][3], np.concatenate([d[0], d[2]]))
    assert out[0][2] == 0 and out[3][1] == 0 and len(out[3][2]) == 2048 and out[4][2] == 4096
    # Decimated as one run or block by block: the same points.
    one, two = LiveViewCore(2000.0), LiveViewCore(2000.0)
    joined = one.add("desired", 0, out[0][3], FS)[0][1]
    parts = [two.add("desired", 0, d[0], FS)[0][1], two.add("desired", 1024, d[2], FS)[0][1]]
    assert joined["sample_index"] == parts[0]["sample_index"] + parts[1]["sample_index"]
    assert joined["value"] == parts[0]["value"] + parts[1]["value"]


def test_get_all_takes_the_slots_first_then_every_entry():
    q = DropOldestQueue(4)
    for k in range(3):
        q.put(("block", k))
    q.put_latest("limits", ("limits", 1))
    assert q.get_all(0.0) == [("limits", 1), ("block", 0), ("block", 1), ("block", 2)]
    assert q.get_all(0.0) == [] and q.pending() == 0


@pytest.mark.parametrize(("frame_id", "quantity", "unit", "n"), [
    ("", "position", "um", 1024), ("x", "voltage", "V", 1), ("abcdefg", "", "", 0), ("äö", "charge", "C", 7)])
def test_a_serialized_waveform_is_read_back_field_for_field(frame_id, quantity, unit, n):
    from piezo_bringup.live_view import parse_waveform_cdr
    from rclpy.serialization import serialize_message

    from piezo_msgs.msg import Waveform

    rng = np.random.default_rng(n)
    msg = Waveform(first_sample=(1 << 63) - 5, sample_rate=62500.0, quantity=quantity, unit=unit,
                   samples=rng.normal(size=n).tolist())
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1797841033, 946732178
    first, rate, q, u, samples = parse_waveform_cdr(serialize_message(msg))
    assert (first, rate, q, u) == ((1 << 63) - 5, 62500.0, quantity, unit)
    np.testing.assert_array_equal(samples, np.array(msg.samples))
    with pytest.raises(ValueError, match="not a"):
        parse_waveform_cdr(serialize_message(msg)[:20] if n else b"\x00\x07xx")
