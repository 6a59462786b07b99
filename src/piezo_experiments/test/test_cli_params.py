"""``piezo-experiment -p``: values reach the nodes as a parameter file and set the counts; unknown names are refused."""

from __future__ import annotations

import pytest
from piezo_bringup.graph import default_params_file, positioning_graph
from piezo_experiments.common import node_params, run_params

from piezo_experiments import cli, run_demo


def _args(*argv):
    return cli.build_parser().parse_args(["run", *argv])


def test_p_values_win_over_params_and_set_the_reader_counts():
    files = run_params(_args("--params", "paper.yaml", "-p", "tube_sim.sensor_noise_rms:=0.05",
                             "-p", "trajectory_generator.max_blocks_ahead:=0"))
    assert [f.name for f in files][0] == "paper.yaml" and len(files) == 2
    assert node_params("tube_sim", files)["sensor_noise_rms"] == 0.05       # paper.yaml says 0.03
    # The same files as the runner gives the graph: no flow control, so tube_sim waits for the monitor only.
    specs = {s.name: s.parameters for s in positioning_graph(params_files=[default_params_file(), *files])}
    assert specs["tube_sim"]["wait_for_subscribers"] == 1
    plain = {s.name: s.parameters for s in positioning_graph(params_files=[default_params_file()])}
    assert plain["tube_sim"]["wait_for_subscribers"] == 2
    # Same -p, same file: a resumed table3 sees the same configuration.
    assert run_params(_args("-p", "tube_sim.seed:=4")) == run_params(_args("-p", "tube_sim.seed:=4"))


@pytest.mark.parametrize("item,named", [
    ("tube_simm.seed:=3", "unknown node 'tube_simm' (did you mean 'tube_sim'?)"),
    ("daq_driver.bogus_param:=1", "daq_driver: unknown parameter 'bogus_param'"),
    ("tube_sim.seed:=-4", "seed = -4 is outside"),
    ("seed:=3", "bad override 'seed:=3'"),
])
def test_p_with_an_unknown_name_or_bad_value_is_refused_before_any_run(item, named, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(run_demo, "GraphSession", lambda *a, **k: pytest.fail("a graph session was opened"))
    with pytest.raises(SystemExit) as stop:
        cli.main(["run", "--out", str(tmp_path), "-p", item])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert named in err and ("valid: " in err or "outside" in err or "expected" in err), err


def test_hardware_daq_runs_at_a_rate_the_card_makes_unless_the_users_files_say_otherwise(tmp_path):
    daq = run_params(_args("--hardware", "daq", "--params", "paper.yaml"))
    assert [f.name for f in daq] == ["daq.yaml", "paper.yaml"]
    assert node_params("trajectory_generator", daq)["sample_rate_hz"] == 62500.0
    assert node_params("daq_driver", daq)["sample_rate_hz"] == 62500.0
    sim = run_params(_args("--hardware", "sim", "--params", "paper.yaml"))
    assert [f.name for f in sim] == ["paper.yaml"] and node_params("trajectory_generator", sim)["sample_rate_hz"] == \
        63000.0
    mine = tmp_path / "mine.yaml"
    mine.write_text("/**:\n  ros__parameters:\n    sample_rate_hz: 63000.0\n")
    assert node_params("feedforward", run_params(_args("--hardware", "daq", "--params", str(mine))))[
        "sample_rate_hz"] == 63000.0
