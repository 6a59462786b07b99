"""``piezo-experiment ilc`` at 75 Hz where a cycle is not a whole number of samples (62 500 S/s).

The NI card's rates are 1e8 / N: none gives 75 Hz a whole-sample cycle. The trajectory's period is
then its whole-sample repeat (2500 samples = 3 cycles at 62 500 S/s) and the learner learns on it.
The same run at the simulator's 63 000 S/s (840 samples = 1 cycle) is the reference: both must
converge from the optimal inverse to about the same error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from piezo_bringup.graph import sample_rate_overrides

CARD_RATE_HZ = 62500.0
AT_CARD_RATE = tuple(arg for node in sorted(sample_rate_overrides(CARD_RATE_HZ)) if node != "daq_driver"
                     for arg in ("-p", f"{node}.sample_rate_hz:={CARD_RATE_HZ}"))
ITERATIONS = 8


def _ilc(tmp_path, label: str, rate_args: tuple, domain: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "piezo_experiments.cli", "ilc", "--drive", "voltage", "--freq", "75",
           "--iterations", str(ITERATIONS), "--final-periods", "20", *rate_args, "--hardware", "sim",
           "--domain-id", domain, "--out", str(tmp_path / label)]
    return subprocess.Popen(cmd, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_ilc_at_75_hz_learns_on_the_three_cycle_repeat_like_on_one_cycle(tmp_path):
    from piezo_waveform.claim import lease_domain_id

    lease = lease_domain_id(1, 100)
    try:
        procs = {"62500": _ilc(tmp_path, "card_rate", AT_CARD_RATE, os.environ["ROS_DOMAIN_ID"]),
                 "63000": _ilc(tmp_path, "sim_rate", (), str(lease.domain_id))}
        runs = {}
        for key, proc in procs.items():
            out, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, (out + err)[-4000:]
            runs[key] = json.loads(out.strip().splitlines()[-1])
    finally:
        lease.release()
    for key, r in runs.items():
        print(f"ilc 75 Hz at {key} S/s: period {r['period_samples']} samples ({r['cycles_per_period']} cycles); "
              f"repeatable {r['initial_repeatable_rms_percent']:.4f} -> {r['final_repeatable_rms_percent']:.4f} %, "
              f"raw {r['initial_raw_rms_percent']:.4f} -> {r['final_raw_rms_percent']:.4f} %")
    card, sim = runs["62500"], runs["63000"]
    assert (card["period_samples"], card["cycles_per_period"]) == (2500, 3)
    assert (sim["period_samples"], sim["cycles_per_period"]) == (840, 1)
    for r in (card, sim):
        assert r["iterations"] == ITERATIONS and r["gaps"] == {"amplifier_input": 0, "measured_position": 0}
        # Learning removes most of the optimal inverse's repeatable error (voltage drive: hysteresis);
        # measured: 2.89 -> 0.237 % at 62 500 S/s, 2.87 -> 0.230 % at 63 000 S/s (8 updates).
        assert r["final_repeatable_rms_percent"] < 0.2 * r["initial_repeatable_rms_percent"]
    # The same trajectory and plant, 0.8 % apart in rate: the same start, and learning as good on the
    # 3-cycle repeat as on one cycle. Where each update lands depends on when the learner finishes it
    # against the stream, so the learnt error varies from run to run (0.237 / 0.230 % on a quiet
    # machine, 0.273 / 0.208 % with two Table 3 runs beside it): within a factor of 1.6, either way.
    assert abs(card["initial_repeatable_rms_percent"] - sim["initial_repeatable_rms_percent"]) \
        < 0.05 * sim["initial_repeatable_rms_percent"]
    ratio = card["final_repeatable_rms_percent"] / sim["final_repeatable_rms_percent"]
    assert 1 / 1.6 < ratio < 1.6, ratio
