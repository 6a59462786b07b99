"""``piezo-experiment raster`` through the graph: its files, and its metrics equal to the offline chain's.

The command is the real executable (``ros2 run piezo_experiments experiment``, resolved as
``ros2 run`` resolves it); it starts both axes' chains and probe_sim as processes and records them.
The run is small (charge drive with the optimal inverse, 16 lines at 150 Hz) so that the test stays
short; the offline reference is computed here, with the same files, overrides and seeds, so the
comparison holds whatever the model's parameters are.
"""

from __future__ import annotations

import csv
import json
import os
import struct
import subprocess

import numpy as np
import pytest
from piezo_bringup.launcher import resolve_executable
from piezo_experiments.common import params_path
from piezo_experiments.raster.gwy import UM_TO_M, read_gwy
from piezo_experiments.raster.offline import raster_images, run_metrics, run_raster
from piezo_experiments.raster.scan_graph import raster_files, raster_scan, scan_overrides
from piezo_experiments.raster_cmd import metric_difference
from piezo_model.sample import Grating

RATE_HZ = 150.0
LINES = 16
METHOD, DRIVE, FEEDFORWARD = "charge_ff", "charge", "optimal"
TIMEOUT_S = 600.0   # a hang fails here; the run itself takes about 20 s


def experiment(*args: str) -> subprocess.CompletedProcess:
    exe = resolve_executable("piezo_experiments", "experiment")
    return subprocess.run([str(exe), "raster", *args, "--domain-id", os.environ["ROS_DOMAIN_ID"]],
                          env=dict(os.environ), capture_output=True, text=True, timeout=TIMEOUT_S)


