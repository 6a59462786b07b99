"""A recorder given its own topic list, in a params file: the graph starts, runs and finishes.

Before the counts came from the parameters in force, the amplifier, feedforward and generator
waited for a recorder that never subscribes to their topics, and nothing started.
"""

from __future__ import annotations

import os
import signal

from piezo_bringup.bagio import load_waveforms
from piezo_bringup.graph import default_params_file, positioning_graph
from piezo_bringup.processes import GraphProcesses

from piezo_msgs.msg import Waveform

BLOCK = 1024
N_BLOCKS = 24
START_S = 90.0   # generous: a loaded 2-core machine starts five node processes slowly


def test_a_recorder_of_measured_position_only_does_not_hold_the_graph(test_node, tmp_path):
    bag = tmp_path / "bag"
    mine = tmp_path / "mine.yaml"
    mine.write_text(f"/**/recorder:\n  ros__parameters:\n    topics: [measured_position]\n    output: '{bag}'\n")
    files = [default_params_file(), mine]
    specs = positioning_graph(with_recorder=True, params_files=files, extra_subscribers={"measured_position": 1},
                              overrides={"trajectory_generator": {"duration_s": N_BLOCKS * BLOCK / 63000.0}})
    measured = test_node.collect(Waveform, "measured_position")
    end = N_BLOCKS * BLOCK
    with GraphProcesses(specs, "/piezo", files, env=dict(os.environ), log_dir=tmp_path) as procs:
        procs.start(test_node.lifecycle())
        reached = test_node.spin_until(lambda: any(m.first_sample + len(m.samples) >= end for m in measured),
                                       START_S, procs)
        assert reached, f"{len(measured)} measured blocks after {START_S} s: the graph did not run"
        # Ctrl-C the recorder: it writes what its subscription holds and closes the bag.
        os.killpg(procs.procs["recorder"].pid, signal.SIGINT)
        assert test_node.spin_until(lambda: procs.procs["recorder"].poll() is not None, 30.0)
    series = load_waveforms(bag)
    assert sorted(series) == ["/piezo/measured_position"]
    s = series["/piezo/measured_position"]
    assert s.first_sample == 0 and s.gaps == [] and s.end_sample >= end, (s.first_sample, s.gaps, s.end_sample)
