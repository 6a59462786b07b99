"""The graph description: reader counts from the parameters in force, and refused unknown names.

Each entry point is covered: the Python API with params files, ``piezo-launch -p`` and
``--params-file`` (the launch file's are in test_launch_file.py, the experiments' in
piezo_experiments/test/test_cli_params.py).
"""

from __future__ import annotations

import subprocess
import sys

import pytest
from piezo_bringup.graph import check_params_files, default_params_file, positioning_graph
from piezo_bringup.launcher import EXIT_BAD_ARGUMENTS, build_parser, graph_from_arguments, main

from piezo_bringup import launcher

SHIPPED = default_params_file()
ONLY_MEASURED = "/**/recorder:\n  ros__parameters:\n    topics: [measured_position]\n"


def _waits(specs) -> dict:
    """``{node: wait_for_subscribers}`` and the generator's ``wait_for_topics``."""
    got = {s.name: s.parameters.get("wait_for_subscribers") for s in specs}
    got["wait_for_topics"] = next(s for s in specs if s.name == "trajectory_generator").parameters["wait_for_topics"]
    return got


# The recorder reads measured_position only: nobody else waits for it.
ONLY_MEASURED_WAITS = {"tube_sim": 3, "amplifier": 1, "feedforward": 1, "tracking_monitor": None, "recorder": None,
                       "trajectory_generator": 2, "wait_for_topics": ["amplifier_input:1", "drive:1"]}


def _file(tmp_path, text: str, name: str = "mine.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_recorder_topics_from_a_params_file_set_the_counts(tmp_path):
    specs = positioning_graph(with_recorder=True, params_files=[SHIPPED, _file(tmp_path, ONLY_MEASURED)])
    assert _waits(specs) == ONLY_MEASURED_WAITS
    # Absolute names in the graph's namespace are the same topics; another namespace's are no reader.
    other = _file(tmp_path, "/**/recorder:\n  ros__parameters:\n    topics: [/piezo/measured_position, /x/drive]\n")
    assert _waits(positioning_graph(with_recorder=True, params_files=[SHIPPED, other])) == ONLY_MEASURED_WAITS


def test_flow_control_switched_off_in_a_params_file_is_not_waited_for(tmp_path):
    off = _file(tmp_path, "/**/trajectory_generator:\n  ros__parameters:\n    max_blocks_ahead: 0\n")
    assert _waits(positioning_graph(params_files=[SHIPPED]))["tube_sim"] == 2         # monitor, flow control
    assert _waits(positioning_graph(params_files=[SHIPPED, off]))["tube_sim"] == 1    # monitor


def _launcher_graph(*argv):
    return graph_from_arguments(build_parser().parse_args(list(argv)))


def test_launcher_counts_follow_p_and_params_files(tmp_path):
    specs, files = _launcher_graph("--record", "--batch", "-p", "recorder.topics:=[measured_position]")
    assert _waits(specs) == ONLY_MEASURED_WAITS and files == [str(SHIPPED)]
    mine = _file(tmp_path, ONLY_MEASURED)
    specs, files = _launcher_graph("--record", "--batch", "--params-file", str(mine))
    assert _waits(specs) == ONLY_MEASURED_WAITS and files == [str(SHIPPED), str(mine)]
    # Without a topic list the recorder reads every waveform topic, and each producer waits for it.
    specs, _ = _launcher_graph("--record", "--batch")
    assert _waits(specs)["amplifier"] == 2 and _waits(specs)["wait_for_topics"] == ["amplifier_input:2", "drive:2"]


@pytest.mark.parametrize("overrides,named", [
    ({"tube_simm": {"seed": 1}}, ["unknown node 'tube_simm' (did you mean 'tube_sim'?)", "tracking_monitor"]),
    ({"daq_driver": {"bogus_param": 1}}, ["daq_driver: unknown parameter 'bogus_param'", "ao_channel"]),
    ({"tube_sim": {"sead": 1}}, ["tube_sim: unknown parameter 'sead' (did you mean 'seed'?)", "sensor_noise_rms"]),
])
def test_unknown_nodes_and_parameters_are_refused_naming_the_valid_ones(overrides, named):
    with pytest.raises(ValueError) as err:
        positioning_graph(overrides=overrides, hardware="daq")
    for text in named:
        assert text in str(err.value)


def test_launcher_refuses_unknown_names_in_p_and_in_params_files(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(launcher, "run_graph", lambda *a, **k: pytest.fail("the launcher started the graph"))
    assert main(["-p", "tube_simm.seed:=3"]) == EXIT_BAD_ARGUMENTS
    assert "unknown node 'tube_simm' (did you mean 'tube_sim'?)" in capsys.readouterr().err
    bad_node = _file(tmp_path, "/**/tube_simm:\n  ros__parameters:\n    seed: 3\n", "node.yaml")
    assert main(["--params-file", str(bad_node)]) == EXIT_BAD_ARGUMENTS
    err = capsys.readouterr().err
    assert f"{bad_node}: section '/**/tube_simm': unknown node 'tube_simm'" in err and "trajectory_generator" in err
    bad_param = _file(tmp_path, "/**:\n  ros__parameters:\n    sample_rate: 1.0\n", "param.yaml")
    assert main(["--params-file", str(bad_param)]) == EXIT_BAD_ARGUMENTS
    assert "section '/**': unknown parameter 'sample_rate' (did you mean 'sample_rate_hz'?)" in capsys.readouterr().err


def test_a_fresh_launcher_refuses_an_unknown_daq_driver_parameter():
    # In a fresh interpreter nothing has imported piezo_daq yet: its table must be there all the same.
    out = subprocess.run([sys.executable, "-m", "piezo_bringup.launcher", "--hardware", "daq",
                          "-p", "daq_driver.bogus_param:=1"], capture_output=True, text=True, timeout=60)
    assert out.returncode == EXIT_BAD_ARGUMENTS, out.stdout + out.stderr
    assert "daq_driver: unknown parameter 'bogus_param'" in out.stderr and "grpc_address" in out.stderr


def test_every_shipped_params_file_passes_the_check():
    shipped = sorted(SHIPPED.parent.glob("*.yaml"))
    assert len(shipped) >= 4
    check_params_files(shipped)   # raises on an unknown name
