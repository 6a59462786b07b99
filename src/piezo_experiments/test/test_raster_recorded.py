"""The raster through the graph, the pure parts: the graph's description, the start that gives the offline
frame, the frame read back from a bag, and what the command writes.

The topic-level run (processes, a real bag, the metrics against the offline chain) is
``test/test_raster_command.py``.
"""

import csv
import json
import math

import numpy as np
import pytest
from piezo_bringup.analysis import AnalysisError, LostSamples
from piezo_bringup.bagio import WAVEFORM_MSGTYPE, BagWriter, waveform_typestore
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_experiments.common import params_path
from piezo_experiments.raster.gwy import read_gwy
from piezo_experiments.raster.images import Image
from piezo_experiments.raster.offline import RasterRun, frame_start_sample, lead_samples, run_axis
from piezo_experiments.raster.outputs import figure_grid, markdown_table, write_run_images, write_table
from piezo_experiments.raster.recorded import raster_run_from_bag, recorded_topics, scan_from_generators
from piezo_experiments.raster.scan_graph import raster_files, raster_graphs, raster_scan, scan_overrides
from piezo_experiments.raster_cmd import metric_difference
from piezo_feedforward.raster import RasterScan
from piezo_model.parameters import resolve
from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header

FILES = raster_files(params_path("paper.yaml"))


def test_the_shipped_files_give_both_generators_one_raster_and_a_changed_line_rate_reaches_both():
    scan = raster_scan(FILES)
    assert (scan.lines, scan.pixels_per_line, scan.line_rate_hz, scan.fast_shape) == (128, 128, 75.0, "smoothed")
    assert scan.scan_size_um == (4.0, 4.0) and scan.frame_samples == 136 * 840
    fast = raster_scan(FILES, scan_overrides(150.0, 16))
    assert (fast.lines, fast.line_rate_hz, fast.line_samples) == (16, 150.0, 420)


def test_two_generators_that_do_not_play_one_raster_are_refused_with_the_values():
    x = resolve("trajectory_generator", "/piezo_x", FILES)
    y = resolve("trajectory_generator", "/piezo_y", FILES)
    with pytest.raises(ValueError, match=r"raster_line_rate_hz \(75.0 on x, 25.0 on y\)"):
        scan_from_generators(x, {**y, "raster_line_rate_hz": 25.0})
    with pytest.raises(ValueError, match="raster_fast"):
        scan_from_generators(y, x)


@pytest.mark.parametrize(("lines", "rate", "frames"), [(128, 75.0, 1), (16, 150.0, 2), (128, 10.0, 1)])
def test_the_frame_starts_on_a_frame_boundary_at_least_the_lead_after_the_stream(lines, rate, frames):
    scan = RasterScan(lines=lines, line_rate_hz=rate, fast_shape="smoothed")
    first = frame_start_sample(scan)
    assert first == frames * scan.frame_samples and 0 <= first - lead_samples(scan) < scan.frame_samples


def test_a_chain_playing_the_raster_itself_from_the_frame_start_minus_the_lead_gives_the_offline_frame(tmp_path):
    """Why the graph's frame is the offline one: the raster kinds started there equal run_axis's file, bit for bit."""
    scan = RasterScan(lines=8, line_rate_hz=150.0, fast_shape="smoothed")
    lead, n = lead_samples(scan), scan.image_samples
    params = node_parameters([default_params_file(), *FILES[1:]], "charge_dc_accurate", "optimal_inverse")
    for kind, axis in (("raster_fast", scan.fast), ("raster_slow", scan.slow)):
        true, measured = run_axis(params, axis, lead, n, tmp_path)
        p = {node: dict(v) for node, v in params.items()}
        p["trajectory_generator"].update(trajectory=kind, raster_lines=8, raster_line_rate_hz=150.0,
                                         start_sample=frame_start_sample(scan) - lead)
        own = simulate(p, lead + n + 30000)["measured_position"][lead:lead + n]
        assert np.array_equal(own, measured), kind
        # Started a block later the chain is another (its transient is elsewhere): the start matters.
        p["trajectory_generator"]["start_sample"] += 1024
        assert not np.array_equal(simulate(p, lead + n + 30000)["measured_position"][lead:lead + n], measured)


