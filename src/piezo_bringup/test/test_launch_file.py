"""positioning.launch.py describes the same graph as the process launcher.

launch/launch_ros are not installable here, so they are replaced by recording stubs: the test
checks which nodes the launch file creates, with which parameters, that each managed node gets its
one bring-up, and that only the first process exit shuts the launch down. The behaviour under the
real ``ros2 launch`` (Ctrl-C exit 0, a manual deactivate that stays) was checked by hand with the
official tools (README, "Running on a real ROS 2 install").
"""

import importlib.util
import os
import sys
import types
from pathlib import Path

import ament_index_python.packages as ament_packages
import pytest
import yaml

SHARE = Path(__file__).resolve().parents[1]
LAUNCH_FILE = SHARE / "launch" / "positioning.launch.py"
SHIPPED = str(SHARE / "config" / "params.yaml")


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _Log:
    """launch.logging's logger: what the launch file warns about goes to ``created['warnings']``."""

    def __init__(self, created):
        self.created = created

    def warning(self, text):
        self.created["warnings"].append(text)


def _stub_modules(monkeypatch):
    created = {"nodes": [], "functions": [], "events": [], "warnings": []}

    class Node(_Recorder):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            created["nodes"].append(self)

    class LifecycleNode(Node):
        pass

    class OpaqueFunction(_Recorder):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            created["functions"].append(self)

    class EmitEvent(_Recorder):
        def __init__(self, event):
            super().__init__(event=event)
            created["events"].append(event)

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {
        "launch": types.SimpleNamespace(events=types.SimpleNamespace(matches_action=lambda node: ("match", node)),
                                        logging=types.SimpleNamespace(get_logger=lambda name: _Log(created)),
                                        LaunchDescription=_Recorder),
        "launch.actions": types.SimpleNamespace(DeclareLaunchArgument=_Recorder, EmitEvent=EmitEvent,
                                                OpaqueFunction=OpaqueFunction, RegisterEventHandler=_Recorder,
                                                Shutdown=_Recorder),
        "launch.event_handlers": types.SimpleNamespace(OnProcessExit=_Recorder, OnShutdown=_Recorder),
        "launch.substitutions": types.SimpleNamespace(LaunchConfiguration=LaunchConfiguration),
        "launch_ros": types.SimpleNamespace(),
        "launch_ros.actions": types.SimpleNamespace(LifecycleNode=LifecycleNode, Node=Node),
        "launch_ros.ros_adapters": types.SimpleNamespace(get_ros_node=lambda context: None),
    }
    # The share directory a real install would have (the source package's: its config/params.yaml).
    monkeypatch.setattr(ament_packages, "get_package_share_directory", lambda p: str(SHARE))
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return created, LifecycleNode


