"""``piezo-experiment ... --hardware daq``: each experiment through ``daq_driver`` and the emulator it starts.

The experiment starts ``daq_emulator`` (paced clock, the parameter files' amplifier and tube behind its
AO channel) and runs ``daq_driver`` in place of ``amplifier`` + ``tube_sim``; the results must match
``--hardware sim`` with the same seeds. ``--hardware daq`` runs the shipped ``daq.yaml``'s 62500 S/s, a
rate the card makes exactly; the simulator twin is given the same rate (:data:`SIM_AT_DAQ_RATE`), so
both run the same rate. The tolerances below are the documented differences (README, "Hardware:
piezo_daq") of the old runs, where the card ran 63011.97 Hz against the simulator's 63000: upper bounds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from piezo_bringup.graph import sample_rate_overrides

#: ``-p`` giving the simulator's every node the rate ``--hardware daq`` runs (config/daq.yaml: 62500 S/s).
DAQ_RATE_HZ = 62500.0
SIM_AT_DAQ_RATE = tuple(arg for node in sorted(sample_rate_overrides(DAQ_RATE_HZ)) if node != "daq_driver"
                        for arg in ("-p", f"{node}.sample_rate_hz:={DAQ_RATE_HZ}"))


@pytest.fixture(scope="module")
def second_domain():
    """A second leased domain id: the ``--hardware sim`` twin of a run goes on beside it, not after it."""
    from piezo_waveform.claim import lease_domain_id

    lease = lease_domain_id(1, 100)
    yield str(lease.domain_id)
    lease.release()


def _command(tmp_path, hardware: str, args, label: str, domain: str) -> list[str]:
    out = tmp_path / (label or hardware)
    return [sys.executable, "-m", "piezo_experiments.cli", *args, "--hardware", hardware, "--domain-id", domain,
            "--out", str(out / "model.yaml" if args[0] == "identify" else out)]


def _result(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def experiment(tmp_path, hardware: str, *args: str, label: str = "", check: bool = True):
    cmd = _command(tmp_path, hardware, args, label, os.environ["ROS_DOMAIN_ID"])
    proc = subprocess.run(cmd, env=dict(os.environ), capture_output=True, text=True, timeout=600)
    return _result(proc) if check else proc


def daq_and_sim(tmp_path, second_domain, *args: str, daq_args: tuple = ()) -> tuple[dict, dict]:
    """The experiment through the driver and through the simulator, at once (two domains; both paced)."""
    runs = [subprocess.Popen(_command(tmp_path, hw, (*args, *extra), hw, domain), env=dict(os.environ),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for hw, extra, domain in (("daq", daq_args, os.environ["ROS_DOMAIN_ID"]),
                                      ("sim", SIM_AT_DAQ_RATE, second_domain))]
    done = []
    for proc in runs:
        out, err = proc.communicate(timeout=600)
        done.append(_result(subprocess.CompletedProcess(proc.args, proc.returncode, out, err)))
    return done[0], done[1]


def params_file(tmp_path, text: str):
    path = tmp_path / "daq_driver.yaml"
    path.write_text(text)
    return str(path)


def test_a_run_through_the_driver_tracks_as_the_simulator_whatever_the_sensor_scaling(tmp_path, second_domain):
    """The driver's sensor scaling (2 um/V, +0.5 um) is the emulated sensor's too: the result does not scale."""
    scaled = params_file(tmp_path, "/**/daq_driver:\n  ros__parameters:\n    sensor_gain_um_per_v: 2.0\n"
                                   "    sensor_offset_um: 0.5\n")
    args = ("run", "--drive", "voltage", "--feedforward", "optimal", "--freq", "100", "--periods", "20")
    daq, sim = daq_and_sim(tmp_path, second_domain, *args, daq_args=("--params", scaled))
    assert daq["hardware"] == "daq" and daq["samples_missing"] == 0 and daq["gaps"]["measured_position"] == 0
    rel = abs(daq["rms_error_percent"] - sim["rms_error_percent"]) / sim["rms_error_percent"]
    print(f"rms error: daq {daq['rms_error_percent']:.4f} %, sim {sim['rms_error_percent']:.4f} % ({rel:.3%} apart)")
    # README: 1.3720 % against 1.3702 %, 0.13 % relative, when the card ran 190 ppm off the simulator's rate
    # (paced and seeded, the run repeats exactly); at one rate they are closer. Twice that allowed; a sensor
    # scaled twice is ~100 % off.
    assert rel < 0.0026
    assert daq["sample_rate_hz"] == sim["sample_rate_hz"] == DAQ_RATE_HZ   # like with like


def test_a_driver_amplifier_other_than_the_simulated_one_is_refused_with_both_values(tmp_path):
    other = params_file(tmp_path, "/**/daq_driver:\n  ros__parameters:\n    output_current_limit_a: 0.05\n")
    proc = experiment(tmp_path, "daq", "run", "--drive", "voltage", "--freq", "100", "--periods", "2",
                      "--params", other, check=False)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "output_current_limit_a: daq_driver has 0.05, amplifier has 0.1" in proc.stderr


@pytest.mark.parametrize("drive,apart,floor", [("voltage", 0.01, 5.0), ("charge", 0.0015, 0.5)])
def test_hysteresis_through_the_driver_is_the_simulators(tmp_path, second_domain, drive, apart, floor):
    args = ("hysteresis", "--drive", drive, "--freq", "10", "--periods", "2")
    daq, sim = daq_and_sim(tmp_path, second_domain, *args)
    width = {k: r["hysteresis_width_percent"] for k, r in (("daq", daq), ("sim", sim))}
    print(f"{drive}: hysteresis width {width}, {abs(width['daq'] - width['sim']):.5f} % of the range apart")
    # README: 0.004 % (voltage) and 0.0005 % (charge) of the range apart (here 0.0033 % and 0.00047 %);
    # 2.5x and 3x the documented difference allowed.
    assert abs(width["daq"] - width["sim"]) < apart
    assert width["daq"] > floor


def test_table3_through_the_driver_gives_the_simulators_cell(tmp_path, second_domain):
    args = ("table3", "--freqs", "75", "--methods", "charge_ff")
    daq, sim = daq_and_sim(tmp_path, second_domain, *args)
    cell = {k: _cell(r["table3"], 75, "charge_ff") for k, r in (("daq", daq), ("sim", sim))}
    rel = abs(cell["daq"] - cell["sim"]) / cell["sim"]
    print(f"table3 75 Hz charge_ff: {cell}, {rel:.3%} apart")
    # README: over the 44 cells the largest difference is 1.23 % relative, the median 0.07 % (this cell: 0.29 %).
    assert rel < 0.0123


def _cell(rows: list, freq_hz: float, method: str) -> float:
    return next(float(r[method]) for r in rows if float(r["f_hz"]) == freq_hz)


def test_ilc_through_the_driver_keeps_the_best_wave_table(tmp_path):
    # 75 Hz at the card's 62500 S/s: 833.33 samples a cycle (no rate a 100 MHz timebase makes exactly gives
    # a whole one: 3 does not divide 1e8), so the learner's period is the whole-sample repeat, 3 cycles.
    r = experiment(tmp_path, "daq", "ilc", "--drive", "voltage", "--freq", "75", "--iterations", "2")
    print(f"ilc: {r['rms_per_iteration']}, final raw {r['final_raw_rms_percent']}, "
          f"repeatable {r['initial_repeatable_rms_percent']} -> {r['final_repeatable_rms_percent']}")
    assert (r["period_samples"], r["cycles_per_period"]) == (2500, 3)
    assert r["iterations"] == 2 and r["gaps"] == {"amplifier_input": 0, "measured_position": 0}
    # Learning keeps the best table (README, "Learning"): the final run replays the iteration with the least
    # repeatable error, and measures it again within 1 % (the sensor noise differs between the two runs).
    learned = [it for it in r["rms_per_iteration"] if "replay_of" not in it]
    best = min(learned, key=lambda it: it["repeatable_rms_percent"])
    assert r["final_table_is_iteration"] == best["iteration"]
    best_pct = best["repeatable_rms_percent"]
    assert abs(r["final_repeatable_rms_percent"] - best_pct) < 0.01 * best_pct


def test_identify_through_the_driver_fits_the_measured_response(tmp_path, second_domain):
    daq, sim = daq_and_sim(tmp_path, second_domain, "identify", "--drive", "voltage", "--period-s", "0.25",
                           "--periods", "3")
    for k, r in (("daq", daq), ("sim", sim)):
        print(f"identify {k}: max |mag err| {r['max_mag_error_db']:.4f} dB, {r['max_phase_error_deg']:.3f} deg, "
              f"gain {r['gain']}")
    # This short excitation (3 periods of 0.25 s) fits to 0.16 dB / 1.2 deg through either path; the driver's
    # path agrees with the simulator's within 0.0008 dB / 0.004 deg here (the card's rate): 0.01 dB / 0.05 deg
    # allowed. The README's 0.08 dB / 0.55 deg is for the default, longer excitation.
    assert abs(daq["max_mag_error_db"] - sim["max_mag_error_db"]) < 0.01
    assert abs(daq["max_phase_error_deg"] - sim["max_phase_error_deg"]) < 0.05
    assert daq["max_mag_error_db"] < 0.25 and daq["max_phase_error_deg"] < 2.0
