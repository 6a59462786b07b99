"""``piezo-experiment raster --hardware daq``: both axes and the height through daq_driver and its emulator.

The command is the real executable (resolved as ``ros2 run`` resolves it). With ``--hardware daq`` one
``daq_driver`` drives both axes and reads the grating's height on ai2 from a ``daq_emulator`` with two
tubes; ``--compare-sim`` runs the same configuration (files, rate, seeds) through the simulated graph
too. At the card's 62.5 kS/s the requested 75 Hz line is 833.3 samples: the command runs 62500 / 832 Hz
and says so. The run is small (charge drive with the optimal inverse, 16 lines); the test compares the
two rows' metrics itself.
"""

from __future__ import annotations

import json
import math
import os
import subprocess

import numpy as np
from piezo_bringup.launcher import resolve_executable
from piezo_experiments.raster.gwy import read_gwy

REQUESTED_HZ, RATE_HZ = 75.0, 62500.0 / 832
LINES = 16
METHOD = "charge_ff"
TIMEOUT_S = 900.0   # a hang fails here; the two runs take about 90 s
#: (kind, name) of trace-image metrics the DAQ must give within 5 % of the simulator's.
METRICS = (("open_loop", "linearity_x_percent"), ("open_loop", "pitch_error_x_percent"),
           ("open_loop", "rms_height_error_nm"), ("measured", "linearity_x_percent"),
           ("measured", "rms_height_error_nm"))


def test_raster_through_the_daq_gives_the_simulators_metrics_within_5_percent_at_the_same_rate(tmp_path):
    out = tmp_path / "raster"
    exe = resolve_executable("piezo_experiments", "experiment")
    proc = subprocess.run([str(exe), "raster", "--hardware", "daq", "--compare-sim", "--methods", METHOD,
                           "--line-rates", f"{REQUESTED_HZ:g}", "--lines", str(LINES), "--out", str(out),
                           "--domain-id", os.environ["ROS_DOMAIN_ID"]],
                          env=dict(os.environ), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    assert "75 Hz is 833.3 samples per line at 62500 S/s: running 75.1202 Hz (832 samples" in proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["sample_rate_hz"] == 62500.0 and summary["line_rates_hz"] == [RATE_HZ]
    assert summary["requested_line_rates_hz"] == [REQUESTED_HZ] and summary["max_sim_relative_difference"] <= 0.05

    (row,) = json.loads((out / "metrics.json").read_text())["rows"]
    assert (row["hardware"], row["line_rate_hz"], row["graph"]["sample_rate_hz"]) == ("daq", RATE_HZ, 62500.0)
    assert row["path_from"] == row["sim"]["path_from"] == "measured_position"
    for kind, name in METRICS:
        daq, sim = row[kind]["trace"][name], row["sim"][kind]["trace"][name]
        assert math.isfinite(daq) and abs(daq - sim) <= 0.05 * abs(sim), (kind, name, daq, sim)
    # The grating was seen: every edge along x in the open-loop image, the pits 100 nm deep in the .gwy.
    assert row["open_loop"]["trace"]["edges_x"] == row["open_loop"]["trace"]["edges_x_truth"] >= 8
    (channel,) = read_gwy(out / "gwy" / f"{METHOD}_{RATE_HZ:g}Hz_open_loop_trace.gwy")
    heights_nm = channel["data_m"][np.isfinite(channel["data_m"])] * 1e9
    assert heights_nm.min() < -95.0 and heights_nm.max() > -5.0 and channel["data_m"].shape == (LINES, 64)
    assert all((out / f"raster_{kind}.png").stat().st_size > 5000 for kind in ("open_loop", "measured"))
    # The DAQ's bag: both axes' measured position and the driver's height, no true position (none exists).
    meta = (out / "bags" / f"{METHOD}_{RATE_HZ:g}Hz" / "metadata.yaml").read_text()
    assert "/piezo_y/measured_position" in meta and "/piezo_z/topography" in meta and "true_position" not in meta
    assert "/piezo_x/true_position" in (out / "bags" / f"sim_{METHOD}_{RATE_HZ:g}Hz" / "metadata.yaml").read_text()