def png_size(path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", head
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def offline():
    """The same configuration through the offline chain: its run, images and metrics."""
    files = raster_files(params_path("paper.yaml"))
    overrides = scan_overrides(RATE_HZ, LINES)
    scan = raster_scan(files, overrides)
    run = run_raster(scan, Grating(), DRIVE, FEEDFORWARD, files[1:], overrides)
    images = raster_images(run, Grating())
    return scan, images, run_metrics(run, Grating(), images)


def test_raster_writes_images_figures_and_a_table_whose_metrics_are_the_offline_chains(tmp_path, offline):
    scan, images, want = offline
    out = tmp_path / "raster"
    proc = experiment("--methods", METHOD, "--line-rates", f"{RATE_HZ:g}", "--lines", str(LINES), "--out", str(out))
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["line_rates_hz"] == [RATE_HZ] and summary["methods"] == [METHOD]
    assert (summary["lines"], summary["pixels_per_line"]) == (LINES, 128)

    # The table: one row, the metrics of the graph's frame equal to the offline chain's (the same
    # cores on the same samples: exactly, not to a tolerance).
    rows = json.loads((out / "metrics.json").read_text())["rows"]
    assert [(r["method"], r["line_rate_hz"]) for r in rows] == [(METHOD, RATE_HZ)]
    got = rows[0]
    assert got["open_loop"]["trace"]["linearity_x_percent"] == want["open_loop"]["trace"]["linearity_x_percent"]
    assert metric_difference({k: got[k] for k in want}, json.loads(json.dumps(want))) == 0.0
    assert got["graph"]["frame_first_sample"] % scan.frame_samples == 0 and got["graph"]["topography_blocks"] > 0
    with open(out / "metrics.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 1 and table[0]["method"] == METHOD and float(table[0]["line_rate_hz"]) == RATE_HZ
    assert float(table[0]["open_loop_trace_linearity_x_percent"]) == pytest.approx(
        want["open_loop"]["trace"]["linearity_x_percent"], rel=1e-12)
    assert float(table[0]["measured_retrace_rms_height_error_nm"]) == pytest.approx(
        want["measured"]["retrace"]["rms_height_error_nm"], rel=1e-12)

    # Every image as a Gwyddion file: 4 um x 4 um in metres, the offline image's heights in metres.
    gwy = sorted((out / "gwy").glob("*.gwy"))
    assert [p.name for p in gwy] == sorted(f"{METHOD}_{RATE_HZ:g}Hz_{k}_{d}.gwy" for k in ("open_loop", "measured")
                                           for d in ("trace", "retrace"))
    for path in gwy:
        (channel,) = read_gwy(path)
        kind, direction = path.stem.split("Hz_")[1].rsplit("_", 1)
        assert channel["xreal_m"] == pytest.approx(4e-6, rel=1e-12) and channel["yreal_m"] == pytest.approx(4e-6,
                                                                                                            rel=1e-12)
        assert channel["xoff_m"] == pytest.approx(-2e-6, rel=1e-12) and channel["unit_xy"] == channel["unit_z"] == "m"
        expected = images[(kind, direction)].height_um * UM_TO_M
        assert channel["data_m"].shape == (LINES, 128)
        valid = np.isfinite(expected)
        assert np.count_nonzero(valid) > 0.9 * expected.size
        np.testing.assert_array_equal(channel["data_m"][valid], expected[valid])
        # The grating's two levels, 0 and -100 nm, bound the heights.
        assert -1e-7 - 1e-12 <= channel["data_m"].min() < -5e-8 and channel["data_m"].max() <= 1e-12

    # The figure grids: one PNG per kind, one row of two panels (trace, retrace).
    for kind in ("open_loop", "measured"):
        path = out / f"raster_{kind}.png"
        width, height = png_size(path)
        assert 200 <= width <= 2000 and 150 <= height <= 2000, (kind, width, height)
        assert path.stat().st_size > 5000
    # The bag of the run, with every stream an image needs.
    bag = out / "bags" / f"{METHOD}_{RATE_HZ:g}Hz"
    assert (bag / "metadata.yaml").is_file()
    meta = (bag / "metadata.yaml").read_text()
    for topic in ("/piezo_x/true_position", "/piezo_y/measured_position", "/piezo_y/desired_position",
                  "/piezo_z/topography"):
        assert topic in meta, topic



def test_compare_sim_without_the_daq_is_refused(tmp_path):
    proc = experiment("--compare-sim", "--out", str(tmp_path / "sim"))
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "--compare-sim compares --hardware daq" in proc.stderr and not (tmp_path / "sim").exists()


def test_a_cross_coupled_scan_on_two_graphs_in_flight_is_offlines_and_an_absurd_coupling_is_refused(tmp_path, offline):
    _, _, plain = offline
    out = tmp_path / "coupled"
    # Two methods, two graphs in flight (the second on a leased domain, booting while the first runs):
    # every metric still the offline chain's.
    proc = experiment("--methods", f"{METHOD},voltage_dc", "--line-rates", f"{RATE_HZ:g}", "--lines", str(LINES),
                      "--out", str(out), "--jobs", "2", "--compare-offline", "-p", "probe_sim.coupling_x_to_y:=0.2")
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["graphs_in_flight"] == 2
    assert summary["max_offline_difference"] == 0.0          # the offline chain's probe has the same coupling
    rows = json.loads((out / "metrics.json").read_text())["rows"]
    assert [r["method"] for r in rows] == [METHOD, "voltage_dc"]
    assert all(r["offline_difference"] == 0.0 for r in rows)
    row = rows[0]
    # The tip 0.2 um off in y per um of x (rows sheared by up to 0.4 um, 40 % of the pitch): against
    # the uncoupled grating, the height error grows; the tubes' own motion (and so the path
    # linearity) is the uncoupled run's.
    for kind in ("open_loop", "measured"):
        assert row[kind]["trace"]["rms_height_error_nm"] > 1.5 * plain[kind]["trace"]["rms_height_error_nm"], kind
    assert row["path_linearity_x_percent"] == plain["path_linearity_x_percent"]
    refused = experiment("--methods", METHOD, "--out", str(tmp_path / "absurd"), "-p", "probe_sim.coupling_x_to_y:=0.9")
    assert refused.returncode == 2 and "coupling_x_to_y" in refused.stderr, (refused.returncode, refused.stderr)
    assert not (tmp_path / "absurd").exists()
