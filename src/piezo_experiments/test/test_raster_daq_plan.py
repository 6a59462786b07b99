"""``raster --hardware daq`` without processes: its files, graphs, line rates, emulator wiring and comparison."""

from __future__ import annotations

import json
import math

import pytest
from piezo_experiments.common import params_path
from piezo_experiments.raster.recorded import nearest_line_rate_hz, recorded_topics
from piezo_experiments.raster.scan_graph import raster_files, raster_graphs, raster_scan, scan_overrides
from piezo_experiments.raster_cmd import relative_differences
from piezo_feedforward.raster import RasterScan
from piezo_model.parameters import resolve

from piezo_experiments import hardware

FILES = raster_files(params_path("paper.yaml"), "daq")


@pytest.mark.parametrize(("requested", "line_samples"), [(75.0, 832), (62.5, 1000), (150.0, 416), (10.0, 6248),
                                                         (25.0, 2500), (76.0, 824)])
def test_a_line_rate_becomes_the_nearest_with_a_whole_multiple_of_4_samples_at_the_cards_rate(requested,
                                                                                             line_samples):
    rate = nearest_line_rate_hz(requested, 62500.0)
    assert rate == pytest.approx(62500.0 / line_samples, rel=1e-15)
    assert rate == requested or line_samples * requested != 62500.0
    assert RasterScan(line_rate_hz=rate, sample_rate_hz=62500.0).line_samples == line_samples
    assert abs(62500.0 / rate - 62500.0 / requested) <= 2.0


def test_the_daq_graph_has_one_driver_for_both_axes_and_the_height_no_probe_sim_and_no_true_position(tmp_path):
    overrides = {**scan_overrides(nearest_line_rate_hz(75.0, 62500.0), 16), "probe_sim": {"depth_nm": 80.0}}
    plan = raster_graphs("charge", "optimal", FILES, overrides, tmp_path / "bag", "daq")
    assert plan.scan.sample_rate_hz == 62500.0 and plan.scan.line_samples == 832 and plan.scan.pixels_per_line == 64
    assert list(plan.graphs) == ["/piezo_x", "/piezo_y"]
    specs = {ns: {s.name: s for s in nodes} for ns, nodes in plan.graphs.items()}
    assert set(specs["/piezo_x"]) == {"daq_driver", "feedforward", "recorder", "trajectory_generator"}
    assert set(specs["/piezo_y"]) == {"feedforward", "trajectory_generator"}
    assert specs["/piezo_x"]["recorder"].parameters["topics"] == recorded_topics("daq") == [
        "/piezo_x/desired_position", "/piezo_x/measured_position", "/piezo_y/desired_position",
        "/piezo_y/measured_position", "/piezo_z/topography"]
    drv = resolve("daq_driver", "/piezo_x", FILES, overrides=specs["/piezo_x"]["daq_driver"].parameters)
    assert drv["axes"] == ["/piezo_x", "/piezo_y"] and drv["height_channel"] == "ai2"
    # measured position: each generator and the recorder; the height: the recorder and the experiment's probe.
    assert drv["wait_for_subscribers"] == 2 and drv["height_wait_for_subscribers"] == 2
    seeds = [resolve("tube_sim", ns, FILES, overrides=plan.axis_overrides[ns].get("tube_sim"))["seed"]
             for ns in ("/piezo_x", "/piezo_y")]
    assert seeds[1] == seeds[0] + 1
    # The simulator's graph from the same files and overrides plays the same raster.
    sim = raster_graphs("charge", "optimal", FILES, overrides, tmp_path / "bag", "sim")
    def shape(scan):
        return scan.sample_rate_hz, scan.line_samples, scan.frame_samples, scan.lines, scan.pixels_per_line

    assert shape(sim.scan) == shape(plan.scan) == shape(raster_scan(FILES, overrides))
    assert (sim.stream_first_sample, sim.frame_first_sample) == (plan.stream_first_sample, plan.frame_first_sample)


def test_the_emulator_gets_two_tubes_and_the_height_wiring_from_the_drivers_parameters(tmp_path, monkeypatch):
    started = []

    class FakeEmulator:
        address = "127.0.0.1:1"

        def __init__(self, *args, **kwargs):
            started.append(list(args))

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(hardware, "EmulatorProcess", FakeEmulator)
    monkeypatch.setattr(hardware, "follow_card_rate", lambda values, check_refused=False: ({}, ""))
    overrides = {"daq_driver": {"height_gain_um_per_v": 0.05, "height_offset_um": 0.01}, "probe_sim": {"depth_nm": 80}}
    axes = {"/piezo_x": {"tube_sim": {"seed": 3}}, "/piezo_y": {"tube_sim": {"seed": 4}}}
    with hardware.hardware_side("daq", "charge", FILES[1:], overrides, "/piezo_x", tmp_path, axes) as hw:
        assert hw == {"daq_driver": {"grpc_address": "127.0.0.1:1", "realtime": False}}
    (args,) = started
    pairs = dict(zip(args[::2], args[1::2], strict=False))
    assert pairs["--axes"] == "/piezo_x,/piezo_y" and "--namespace" not in args
    assert (pairs["--height-channel"], pairs["--height-namespace"]) == ("ai2", "/piezo_z")
    assert (float(pairs["--height-gain-um-per-v"]), float(pairs["--height-offset-um"])) == (0.05, 0.01)
    assert args[args.index("-p") + 1] == "probe_sim.depth_nm:=80" and args.count("-p") == 1
    files = [args[i + 1] for i, a in enumerate(args) if a == "--params-file"]
    assert files[:-1] == [str(f) for f in FILES[1:]]
    assert [resolve("tube_sim", ns, files)["seed"] for ns in ("/piezo_x", "/piezo_y")] == [3, 4]


def test_relative_differences_are_to_the_simulators_value_or_the_floor_below_it():
    sim = {"open_loop": {"trace": {"linearity_x_percent": 2.0, "pitch_error_x_percent": -1.0,
                                   "linearity_y_percent": 0.0, "rms_height_error_nm": 20.0},
                         "trace_retrace_offset_nm": 10.0},
           "measured": {"trace": {"linearity_x_percent": 0.5, "rms_height_error_nm": math.nan}},
           "path_linearity_x_percent": 4.0, "path_linearity_y_percent": 1.0}
    daq = json.loads(json.dumps(sim).replace("NaN", "null"))
    assert max(relative_differences(daq, sim, 0.15, 6.0).values()) == 0.0
    daq["open_loop"]["trace"]["linearity_x_percent"] = 2.1
    daq["open_loop"]["trace"]["linearity_y_percent"] = 0.003          # 0 in sim: against the 0.15 % floor
    daq["open_loop"]["trace_retrace_offset_nm"] = 9.0
    got = relative_differences(daq, sim, 0.15, 6.0)
    assert got["open_loop.trace.linearity_x_percent"] == pytest.approx(0.05)
    assert got["open_loop.trace.linearity_y_percent"] == pytest.approx(0.02)
    assert got["open_loop.trace_retrace_offset_nm"] == pytest.approx(0.1)
    assert relative_differences(daq, sim)["open_loop.trace.linearity_y_percent"] == math.inf
    daq["measured"]["trace"]["rms_height_error_nm"] = 12.0             # a number where sim has none
    assert relative_differences(daq, sim, 0.15, 6.0)["measured.trace.rms_height_error_nm"] == math.inf
