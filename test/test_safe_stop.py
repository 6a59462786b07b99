"""A safe stop whatever stops the graph: the amplifier's last drive is a ramp to zero.

On real hardware a process that dies leaves the amplifier at its last value, so every way of
stopping the graph must end with the drive at 0: Ctrl-C once or twice, SIGTERM, a node that dies
(the tube simulator, or the feedforward upstream of the amplifier: the launcher stops the rest),
the launcher itself SIGKILLed (its nodes get SIGINT from the kernel and stop by themselves), and
the amplifier's own SIGINT. Each case checks the last drive sample is exactly 0, reached along the
raised cosine over ``stop_ramp_s`` from the last sample sent (no step: a step rings the tube's
212 Hz mode), within the slew limit on the way, with no traceback and no process or temporary
directory left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from fault_helpers import SLEW_V_PER_SAMPLE, alive, cmdline, descendants, drive_of
from graph_helpers import graph, start_executable, stop_process, waveform
from piezo_bringup.launcher import TMP_PREFIX, remove_stale_temp_dirs, resolve_executable
from piezo_model.parameters import defaults
from piezo_waveform.ros_glue import waveform_qos

from piezo_msgs.msg import Waveform

NS = "/piezo_stop"
START_S = 60.0
#: The amplifier's stop ramp at the shipped parameters: 50 ms at 63 kS/s (the slew limit needs far fewer).
STOP_RAMP_SAMPLES = round(defaults("amplifier")["stop_ramp_s"] * 63000.0)
#: The running drive of the +-2 um 10 Hz triangle moves up to 0.108 V per sample; a step to 0 from it
#: (the ramp at the slew limit this replaced) was up to 133 V.
MAX_STOP_STEP_V = 0.12


def start_launcher(log):
    exe = resolve_executable("piezo_bringup", "launcher")
    cmd = [str(exe), "--namespace", NS, "-p", "trajectory_generator.duration_s:=0.0",
           "-p", "tube_sim.hysteresis_enabled:=false", "-p", "trajectory_generator.amplitude_um:=2.0"]
    # Its own session, as a terminal's foreground job: a Ctrl-C goes to the whole process group.
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, env=dict(os.environ))


def node_pids(launcher) -> dict[str, int]:
    out = {}
    for pid in descendants(launcher.pid):
        for name in ("tube_sim", "amplifier", "feedforward", "tracking_monitor", "trajectory_generator"):
            if f"__node:={name} " in cmdline(pid) + " ":
                out[name] = pid
    return out


def assert_gone(pids) -> None:
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    assert not [p for p in pids if alive(p)], {p: cmdline(p) for p in pids if alive(p)}


def assert_ramped_to_zero(drive) -> None:
    u = drive_of(drive)
    assert len(u) > 10 * 1024 and np.ptp(u) > 50.0, "the drive never moved"   # not vacuous
    assert u[-1] == 0.0, f"last drive sample {u[-1]} V (last block at {drive[-1].first_sample})"
    assert np.max(np.abs(np.diff(u))) <= SLEW_V_PER_SAMPLE * (1 + 1e-9)
    # The stop: a raised cosine from the last sample sent before it, and no step on the way in.
    n = STOP_RAMP_SAMPLES
    y0 = u[-n - 1]
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(u[-n:], y0 * (1 + np.cos(np.pi * k / n)) / 2, rtol=1e-9, atol=1e-9,
                               err_msg=f"the last {n} drive samples are not the stop ramp from {y0} V")
    stop_steps = np.abs(np.diff(u[-2 * n:]))   # the last 50 ms of drive before the ramp, and the ramp
    assert stop_steps.max() <= MAX_STOP_STEP_V, f"a step of {stop_steps.max():.3g} V during the stop"
    firsts = sorted(m.first_sample for m in drive)
    ends = {m.first_sample + len(m.samples) for m in drive}
    assert all(f in ends for f in firsts[1:]), "the drive has a hole"


@pytest.mark.parametrize("how", ["ctrl_c", "ctrl_c_twice", "sigterm", "node_dies", "upstream_dies", "launcher_killed"])
def test_every_stop_ramps_the_drive_to_zero(test_node, tmp_path, how):
    drive = test_node.collect(Waveform, f"{NS}/drive")
    measured = test_node.collect(Waveform, f"{NS}/measured_position")
    log_path = tmp_path / "launcher.log"
    with open(log_path, "wb") as log:
        launcher = start_launcher(log)
        try:
            # The launcher does not wait for this node: each subscription matches its writer in its own
            # time (discovery per process), so wait until both streams arrive, not just one.
            ok = test_node.spin_until(lambda: (len(measured) >= 60 and len(drive) >= 20)
                                      or launcher.poll() is not None, START_S)
            assert ok and launcher.poll() is None, (len(measured), len(drive),
                                                     log_path.read_text(errors="replace")[-3000:])
            nodes = node_pids(launcher)
            assert len(nodes) == 5, nodes
            everything = descendants(launcher.pid)
            if how == "ctrl_c":
                os.killpg(launcher.pid, signal.SIGINT)
            elif how == "ctrl_c_twice":
                os.killpg(launcher.pid, signal.SIGINT)
                time.sleep(0.3)
                os.killpg(launcher.pid, signal.SIGINT)
            elif how == "sigterm":
                os.kill(launcher.pid, signal.SIGTERM)   # a service manager stops the launcher only
            elif how == "node_dies":
                os.kill(nodes["tube_sim"], signal.SIGKILL)
            elif how == "upstream_dies":
                os.kill(nodes["feedforward"], signal.SIGKILL)   # the amplifier's input stops mid-triangle
            else:
                os.kill(launcher.pid, signal.SIGKILL)   # nothing of the launcher's own stop runs
            deadline = time.monotonic() + 40
            while launcher.poll() is None and time.monotonic() < deadline:
                test_node.spin_for(0.1)
            code = launcher.poll()
            # Take in the last blocks (the ramp) before looking at them.
            assert_gone(everything)
            test_node.spin_for(1.0)
        finally:
            if launcher.poll() is None:
                os.killpg(launcher.pid, signal.SIGKILL)
                launcher.wait()
    out = log_path.read_text(errors="replace")
    expected = {"ctrl_c": 0, "ctrl_c_twice": 0, "sigterm": 0, "node_dies": 1, "upstream_dies": 1,
                "launcher_killed": -signal.SIGKILL}
    assert code == expected[how], out[-3000:]
    assert "Traceback" not in out, out[-4000:]
    assert_ramped_to_zero(drive)
    if how == "launcher_killed":
        # The SIGKILLed launcher could not remove its temporary directory: the next one does.
        stale = list(Path(tempfile.gettempdir()).glob(f"{TMP_PREFIX}{launcher.pid}_*"))
        assert stale, "expected the killed launcher's temporary directory"
        removed = remove_stale_temp_dirs()
        assert set(stale) <= set(removed) and not any(p.exists() for p in stale)
    else:
        assert not list(Path(tempfile.gettempdir()).glob(f"{TMP_PREFIX}{launcher.pid}_*"))


def test_a_graph_processes_stop_ramps_and_removes_its_directory(test_node, tmp_path):
    """The path experiments and tests take (GraphProcesses.stop): generator, deactivate, SIGINT."""

    drive = test_node.collect(Waveform, "drive")
    overrides = {"trajectory_generator": {"duration_s": 0.0}, "tube_sim": {"hysteresis_enabled": False}}
    with graph(test_node, overrides=overrides, log_dir=tmp_path, extra_subscribers={"drive": 1}) as procs:
        assert test_node.spin_until(lambda: len(drive) >= 60, START_S, procs)
        tmp = Path(procs._tmp.name)
        assert tmp.is_dir()
    test_node.spin_for(1.0)
    assert_ramped_to_zero(drive)
    assert not tmp.exists()


def test_the_ramp_after_the_last_index_below_2_63_is_defined(test_node, tmp_path):
    """A deactivate after a block that ends just below sample 2^63 still ramps (indices stay in uint64)."""
    fqn = "/piezo/amplifier"
    drive = test_node.collect(Waveform, "drive")
    pub = test_node.node.create_publisher(Waveform, "amplifier_input", waveform_qos())
    proc = start_executable("piezo_charge_amp", "amplifier", "-p", "wait_for_subscribers:=1",
                            log_path=tmp_path / "amp.log")
    try:
        test_node.lifecycle().activate(fqn, 60.0)
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1, 30)
        top = (1 << 63) - 4 * 1024
        for k in range(4):
            pub.publish(waveform(top + k * 1024, np.full(1024, 10.0), 63000.0, "voltage", "V"))
        pub.publish(waveform(1 << 63, np.full(1024, 10.0), 63000.0, "voltage", "V"))   # beyond: refused
        assert test_node.spin_until(lambda: len(drive) >= 4, 30)
        assert test_node.lifecycle().deactivate(fqn, 10.0)
        assert test_node.spin_until(lambda: len(drive) >= 5, 10)
    finally:
        stop_process(proc)
    assert [m.first_sample for m in drive[:4]] == [top + k * 1024 for k in range(4)]
    ramp = drive[4]
    assert ramp.first_sample == 1 << 63 and ramp.first_sample + len(ramp.samples) < 1 << 64
    assert drive[-1].samples[-1] == 0.0
    # From 200 V: the raised cosine over stop_ramp_s, 0.1 V per sample at most (the slew limit allows 106 V).
    steps = np.abs(np.diff(np.concatenate([drive[3].samples[-1:], ramp.samples])))
    assert len(ramp.samples) == STOP_RAMP_SAMPLES and steps.max() <= 200.0 * np.sin(np.pi / (2 * STOP_RAMP_SAMPLES))
    assert "index_range" in (tmp_path / "amp.log").read_text()
