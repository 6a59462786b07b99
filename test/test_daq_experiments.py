"""``piezo-experiment ... --hardware daq``: each experiment through ``daq_driver`` and the emulator it starts.

The experiment starts ``daq_emulator`` (paced clock, the parameter files' amplifier and tube behind its
AO channel) and runs ``daq_driver`` in place of ``amplifier`` + ``tube_sim``; the results must match
``--hardware sim`` with the same seeds: tracking errors within 5 % relative, hysteresis widths within
0.2 % of the range (the card runs 63011.97 Hz, the rate a 100 MHz timebase gives for 63 kS/s, so the
numbers are close, not equal).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


def experiment(tmp_path, hardware: str, *args: str) -> dict:
    out = tmp_path / hardware
    cmd = [sys.executable, "-m", "piezo_experiments.cli", *args, "--hardware", hardware,
           "--domain-id", os.environ["ROS_DOMAIN_ID"], "--out", str(out / "model.yaml" if args[0] == "identify"
                                                                    else out)]
    proc = subprocess.run(cmd, env=dict(os.environ), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_run_through_the_driver_tracks_as_the_simulator(tmp_path):
    args = ("run", "--drive", "voltage", "--feedforward", "optimal", "--freq", "100", "--periods", "20")
    daq, sim = experiment(tmp_path, "daq", *args), experiment(tmp_path, "sim", *args)
    assert daq["hardware"] == "daq" and daq["samples_missing"] == 0 and daq["gaps"]["measured_position"] == 0
    rel = abs(daq["rms_error_percent"] - sim["rms_error_percent"]) / sim["rms_error_percent"]
    print(f"rms error: daq {daq['rms_error_percent']:.4f} %, sim {sim['rms_error_percent']:.4f} % ({rel:.2%} apart)")
    assert rel < 0.05
    assert daq["rms_error_percent"] != sim["rms_error_percent"]   # really another path (the card's rate)


@pytest.mark.parametrize("drive", ["voltage", "charge"])
def test_hysteresis_through_the_driver_is_the_simulators(tmp_path, drive):
    args = ("hysteresis", "--drive", drive, "--freq", "10", "--periods", "2")
    daq, sim = experiment(tmp_path, "daq", *args), experiment(tmp_path, "sim", *args)
    width = {k: r["hysteresis_width_percent"] for k, r in (("daq", daq), ("sim", sim))}
    print(f"{drive}: hysteresis width {width}")
    assert abs(width["daq"] - width["sim"]) < 0.2   # % of the range
    assert width["daq"] > (5.0 if drive == "voltage" else 0.5)


@pytest.mark.parametrize("args,key", [
    (("table3", "--freqs", "75", "--methods", "charge_ff"), "table3"),
    (("ilc", "--drive", "voltage", "--freq", "75", "--iterations", "2"), "final_raw_rms_percent"),
    (("identify", "--drive", "voltage", "--period-s", "0.25", "--periods", "3"), "max_mag_error_db"),
], ids=["table3", "ilc", "identify"])
def test_every_experiment_runs_through_the_driver(tmp_path, args, key):
    result = experiment(tmp_path, "daq", *args)
    assert key in result, sorted(result)
