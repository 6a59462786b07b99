"""The graph description: reader counts from the parameters in force, and refused unknown names.

Each entry point is covered: the Python API with params files, ``piezo-launch -p`` and
``--params-file`` (the launch file's are in test_launch_file.py, the experiments' in
piezo_experiments/test/test_cli_params.py).
"""

from __future__ import annotations

import math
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


def test_launcher_view_adds_the_live_view_with_its_parameters_and_its_readers_are_counted():
    specs, _ = _launcher_graph("--batch", "--view", "-p", "live_view.view_port:=9000")
    plain, _ = _launcher_graph("--batch")
    view = next(s for s in specs if s.name == "live_view")
    assert (view.package, view.executable, view.parameters) == ("piezo_bringup", "live_view", {"view_port": 9000})
    # Its readers of desired_position, drive and measured_position are waited for at start (else one of
    # them could stand in for the feedforward's, the tube's or the monitor's); amplifier_input's are not.
    expected = _waits(plain)
    for node in ("trajectory_generator", "amplifier", "tube_sim"):
        expected[node] += 1
    expected["wait_for_topics"] = ["amplifier_input:1", "drive:2"]     # the generator waits for drive's too
    assert _waits([s for s in specs if s.name != "live_view"]) == expected
    assert "live_view" not in {s.name for s in plain}
    with pytest.raises(ValueError, match="live_view: unknown parameter 'view_prot'"):
        _launcher_graph("--view", "-p", "live_view.view_prot:=9000")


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


def _rates(specs, files) -> dict:
    """``{node: sample_rate_hz}`` in force for every started node that has one."""
    from piezo_bringup.graph import spec_values

    return {s.name: spec_values(s, files)["sample_rate_hz"] for s in specs if "sample_rate_hz" in spec_values(s, files)}


def test_hardware_daq_defaults_to_a_rate_the_card_makes_and_sim_keeps_63000():
    specs, files = _launcher_graph("--hardware", "daq")
    assert files == [str(SHIPPED), str(SHIPPED.parent / "daq.yaml")]
    assert _rates(specs, files) == {"daq_driver": 62500.0, "feedforward": 62500.0, "trajectory_generator": 62500.0}
    specs, files = _launcher_graph("--hardware", "sim")
    assert files == [str(SHIPPED)]
    assert set(_rates(specs, files).values()) == {63000.0} and len(_rates(specs, files)) == 4
    # A user's file comes after daq.yaml and wins over it.
    specs, files = _launcher_graph("--hardware", "daq", "--params-file", str(SHIPPED.parent / "paper.yaml"))
    assert files[:2] == [str(SHIPPED), str(SHIPPED.parent / "daq.yaml")] and len(files) == 3


class _Card:
    """A fake card for piezo_daq.rate_probe: the rate a 100 MHz timebase makes, and who asked."""

    def __init__(self):
        self.asked = []

    def __call__(self, values):
        from piezo_daq.clocks import CardRate

        self.asked.append(values["sample_rate_hz"])
        made = 1e8 / round(1e8 / values["sample_rate_hz"])
        return CardRate(values["sample_rate_hz"], made, 1e8)


def test_card_rate_follow_gives_every_node_the_rate_the_card_makes(tmp_path, monkeypatch, capsys):
    import piezo_daq.rate_probe

    card = _Card()
    monkeypatch.setattr(piezo_daq.rate_probe, "probe_card_rate_of", card)
    at_63k = _file(tmp_path, "/**:\n  ros__parameters:\n    sample_rate_hz: 63000.0\n")
    specs, files = _launcher_graph("--hardware", "daq", "--params-file", str(at_63k), "-p",
                                   "daq_driver.card_rate:=follow")
    assert card.asked == [63000.0]
    assert _rates(specs, files) == dict.fromkeys(("daq_driver", "feedforward", "trajectory_generator"), 1e8 / 1587)
    assert "card_rate follow: the card cannot make sample_rate_hz 63000 Hz: it runs 63011.9723 Hz" in \
        capsys.readouterr().err
    # A rate the card makes, or refuse (the default: the driver refuses a mismatch itself): nothing changes.
    specs, files = _launcher_graph("--hardware", "daq", "-p", "daq_driver.card_rate:=follow")
    assert card.asked == [63000.0, 62500.0] and set(_rates(specs, files).values()) == {62500.0}
    specs, files = _launcher_graph("--hardware", "daq", "--params-file", str(at_63k))
    assert card.asked == [63000.0, 62500.0] and set(_rates(specs, files).values()) == {63000.0}
    # On a host without the driver (--nodes) the card is not asked there.
    _launcher_graph("--hardware", "daq", "--params-file", str(at_63k), "-p", "daq_driver.card_rate:=follow",
                    "--nodes", "feedforward,trajectory_generator")
    assert len(card.asked) == 2


