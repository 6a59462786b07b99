"""``piezo-experiment`` with a loss injected: blocks of measured_position dropped from every run it analyses.

Usage: ``python lossy_experiment.py SUBCOMMAND ARGS...``. Every experiment reads its recorded run
through :mod:`piezo_bringup.analysis`, so replacing the bag loader there drops the same samples for
all of them, as a recorder or transport that lost ``DROP_SAMPLES`` samples at ``DROP_FIRST`` would.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
from piezo_experiments.cli import main

from piezo_bringup import analysis

DROP_FIRST = 20480     # sample index of the first lost sample (block 20 of 1024)
DROP_SAMPLES = 4096    # four blocks


def _with_loss(load):
    def load_with_loss(*args, **kwargs):
        out = {}
        for name, s in load(*args, **kwargs).items():
            if name.rsplit("/", 1)[-1] == "measured_position":
                samples = s.samples.copy()
                a = DROP_FIRST - s.first_sample
                samples[a:a + DROP_SAMPLES] = np.nan
                s = dataclasses.replace(s, samples=samples, n_blocks=s.n_blocks - DROP_SAMPLES // 1024,
                                        gaps=sorted([*s.gaps, (DROP_FIRST, DROP_SAMPLES)]))
            out[name] = s
        return out
    return load_with_loss


if __name__ == "__main__":
    analysis.load_waveforms = _with_loss(analysis.load_waveforms)
    sys.exit(main(sys.argv[1:]))
