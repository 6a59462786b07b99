"""The graph computes exactly what its cores compute: nodes add transport, not numbers.

A run through the five node processes (recorded, analysed from the bag) equals, bit for
bit, the same cores chained block by block in-process (piezo_bringup.offline_chain).
"""

import os

import numpy as np
from piezo_bringup.bagio import load_waveforms
from piezo_bringup.graph import default_params_file
from piezo_bringup.graph_run import GraphSession
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_experiments.common import DRIVE, FEEDFORWARD
from piezo_experiments.runner import RunConfig, graph_overrides, run_experiment


def test_graph_equals_offline_chain_sample_for_sample(tmp_path):
    paper = default_params_file().parent / "paper.yaml"
    session = GraphSession(int(os.environ["ROS_DOMAIN_ID"]))
    cfg = RunConfig(drive="charge", feedforward="optimal", frequency_hz=75.0, periods=3,
                    params_files=[paper], bag_dir=tmp_path / "bag")
    try:
        result = run_experiment(cfg, session, log_dir=tmp_path / "logs")
    finally:
        session.close()
    graph = {k.rsplit("/", 1)[-1]: v for k, v in load_waveforms(tmp_path / "bag").items()}
    params = node_parameters([default_params_file(), paper], DRIVE[cfg.drive], FEEDFORWARD[cfg.feedforward],
                             graph_overrides(cfg, 63000.0, 1024))
    n = len(graph["desired_position"].samples)
    offline = simulate(params, n)
    for topic in ("desired_position", "amplifier_input", "drive", "measured_position"):
        got = graph[topic].samples
        assert graph[topic].first_sample == 0 and not graph[topic].gaps, topic
        # The recorder stops when the analysis has what it needs: the bag may hold fewer blocks
        # of the downstream streams than the chain computes; both must cover the measured periods.
        m = min(len(got), len(offline[topic]))
        assert m >= result["period_samples"] * (cfg.discard_periods + cfg.measured_periods), (topic, m)
        assert np.array_equal(got[:m], offline[topic][:m]), (topic, np.max(np.abs(got[:m] - offline[topic][:m])))
    # And the run's statistic is computed from those samples (a sanity bound on the numbers).
    assert 0.3 < result["rms_error_percent"] < 3.0
