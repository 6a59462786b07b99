"""positioning.launch.py describes the same graph as the process launcher.

launch/launch_ros are not installable here, so they are replaced by recording stubs:
the test checks which nodes the launch file creates, with which parameters, and that
the managed nodes get configure/activate transitions.
"""

import importlib.util
import sys
import types
from pathlib import Path

import pytest

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "launch" / "positioning.launch.py"


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_modules(monkeypatch):
    created = {"nodes": [], "events": []}

    class Node(_Recorder):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            created["nodes"].append(self)

    class LifecycleNode(Node):
        pass

    class EmitEvent(_Recorder):
        def __init__(self, event):
            super().__init__(event=event)
            created["events"].append(event)

    class LaunchConfiguration:
        values = {}

        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {
        "launch": types.SimpleNamespace(events=types.SimpleNamespace(matches_action=lambda node: ("match", node))),
        "launch.actions": types.SimpleNamespace(DeclareLaunchArgument=_Recorder, EmitEvent=EmitEvent,
                                                OpaqueFunction=_Recorder, RegisterEventHandler=_Recorder,
                                                Shutdown=_Recorder),
        "launch.event_handlers": types.SimpleNamespace(OnProcessExit=_Recorder),
        "launch.substitutions": types.SimpleNamespace(LaunchConfiguration=LaunchConfiguration),
        "launch_ros.actions": types.SimpleNamespace(LifecycleNode=LifecycleNode, Node=Node),
        "launch_ros.event_handlers": types.SimpleNamespace(OnStateTransition=_Recorder),
        "launch_ros.events.lifecycle": types.SimpleNamespace(ChangeState=_Recorder),
        "ament_index_python.packages": types.SimpleNamespace(get_package_share_directory=lambda p: f"/share/{p}"),
    }
    mods["launch"].LaunchDescription = _Recorder
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.setitem(sys.modules, "launch_ros", types.SimpleNamespace())
    monkeypatch.setitem(sys.modules, "launch_ros.events", types.SimpleNamespace())
    return created, LifecycleNode


@pytest.mark.parametrize("drive_mode,ff_mode", [("voltage", "dc_gain"), ("charge_dc_accurate", "optimal_inverse")])
def test_launch_file_starts_the_graph(monkeypatch, drive_mode, ff_mode):
    created, lifecycle_cls = _stub_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("positioning_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = {a.args[0] for a in description.args[0] if a.args}
    assert {"namespace", "params_file", "drive_mode", "feedforward_mode", "record"} <= declared
    setup = description.args[0][-1].kwargs["function"]
    context = {"namespace": "/piezo_y", "params_file": "/tmp/p.yaml", "drive_mode": drive_mode,
               "feedforward_mode": ff_mode, "record": "false"}
    setup(context)
    nodes = {n.kwargs["executable"]: n for n in created["nodes"]}
    assert set(nodes) == {"trajectory_generator", "feedforward", "amplifier", "tube_sim", "tracking_monitor"}
    assert {e for e, n in nodes.items() if isinstance(n, lifecycle_cls)} == {"amplifier", "tube_sim"}
    for n in nodes.values():
        assert n.kwargs["namespace"] == "/piezo_y"
        assert n.kwargs["parameters"][0] == "/tmp/p.yaml"
    assert nodes["amplifier"].kwargs["parameters"][1]["drive_mode"] == drive_mode
    assert nodes["feedforward"].kwargs["parameters"][1]["mode"] == ff_mode
    # Each managed node: configure emitted at start, activate from its on-inactive handler.
    from lifecycle_msgs.msg import Transition

    pairs = sorted((e.kwargs["lifecycle_node_matcher"][1].kwargs["executable"], e.kwargs["transition_id"])
                   for e in created["events"])
    expected = [(node, t) for node in ("amplifier", "tube_sim")
                for t in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE)]
    assert pairs == sorted(expected)