def _load(monkeypatch):
    created, lifecycle_cls = _stub_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("positioning_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, created, lifecycle_cls


def _run_setup(monkeypatch, tmp_path, user_params: str = "", **args):
    """Run the launch file's set-up with these arguments; ``user_params`` is the user's params file's text."""
    module, created, lifecycle_cls = _load(monkeypatch)
    user_file = tmp_path / "p.yaml"
    user_file.write_text(user_params or "/**:\n  ros__parameters:\n    block_size: 1024\n")
    checked = []
    monkeypatch.setattr(module, "_refuse_if_running", lambda context, ns, names: checked.append((ns, names)))
    description = module.generate_launch_description()
    declared = {a.args[0] for a in description.args[0] if a.args}
    assert {"namespace", "params_file", "drive_mode", "feedforward_mode", "hardware", "realtime", "record",
            "nodes", "view"} <= declared
    setup = description.args[0][-1].kwargs["function"]
    created["functions"].clear()
    context = {"namespace": "/piezo_y", "params_file": str(user_file), "drive_mode": "voltage",
               "feedforward_mode": "dc_gain", "hardware": "sim", "realtime": "true", "record": "false", "nodes": "",
               "view": "false", **args}
    created["actions"] = setup(context)
    # The namespace is checked for a running graph before anything starts, for every node of it.
    assert checked == [("/piezo_y", [n.kwargs["name"] for n in created["nodes"]])]
    return created, lifecycle_cls


def _own(node) -> dict:
    """The parameters the launch file wrote for a node (its node-qualified file after the user's)."""
    files = node.kwargs["parameters"]
    # The shipped defaults, the user's file, the graph's own node-qualified values: in that order.
    assert files[0] == SHIPPED and Path(files[1]).name == "p.yaml" and len(files) == 3
    data = yaml.safe_load(Path(files[2]).read_text())
    return data[f"/piezo_y/{node.kwargs['name']}"]["ros__parameters"]


@pytest.mark.parametrize("drive_mode,ff_mode", [("voltage", "dc_gain"), ("charge_dc_accurate", "optimal_inverse")])
def test_launch_file_starts_the_graph(monkeypatch, tmp_path, drive_mode, ff_mode):
    created, lifecycle_cls = _run_setup(monkeypatch, tmp_path, drive_mode=drive_mode, feedforward_mode=ff_mode)
    nodes = {n.kwargs["executable"]: n for n in created["nodes"]}
    assert set(nodes) == {"trajectory_generator", "feedforward", "amplifier", "tube_sim", "tracking_monitor"}
    assert {e for e, n in nodes.items() if isinstance(n, lifecycle_cls)} == {"amplifier", "tube_sim"}
    for n in nodes.values():
        assert n.kwargs["namespace"] == "/piezo_y"
    assert _own(nodes["amplifier"])["drive_mode"] == drive_mode
    assert _own(nodes["feedforward"])["mode"] == ff_mode
    # realtime:=true reaches both ends, and the hardware side waits only for the readers that exist.
    assert _own(nodes["trajectory_generator"])["realtime"] is True and _own(nodes["tube_sim"])["realtime"] is True
    assert _own(nodes["tube_sim"])["wait_for_subscribers"] == 1   # the monitor; no flow control in real time
    # One bring-up (configure, then activate once) for each managed node, and no transition events.
    bring_ups = [f for f in created["functions"] if f.kwargs["function"].__name__ == "_start_bring_up"]
    assert sorted(f.kwargs["args"][0].kwargs["executable"] for f in bring_ups) == ["amplifier", "tube_sim"]
    assert created["events"] == []
    # The first process exit shuts the launch down; later ones (and any during a shutdown) do not.
    handlers = [a.args[0].kwargs for a in created["actions"] if a.args and hasattr(a.args[0], "kwargs")]
    on_exit = next(h["on_exit"] for h in handlers if "on_exit" in h)
    # The per-node files live in a directory named after this launch process (removed at its exit).
    files = created["nodes"][0].kwargs["parameters"]
    assert Path(files[-1]).parent.name.startswith(f"piezo_launch_{os.getpid()}_")
    event = types.SimpleNamespace(process_name="tube_sim-1", returncode=-9)
    running, stopping = types.SimpleNamespace(is_shutdown=False), types.SimpleNamespace(is_shutdown=True)
    assert on_exit(event, stopping) is None
    first = on_exit(event, running)
    assert "tube_sim-1 exited with code -9" in first.kwargs["reason"]
    assert on_exit(event, running) is None


def test_launch_file_external_hardware_leaves_the_emulators_out(monkeypatch, tmp_path):
    created, _ = _run_setup(monkeypatch, tmp_path, hardware="external", realtime="false")
    nodes = {n.kwargs["executable"]: n for n in created["nodes"]}
    assert set(nodes) == {"trajectory_generator", "feedforward", "tracking_monitor"}
    gen = _own(nodes["trajectory_generator"])
    assert gen["wait_for_topics"] == ["amplifier_input:1"] and gen["realtime"] is False
    assert [f for f in created["functions"] if f.kwargs["function"].__name__ == "_start_bring_up"] == []


def test_view_true_adds_the_live_view_and_its_readers_are_counted(monkeypatch, tmp_path):
    without, _ = _run_setup(monkeypatch, tmp_path, hardware="sim")
    created, _ = _run_setup(monkeypatch, tmp_path, hardware="sim", view="true")
    nodes = {n.kwargs["executable"]: n for n in created["nodes"]}
    assert set(nodes) - {n.kwargs["executable"] for n in without["nodes"]} == {"live_view"}
    assert nodes["live_view"].kwargs["package"] == "piezo_bringup"
    # started before the generator, like every reader; the producers of what it reads (desired_position,
    # drive, measured_position) count it at start, the feedforward (amplifier_input) does not
    order = [n.kwargs["executable"] for n in created["nodes"]]
    assert order.index("live_view") < order.index("trajectory_generator")
    for name, more in (("trajectory_generator", 1), ("feedforward", 0), ("amplifier", 1), ("tube_sim", 1)):
        before = _own(next(n for n in without["nodes"] if n.kwargs["executable"] == name))
        assert _own(nodes[name])["wait_for_subscribers"] == before["wait_for_subscribers"] + more, name


def test_launch_file_starts_only_the_nodes_asked_for_with_the_whole_graphs_counts(monkeypatch, tmp_path):
    # Host B of two: the hardware side only; its waits count the readers on the other host too.
    created, _ = _run_setup(monkeypatch, tmp_path, nodes="amplifier,tube_sim", record="true")
    nodes = {n.kwargs["executable"]: n for n in created["nodes"]}
    assert set(nodes) == {"amplifier", "tube_sim"}
    assert _own(nodes["amplifier"])["wait_for_subscribers"] == 2   # tube_sim here, the recorder on host A
    with pytest.raises(RuntimeError, match="'tube_simm'"):
        _run_setup(monkeypatch, tmp_path, nodes="tube_simm")
    # Every node still gets the shipped Fast DDS profile (unless the environment names one).
    env = nodes["tube_sim"].kwargs["additional_env"]
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_hosts.xml")


def test_launch_refuses_over_a_graph_this_machine_runs(monkeypatch):
    from piezo_waveform.claim import NodeClaim

    module, _, _ = _load(monkeypatch)
    ros_node = types.SimpleNamespace(context=types.SimpleNamespace(get_domain_id=lambda: 97))
    monkeypatch.setattr(module, "get_ros_node", lambda context: ros_node)
    monkeypatch.setattr(module, "find_running", lambda *a, **k: pytest.fail("the claim must answer first"))
    claim = NodeClaim(97, "/piezo_launch_test/amplifier")
    assert claim.acquire() is None
    try:
        with pytest.raises(RuntimeError, match=r"already runs in /piezo_launch_test .*: /piezo_launch_test/amplifier"):
            module._refuse_if_running({}, "/piezo_launch_test", ["tube_sim", "amplifier"])
    finally:
        claim.release()
    monkeypatch.setattr(module, "find_running", lambda *a, **k: [])
    module._refuse_if_running({}, "/piezo_launch_test", ["tube_sim", "amplifier"])   # free now: no error


def test_launch_file_counts_follow_the_users_params_file(monkeypatch, tmp_path):
    # A recorder limited to measured_position: nobody waits for it on amplifier_input or drive.
    only_measured = "/**/recorder:\n  ros__parameters:\n    topics: [measured_position]\n"
    created, _ = _run_setup(monkeypatch, tmp_path, user_params=only_measured, record="true", realtime="false")
    nodes = {n.kwargs["executable"]: n for n in created["nodes"]}
    assert _own(nodes["amplifier"])["wait_for_subscribers"] == 1
    assert _own(nodes["feedforward"])["wait_for_subscribers"] == 1
    assert _own(nodes["tube_sim"])["wait_for_subscribers"] == 3   # monitor, flow control, recorder
    assert _own(nodes["trajectory_generator"])["wait_for_topics"] == ["amplifier_input:1", "drive:1"]


@pytest.mark.parametrize("text,named", [
    ("/**/tube_simm:\n  ros__parameters:\n    seed: 3\n", "unknown node 'tube_simm' (did you mean 'tube_sim'?)"),
    ("/**/daq_driver:\n  ros__parameters:\n    bogus_param: 1\n", "unknown parameter 'bogus_param'"),
])
def test_launch_file_refuses_unknown_names_in_the_users_params_file(monkeypatch, tmp_path, text, named):
    with pytest.raises(ValueError, match="valid: ") as err:
        _run_setup(monkeypatch, tmp_path, user_params=text)
    assert named in str(err.value)


def _card(made_of):
    """A fake piezo_daq.rate_probe.probe_card_rate_of: ``made_of(requested)`` on a 100 MHz timebase."""
    from piezo_daq.clocks import CardRate

    return lambda values: CardRate(values["sample_rate_hz"], made_of(values["sample_rate_hz"]), 1e8)


def test_launch_file_hardware_daq_runs_a_rate_the_card_makes_or_follows_the_card(monkeypatch, tmp_path):
    import piezo_daq.rate_probe

    def rates(created) -> dict:
        from piezo_model.parameters import resolve

        out = {}
        for n in created["nodes"]:
            values = resolve(n.kwargs["name"], "/piezo_y", n.kwargs["parameters"])
            if "sample_rate_hz" in values:
                out[n.kwargs["name"]] = values["sample_rate_hz"]
        return out

    created, _ = _run_setup(monkeypatch, tmp_path, hardware="daq")
    files = created["nodes"][0].kwargs["parameters"]
    assert files[:3] == [SHIPPED, str(SHARE / "config" / "daq.yaml"), str(tmp_path / "p.yaml")]
    assert rates(created) == dict.fromkeys(("daq_driver", "feedforward", "trajectory_generator"), 62500.0)
    # card_rate follow with the graph at 63000 Hz: the card (here a fake) is asked, every node gets its rate.
    monkeypatch.setattr(piezo_daq.rate_probe, "probe_card_rate_of", _card(lambda r: 1e8 / round(1e8 / r)))
    follow = "/**:\n  ros__parameters:\n    sample_rate_hz: 63000.0\n/**/daq_driver:\n  ros__parameters:\n" \
             "    card_rate: follow\n"
    created, _ = _run_setup(monkeypatch, tmp_path, user_params=follow, hardware="daq")
    assert rates(created) == dict.fromkeys(("daq_driver", "feedforward", "trajectory_generator"), 1e8 / 1587)
    assert len(created["warnings"]) == 1 and "it runs 63011.9723 Hz" in created["warnings"][0]