def test_the_graph_records_every_stream_and_each_producer_waits_for_its_readers(tmp_path):
    plan = raster_graphs("charge", "optimal", FILES, {**scan_overrides(150.0, 16), "probe_sim": {"seed": 7}},
                         tmp_path / "bag")
    assert list(plan.graphs) == ["/piezo_x", "/piezo_y", "/piezo_z"]
    specs = {ns: {s.name: s for s in nodes} for ns, nodes in plan.graphs.items()}
    assert set(specs["/piezo_x"]) == {"tube_sim", "amplifier", "feedforward", "recorder", "trajectory_generator"}
    assert set(specs["/piezo_y"]) == {"tube_sim", "amplifier", "feedforward", "trajectory_generator"}
    assert specs["/piezo_x"]["recorder"].parameters["topics"] == recorded_topics() == [
        "/piezo_x/desired_position", "/piezo_x/measured_position", "/piezo_x/true_position",
        "/piezo_y/desired_position", "/piezo_y/measured_position", "/piezo_y/true_position", "/piezo_z/topography"]
    seeds = []
    for ns in ("/piezo_x", "/piezo_y"):
        gen, tube = specs[ns]["trajectory_generator"].parameters, specs[ns]["tube_sim"].parameters
        assert gen["start_sample"] == plan.stream_first_sample == plan.frame_first_sample - lead_samples(plan.scan)
        assert gen["realtime"] is False and gen["raster_lines"] == 16 and gen["raster_line_rate_hz"] == 150.0
        # desired_position: the feedforward and the recorder; measured (and true) position: two readers.
        assert gen["wait_for_subscribers"] == 2 and tube["publish_true_position"] is True
        assert tube["wait_for_subscribers"] == 2   # measured: generator + recorder; true: probe_sim + recorder
        seeds.append(resolve("tube_sim", ns, FILES, overrides=tube)["seed"])
    assert seeds[1] == seeds[0] + 1                 # the two sensors' noises differ, as offline
    assert plan.frame_first_sample == 2 * plan.scan.frame_samples
    probe = specs["/piezo_z"]["probe_sim"]
    assert probe.lifecycle and probe.parameters == {"wait_for_subscribers": 2, "seed": 7}
    with pytest.raises(ValueError, match="probe_sim"):
        raster_graphs("charge", "optimal", FILES, {"probe_sim": {"no_such": 1}}, tmp_path / "bag")


TS = waveform_typestore()
WAVEFORM = TS.types[WAVEFORM_MSGTYPE]


def _write_bag(path, streams: dict, first: int, block: int, fs: float, skip=None) -> None:
    with BagWriter(path, topics=dict.fromkeys(streams, WAVEFORM_MSGTYPE)) as writer:
        for topic, values in streams.items():
            for k in range(0, len(values), block):
                if skip == (topic, k):
                    continue
                msg = WAVEFORM(header=Header(stamp=Time(sec=0, nanosec=k), frame_id=""), first_sample=first + k,
                               sample_rate=fs, quantity="position", unit="um", samples=values[k:k + block])
                writer.write_message(topic, msg, 1000 + k)


def test_the_recorded_frame_is_read_back_as_a_raster_run_and_a_lost_block_is_named(tmp_path):
    scan = RasterScan(lines=4, pixels_per_line=32, line_rate_hz=150.0, flyback_lines=1)
    first, frame = scan.frame_samples, scan.image_samples
    start, total = first - 700, scan.frame_samples + 1400           # the stream starts before the frame
    rng = np.random.default_rng(3)
    streams = {t: rng.standard_normal(total) for t in recorded_topics()}
    _write_bag(tmp_path / "bag", streams, start, 512, scan.sample_rate_hz)
    run = raster_run_from_bag(tmp_path / "bag", scan, first)
    assert isinstance(run, RasterRun) and run.scan is scan
    at = slice(first - start, first - start + frame)
    for name, axis in (("desired", run.desired_um), ("true", run.true_um), ("measured", run.measured_um)):
        assert axis.shape == (2, frame)
        assert np.array_equal(axis[0], streams[f"/piezo_x/{name}_position"][at])
        assert np.array_equal(axis[1], streams[f"/piezo_y/{name}_position"][at])
    assert np.array_equal(run.topography_um, streams["/piezo_z/topography"][at])
    assert np.array_equal(run.index.line, scan.index(0, frame).line)
    with pytest.raises(ValueError, match="frame boundary"):
        raster_run_from_bag(tmp_path / "bag", scan, first + 1)

    _write_bag(tmp_path / "lossy", streams, start, 512, scan.sample_rate_hz, skip=("/piezo_y/true_position", 1024))
    with pytest.raises(LostSamples, match=rf"/piezo_y/true_position: 512 samples .* at {start + 1024}\.\."):
        raster_run_from_bag(tmp_path / "lossy", scan, first)


def test_the_daq_bag_gives_the_measured_path_as_the_runs_path(tmp_path):
    scan = RasterScan(lines=4, pixels_per_line=32, line_rate_hz=62500.0 / 416, sample_rate_hz=62500.0,
                      flyback_lines=1)
    streams = {t: np.arange(2 * scan.frame_samples) % 97 + 1000.0 * k for k, t in enumerate(recorded_topics("daq"))}
    _write_bag(tmp_path / "bag", streams, 0, 512, scan.sample_rate_hz)
    run = raster_run_from_bag(tmp_path / "bag", scan, scan.frame_samples, "daq")
    assert isinstance(run, RasterRun) and run.path_from == "measured_position"
    at = slice(scan.frame_samples, scan.frame_samples + scan.image_samples)
    assert np.array_equal(run.true_um, run.measured_um)
    assert np.array_equal(run.measured_um[1], streams["/piezo_y/measured_position"][at])
    assert np.array_equal(run.topography_um, streams["/piezo_z/topography"][at])
    with pytest.raises(AnalysisError, match="no messages on /piezo_x/true_position, /piezo_y/true_position"):
        raster_run_from_bag(tmp_path / "bag", scan, scan.frame_samples)


