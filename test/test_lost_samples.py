"""An experiment on a run that lost samples ends with a message naming the loss, never a traceback.

The loss is injected where every experiment reads its run (lossy_experiment.py): four blocks of
measured_position, inside the analysed window. ``identify`` used to die in frf.periodic_frf with
``ValueError: u and y must be ...``; ``run`` reported numbers over the remaining samples.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from lossy_experiment import DROP_FIRST, DROP_SAMPLES

WRAPPER = Path(__file__).resolve().parent / "lossy_experiment.py"

COMMANDS = {
    # 50 Hz: 15 settling periods of 1260 samples, then 18900..25200 analysed.
    "run": ["run", "--drive", "voltage", "--feedforward", "dc", "--freq", "50", "--periods", "5"],
    # 0.1 s periods of 6300 samples: 2 discarded, then 12600..31500 analysed.
    "identify": ["identify", "--period-s", "0.1", "--periods", "3", "--lines", "20", "--f-min", "20",
                 "--f-max", "2000"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_experiment_on_a_run_that_lost_samples_says_what_was_lost(command, tmp_path):
    out_arg = str(tmp_path / ("model.yaml" if command == "identify" else "out"))
    proc = subprocess.run([sys.executable, str(WRAPPER), *COMMANDS[command], "--out", out_arg],
                          env=dict(os.environ), capture_output=True, text=True, timeout=600)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert "the run lost samples in the analysed window" in proc.stderr, text[-3000:]
    assert f"measured_position: {DROP_SAMPLES} samples" in proc.stderr, text[-3000:]
    assert f"missing at {DROP_FIRST}..{DROP_FIRST + DROP_SAMPLES}" in proc.stderr, text[-3000:]
