"""The colcon workspace as built: packages, executables, ament index markers, messages across processes."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import start_executable, stop_process, waveform
from piezo_waveform.ros_glue import samples_of, waveform_qos

from piezo_msgs.msg import DriveLimits, LearningState, TrackingReport, TrajectoryInfo, Waveform

ROOT = Path(__file__).resolve().parent.parent
INSTALL = ROOT / "install"

PACKAGES = {
    "piezo_msgs": "ros.ament_cmake",
    "piezo_model": "ros.ament_python",
    "piezo_feedforward": "ros.ament_python",
    "piezo_charge_amp": "ros.ament_python",
    "piezo_plant_sim": "ros.ament_python",
    "piezo_bringup": "ros.ament_python",
    "piezo_experiments": "ros.ament_python",
    "piezo_daq": "ros.ament_python",
}

EXECUTABLES = [
    ("piezo_feedforward", "trajectory_generator"),
    ("piezo_feedforward", "feedforward"),
    ("piezo_charge_amp", "amplifier"),
    ("piezo_plant_sim", "tube_sim"),
    ("piezo_plant_sim", "probe_sim"),
    ("piezo_bringup", "tracking_monitor"),
    ("piezo_bringup", "recorder"),
    ("piezo_bringup", "launcher"),
    ("piezo_bringup", "relay"),
    ("piezo_daq", "daq_driver"),
    ("piezo_daq", "daq_emulator"),
    ("piezo_experiments", "experiment"),
    ("piezo_experiments", "bench"),
]


def test_colcon_lists_every_package_with_its_build_type():
    res = subprocess.run([str(ROOT / "env.sh"), "colcon", "list"], cwd=ROOT, env=dict(os.environ),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    listed = {}
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 3:
            listed[parts[0]] = parts[-1].strip("()")
    for pkg, build_type in PACKAGES.items():
        assert listed.get(pkg) == build_type, (pkg, listed)
    assert len(listed) == len(PACKAGES), listed


@pytest.mark.parametrize("package,executable", EXECUTABLES)
def test_executable_is_installed_where_ros2_run_looks(package, executable):
    exe = INSTALL / package / "lib" / package / executable
    assert exe.is_file(), exe
    assert os.access(exe, os.X_OK), exe


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_ament_index_marker_exists(package):
    marker = INSTALL / package / "share" / "ament_index" / "resource_index" / "packages" / package
    assert marker.exists(), marker
    assert (INSTALL / package / "share" / package / "package.xml").is_file()


def test_messages_import_and_have_their_fields():

    assert TrajectoryInfo().period_samples == 0 and "first_sample" in TrajectoryInfo.get_fields_and_field_types()
    assert DriveLimits.get_fields_and_field_types()["output_voltage_limit_v"] == "double"
    assert LearningState.get_fields_and_field_types()["state"] == "string"
    w = Waveform()
    assert w.first_sample == 0 and w.sample_rate == 0.0 and len(w.samples) == 0
    r = TrackingReport()
    assert r.samples_compared == 0 and r.rms_error_percent == 0.0
    assert "samples" in Waveform.get_fields_and_field_types()
    assert Waveform.get_fields_and_field_types()["samples"] == "sequence<double>"


def test_waveform_crosses_two_processes_unchanged(test_node):


    received = test_node.collect(Waveform, "b")
    pub = test_node.node.create_publisher(Waveform, "a", waveform_qos())
    proc = start_executable("piezo_bringup", "relay", "-r", "input:=a", "-r", "output:=b",
                            "-p", "wait_for_subscribers:=1")
    try:
        # The relay's subscription on `a` and its publisher on `b` both matched with us.
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1
                                    and test_node.node.count_publishers("b") >= 1, 60), "relay not discovered"
        rng = np.random.default_rng(7)
        blocks = [(1_000_000_007 + k * 1000, rng.standard_normal(1000)) for k in range(3)]
        blocks[1][1][17] = -0.0
        blocks[2][1][:4] = [1e-300, -1e300, np.pi, 5e-324]
        for first, samples in blocks:
            pub.publish(waveform(first, samples, 63000.0, "voltage", "V"))
        assert test_node.spin_until(lambda: len(received) >= 3, 60), len(received)
        assert proc.poll() is None
    finally:
        code = stop_process(proc)
    assert code == 0, f"the relay exited with {code} on SIGINT (0 is a clean stop)"
    assert [m.first_sample for m in received] == [b[0] for b in blocks]
    for msg, (_first, samples) in zip(received, blocks):
        assert np.array_equal(samples_of(msg), samples)
        assert np.array_equal(np.signbit(samples_of(msg)), np.signbit(samples))
        assert msg.sample_rate == 63000.0 and msg.quantity == "voltage" and msg.unit == "V"
