"""The graph computes exactly what its cores compute: nodes add transport, not numbers.

A run through the five node processes (recorded, analysed from the bag) equals, bit for
bit, the same cores chained block by block in-process (piezo_bringup.offline_chain).
"""

import os

import numpy as np
from piezo_bringup.bagio import load_waveforms
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import ChainParams, simulate
from piezo_bringup.runner import GraphSession, RunConfig, run_experiment
from piezo_feedforward.trajectories import make_trajectory


def test_graph_equals_offline_chain_sample_for_sample(tmp_path):
    paper = default_params_file().parent / "paper.yaml"
    session = GraphSession(int(os.environ["ROS_DOMAIN_ID"]))
    try:
        cfg = RunConfig(drive="charge", feedforward="optimal", frequency_hz=75.0, periods=3,
                        params_files=[paper], bag_dir=tmp_path / "bag")
        result = run_experiment(cfg, session, log_dir=tmp_path / "logs")
    finally:
        session.close()
    graph = {k.rsplit("/", 1)[-1]: v for k, v in load_waveforms(tmp_path / "bag").items()}
    params = ChainParams.from_params_files([default_params_file(), paper], drive_mode="charge_dc_accurate",
                                           mode="optimal_inverse")
    n = len(graph["desired_position"].samples)
    offline = simulate(params, make_trajectory("triangle", frequency_hz=75.0, sample_rate_hz=63000.0), n)
    for topic in ("desired_position", "amplifier_input", "drive", "measured_position"):
        got = graph[topic].samples
        assert graph[topic].first_sample == 0 and not graph[topic].gaps, topic
        assert len(got) == len(offline[topic]), topic
        assert np.array_equal(got, offline[topic]), (topic, np.max(np.abs(got - offline[topic])))
    # And the run's statistic is computed from those samples (a sanity bound on the numbers).
    assert 0.3 < result["rms_error_percent"] < 3.0