def test_metric_difference_is_the_largest_difference_and_infinite_where_the_metrics_do_not_correspond():
    a = {"trace": {"linearity_x_percent": 1.5, "edges_x": 8, "folded_x": False, "rms": math.nan}, "offset": -3.0}
    assert metric_difference(a, json.loads(json.dumps(a))) == 0.0
    assert metric_difference(a, {**a, "offset": -3.25}) == 0.25
    assert metric_difference(a, {**a, "trace": {**a["trace"], "rms": None}}) == 0.0     # JSON's NaN
    assert metric_difference(a, {**a, "trace": {**a["trace"], "rms": 1.0}}) == math.inf
    assert metric_difference(a, {**a, "trace": {**a["trace"], "folded_x": True}}) == math.inf
    assert metric_difference(a, {"offset": -3.0}) == math.inf


def _image(height, direction, kind):
    x = -2.0 + (np.arange(height.shape[1]) + 0.5) * 4.0 / height.shape[1]
    y = -2.0 + (np.arange(height.shape[0]) + 0.5) * 4.0 / height.shape[0]
    return Image(height, x, y, direction, kind, np.ones(height.shape, dtype=int))


def _metrics(linearity, folded, edges):
    one = {"linearity_x_percent": linearity, "pitch_error_x_percent": -1.25, "linearity_y_percent": 0.5,
           "rms_height_error_nm": 12.34, "folded_x": folded, "edges_x": edges, "edges_x_truth": 8}
    return {"trace": one, "retrace": dict(one), "trace_retrace_offset_nm": 21.6}


def test_the_command_writes_one_gwy_per_image_a_table_row_per_run_and_a_grid_per_kind(tmp_path):
    h = np.where(np.arange(32)[None, :] % 8 < 4, -0.1, 0.0) * np.ones((4, 1))
    images = {(k, d): _image(h, d, k) for k in ("open_loop", "measured", "truth") for d in ("trace", "retrace")}
    paths = write_run_images(tmp_path / "gwy", "charge_ff", 75.0, images, {"drive": "charge"})
    assert sorted(p.name for p in paths) == [f"charge_ff_75Hz_{k}_{d}.gwy" for k in ("measured", "open_loop")
                                             for d in ("retrace", "trace")]
    (channel,) = read_gwy(paths[0])
    assert channel["xreal_m"] == pytest.approx(4e-6) and np.array_equal(channel["data_m"], h * 1e-6)

    rows = [{"method": m, "scan": "75Hz", "line_rate_hz": 75.0, "open_loop": _metrics(lin, folded, edges),
             "measured": _metrics(0.0864, False, 8), "path_linearity_x_percent": 2.0, "graph": {"wall_time_s": 9.5}}
            for m, lin, folded, edges in (("voltage_dc", 7.691, True, 6), ("charge_ff", math.nan, False, 8))]
    json_path, csv_path = write_table(tmp_path, rows, {"lines": 4})
    saved = json.loads(json_path.read_text())
    assert saved["summary"] == {"lines": 4} and [r["method"] for r in saved["rows"]] == ["voltage_dc", "charge_ff"]
    assert saved["rows"][1]["open_loop"]["trace"]["linearity_x_percent"] is None    # NaN is null in JSON
    with open(csv_path, newline="") as f:
        table = list(csv.DictReader(f))
    assert [r["method"] for r in table] == ["voltage_dc", "charge_ff"]
    assert table[0]["open_loop_trace_linearity_x_percent"] == "7.691" and table[1]["wall_time_s"] == "9.5"
    assert table[1]["open_loop_trace_linearity_x_percent"] == ""
    md = markdown_table(rows, {"voltage_dc": "voltage, DC gain"}).splitlines()
    assert md[2] == "| 75 Hz | voltage, DC gain | † >= 7.69 | -1.25 | 0.50 | 22 | 12.3 | 0.086 |"
    assert md[3].startswith("| 75 Hz | charge_ff | n/a |")

    grid = {(m, f): images for m in ("voltage_dc", "charge_ff") for f in (25.0, 75.0)}
    png = figure_grid(tmp_path / "grid.png", "open_loop", grid, {"voltage_dc": "a", "charge_ff": "b"}, (25.0, 75.0),
                      (-0.1, 0.0))
    width, height = (int.from_bytes(png.read_bytes()[o:o + 4], "big") for o in (16, 20))
    assert width > height > 200      # 4 columns (2 rates x trace, retrace), 2 rows
