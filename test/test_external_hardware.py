"""The graph with ``hardware: external`` and a DAQ driver that is not ours.

The stand-in below is what a new user would write for a simulated rig: it subscribes
``amplifier_input`` and publishes ``measured_position`` (same ``first_sample``, one block per
block), and behind it sits an independent model of Table 1: scipy's ZOH discretisation of the
table's state-space form, stepped sample by sample, not the amplifier or tube_sim code. The
timing convention (README, "Writing a DAQ driver"): ``measured_position[n]`` is sampled when
``amplifier_input[n]`` is put out, so it reflects the inputs up to n - 1.

With truth = model and no noise, the optimal inverse (R = 0, the shipped params.yaml) tracks
within 0.01 % of the range. The same stand-in one sample off (measured[n] already reflecting
input n) is off by far more: the pitfall the README warns about, and proof the check can fail.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from importlib import resources

import numpy as np
import pytest
import scipy.signal
import yaml
from piezo_bringup.graph import default_params_file, positioning_graph
from piezo_bringup.launcher import GraphProcesses
from piezo_waveform.matched import MatchedPublisher
from piezo_waveform.ros_glue import latched_qos, samples_of, waveform_msg, waveform_qos

from piezo_msgs.msg import DriveLimits, TrackingReport, Waveform

FS = 63000.0


def table1():
    """Table 1 as (A, B, C, D) of the ZOH discretisation at FS, from the model file's numbers."""
    data = yaml.safe_load(resources.files("piezo_model.models").joinpath("table1_voltage.yaml").read_text())
    zeros = [complex(re, im) for re, im in data["zeros_rad_s"]]
    poles = [complex(re, im) for re, im in data["poles_rad_s"]]
    a, b, c, d = scipy.signal.zpk2ss(zeros, poles, float(data["gain"]))   # YAML 1.1 reads 6.512e6 as text
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, d), 1.0 / FS, method="zoh")
    return ad, bd[:, 0], cd[0], float(dd[0, 0])


class DaqStandIn:
    """Subscribes amplifier_input, publishes measured_position: a ZOH-held DAC, the plant, an ADC."""

    def __init__(self, test_node, one_sample_early: bool = False):
        self.a, self.b, self.c, self.d = table1()
        self.x = np.zeros(len(self.b))
        self.early = one_sample_early
        self.expected = None
        pub = test_node.node.create_publisher(Waveform, "measured_position", waveform_qos())
        # What a driver announces at configure: its amplifier (20 V/V, 300 V, 0.1 A into 15 nF) and AO range.
        limits = test_node.node.create_publisher(DriveLimits, "drive_limits", latched_qos())
        limits.publish(DriveLimits(drive_quantity="voltage", drive_unit="V", gain=20.0, output_voltage_limit_v=300.0,
                                   output_current_limit_a=0.1, load_capacitance_f=15e-9, input_range_v=10.0))
        # Hold the first blocks until the graph's readers (monitor, the generator's flow control) match.
        self.pub = MatchedPublisher(pub, 2)
        test_node.node.create_timer(0.05, self.pub.flush)
        test_node.node.create_subscription(Waveform, "amplifier_input", self.on_input, waveform_qos())

    def on_input(self, msg: Waveform) -> None:
        if self.expected is not None and msg.first_sample < self.expected:
            self.x[:] = 0.0   # a new run (its stream starts again): the rig is at rest again
        elif self.expected is not None:
            assert msg.first_sample == self.expected, "the feedforward's stream has a gap"
        u = samples_of(msg)
        y = np.empty(len(u))
        for n, un in enumerate(u):
            # The ADC samples the output at the tick input n is put out: it has seen inputs up to n - 1.
            y[n] = self.c @ self.x
            self.x = self.a @ self.x + self.b * un
            if self.early:   # the pitfall: sampling after the update, i.e. including input n
                y[n] = self.c @ self.x
        self.expected = msg.first_sample + len(u)
        self.pub.publish(waveform_msg(msg.first_sample, y, msg.sample_rate, "position", "um"))


def run_external(test_node, tmp_path, one_sample_early: bool) -> list[TrackingReport]:
    reports = test_node.collect(TrackingReport, "tracking")
    DaqStandIn(test_node, one_sample_early)
    overrides = {"trajectory_generator": {"frequency_hz": 75.0, "duration_s": 0.0}}
    specs = positioning_graph("voltage", "optimal_inverse", overrides, hardware="external")
    assert {s.name for s in specs} == {"feedforward", "tracking_monitor", "trajectory_generator"}
    with GraphProcesses(specs, "/piezo", [default_params_file()], env=dict(os.environ), log_dir=tmp_path) as procs:
        procs.start(test_node.lifecycle())
        assert test_node.spin_until(lambda: len(reports) >= 8, 120, procs), len(reports)
    return reports


@pytest.mark.parametrize("one_sample_early", [False, True], ids=["right_convention", "one_sample_early"])
def test_optimal_inverse_through_an_independent_daq_stand_in(test_node, tmp_path, one_sample_early):
    reports = run_external(test_node, tmp_path, one_sample_early)
    rms = [r.rms_error_percent for r in reports[2:]]   # steady windows
    print(f"one_sample_early={one_sample_early}: rms error {min(rms):.4f}..{max(rms):.4f} % of the range")
    assert all(r.samples_missing == 0 and r.samples_compared > 0 for r in reports), \
        [(r.first_sample, r.samples_missing, r.samples_compared) for r in reports]
    if one_sample_early:
        assert min(rms) > 0.1, rms     # one sample off: two orders of magnitude worse
    else:
        assert max(rms) < 0.01, rms    # % of the 4 um range


EXPERIMENTS = {
    "run": (["run", "--feedforward", "optimal", "--freq", "75", "--periods", "3"], "rms_error_percent"),
    "hysteresis": (["hysteresis", "--freq", "10", "--periods", "2"], "hysteresis_width_percent"),
    "table3": (["table3", "--freqs", "75", "--methods", "voltage_dc", "voltage_ff"], "table3"),
    "ilc": (["ilc", "--drive", "voltage", "--freq", "75", "--iterations", "3"], "final_raw_rms_percent"),
    "identify": (["identify", "--drive", "voltage", "--period-s", "0.25", "--periods", "3"], "max_mag_error_db"),
}


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_experiments_run_with_external_hardware(test_node, tmp_path, name):
    """Every experiment takes --hardware external: the bag has no drive topic, the analysis does not need it."""

    args, key = EXPERIMENTS[name]
    DaqStandIn(test_node)
    cmd = [sys.executable, "-m", "piezo_experiments.cli", *args, "--hardware", "external",
           "--domain-id", os.environ["ROS_DOMAIN_ID"],
           "--out", str(tmp_path / ("model.yaml" if name == "identify" else "out"))]
    proc = subprocess.Popen(cmd, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []

    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 600
    while proc.poll() is None and time.monotonic() < deadline:
        test_node.spin_for(0.05)     # the stand-in answers while the experiment runs
    if proc.poll() is None:
        proc.kill()
    reader.join(10)
    out = "".join(lines)
    assert proc.returncode == 0, out[-4000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert key in result, sorted(result)
    if name == "run":
        assert result["rms_error_percent"] < 0.01, result["rms_error_percent"]   # truth = model, no noise