def test_card_rate_follow_with_an_unreachable_card_ends_the_launcher_with_the_reason(tmp_path, capsys):
    status = main(["--hardware", "daq", "-p", "daq_driver.card_rate:=follow", "-p",
                   "daq_driver.grpc_address:=127.0.0.1:9", "-p", "daq_driver.sample_rate_hz:=63000.0"])
    assert status == launcher.EXIT_NODE_FAILED
    assert "cannot ask the card which rate it makes (card_rate): cannot reach an NI gRPC Device Server at " \
           "127.0.0.1:9" in capsys.readouterr().err


def test_where_the_drivers_log_is_not_seen_a_refused_rate_is_said_before_anything_starts():
    from piezo_bringup.card_clock import follow_card_rate
    from piezo_bringup.errors import GraphError

    card = _Card()
    assert follow_card_rate({"card_rate": "refuse", "sample_rate_hz": 63000.0}, card) == ({}, "")
    assert card.asked == []   # piezo-launch: the driver refuses, in front of the user
    with pytest.raises(GraphError, match=r"daq_driver would refuse its configure: the card cannot make sample_rate_hz "
                                         r"63000 Hz: it runs 63011.9723 Hz .* 62500 Hz and 78125 Hz"):
        follow_card_rate({"card_rate": "refuse", "sample_rate_hz": 63000.0}, card, check_refused=True)
    assert follow_card_rate({"card_rate": "refuse", "sample_rate_hz": 62500.0}, card, check_refused=True) == ({}, "")
    assert card.asked == [63000.0, 62500.0]


def _tube(specs) -> dict:
    return next(s for s in specs if s.name == "tube_sim").parameters


def test_the_tube_gets_the_dc_accurate_amplifiers_crossover_from_the_amplifier_in_force(tmp_path):
    from piezo_bringup.offline_chain import node_parameters

    crossover = _tube(positioning_graph("charge_dc_accurate", params_files=[SHIPPED]))["charge_crossover_hz"]
    assert crossover == pytest.approx(1.0 / (2 * math.pi * 10e6 * 15e-9), rel=1e-12)   # 1/(2 pi R_L C_L)
    for mode in ("voltage", "charge"):   # voltage drive and the classic amplifier: the tube's default (0) stands
        assert "charge_crossover_hz" not in _tube(positioning_graph(mode, params_files=[SHIPPED]))
    leaky = _file(tmp_path, "/**/amplifier:\n  ros__parameters:\n    load_resistance_ohm: 20.0e6\n")
    assert _tube(positioning_graph("charge_dc_accurate", params_files=[SHIPPED, leaky]))[
        "charge_crossover_hz"] == pytest.approx(crossover / 2, rel=1e-12)
    # The offline chain resolves the same amplifier, so it simulates the same tube as the graph.
    assert node_parameters([SHIPPED, leaky], "charge_dc_accurate")["tube_sim"]["charge_crossover_hz"] == \
        pytest.approx(crossover / 2, rel=1e-12)
    # An override of the tube's own value wins.
    off = positioning_graph("charge_dc_accurate", overrides={"tube_sim": {"charge_crossover_hz": 0.0}},
                            params_files=[SHIPPED])
    assert _tube(off)["charge_crossover_hz"] == 0.0
