"""The two-host rig's environment rules (pure: no namespaces are made here; test/test_two_hosts.py does)."""

from pathlib import Path

from piezo_bringup.hosts import (
    HARDWARE_NODES,
    PROFILE_ENVS,
    RIG_ENV,
    TwoHostRig,
    command_prefix,
    fastdds_profile,
    graph_environment,
    with_profile,
)


def test_the_shipped_profile_exists_and_is_fast_dds_xml():
    text = Path(fastdds_profile()).read_text()
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in text
    assert "<receiveBufferSize>4194304</receiveBufferSize>" in text


def test_off_a_rig_dds_stays_on_loopback_with_the_profile():
    env = graph_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": "10.0.0.9"}, 42)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and "ROS_STATIC_PEERS" not in env
    assert env["ROS_DOMAIN_ID"] == "42"
    assert all(env[k] == str(fastdds_profile()) for k in PROFILE_ENVS)   # 2.x and 3.x names
    assert command_prefix("tube_sim", env) == []


def test_on_a_rig_the_hardware_side_goes_to_host_b_and_discovery_to_the_link():
    rig = TwoHostRig(owner_pid=4242)
    env = graph_environment(rig.environment({}))
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert env["ROS_STATIC_PEERS"] == "10.77.0.1;10.77.0.2"
    assert env[RIG_ENV].startswith("pz4242a,pz4242b,")
    for node in HARDWARE_NODES:
        assert command_prefix(node, env) == ["ip", "netns", "exec", "pz4242b"]
    for node in ("trajectory_generator", "feedforward", "tracking_monitor", "recorder"):
        assert command_prefix(node, env) == []
    assert len(rig.veth["A"]) <= 15   # Linux interface names


def test_a_profile_you_name_wins_and_empty_means_fast_dds_defaults():
    mine = with_profile({"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"})
    assert all(mine[k] == "/etc/mine.xml" for k in PROFILE_ENVS)
    mine3 = with_profile({"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine3.xml"})
    assert all(mine3[k] == "/etc/mine3.xml" for k in PROFILE_ENVS)
    none = with_profile({"FASTRTPS_DEFAULT_PROFILES_FILE": ""})
    assert not any(k in none for k in PROFILE_ENVS)


def test_the_launcher_refuses_nodes_not_in_the_graph(capsys):
    from piezo_bringup.launcher import EXIT_BAD_ARGUMENTS, main

    assert main(["--nodes", "amplifier,tube_simm"]) == EXIT_BAD_ARGUMENTS
    assert "['tube_simm'] not in this graph" in capsys.readouterr().err
