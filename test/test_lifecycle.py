"""The managed nodes (amplifier, tube_sim) walked through every lifecycle transition over their services."""

from __future__ import annotations

import math

import numpy as np
from graph_helpers import start_executable, stop_process, waveform
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from piezo_model.parameters import defaults
from piezo_waveform.ros_glue import samples_of, waveform_qos
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from piezo_msgs.msg import Waveform

FS = 63000.0
BLOCK = 1024
SLEW_PER_SAMPLE = 0.1 / 15e-9 / FS  # output_current_limit / load_capacitance_f / sample rate [V/sample]
STOP_RAMP_SAMPLES = round(defaults("amplifier")["stop_ramp_s"] * FS)


def change(test_node, fqn: str, transition_id: int) -> bool:
    """Request one transition; True if the node accepted it."""
    req = ChangeState.Request()
    req.transition = Transition(id=transition_id)
    return bool(test_node.lifecycle()._call(ChangeState, f"{fqn}/change_state", req, 30.0).success)


def state(test_node, fqn: str) -> str:
    return test_node.lifecycle().state(fqn, 30.0)


def test_amplifier_walks_every_transition_and_ramps_to_zero_on_deactivate(test_node, tmp_path):
    fqn = "/piezo/amplifier"
    drive = test_node.collect(Waveform, "drive")
    pub = test_node.node.create_publisher(Waveform, "amplifier_input", waveform_qos())
    proc = start_executable("piezo_charge_amp", "amplifier", "-p", "wait_for_subscribers:=1",
                            log_path=tmp_path / "amplifier.log")
    try:
        assert state(test_node, fqn) == "unconfigured"
        assert change(test_node, fqn, Transition.TRANSITION_CONFIGURE)
        assert state(test_node, fqn) == "inactive"
        # Inactive: no subscription on amplifier_input yet (upstream must not send).
        test_node.spin_for(0.5)
        assert pub.get_subscription_count() == 0

        assert change(test_node, fqn, Transition.TRANSITION_ACTIVATE)
        assert state(test_node, fqn) == "active"
        assert test_node.spin_until(lambda: pub.get_subscription_count() >= 1
                                    and test_node.node.count_publishers("drive") >= 1, 30)
        firsts = [5000 + k * BLOCK for k in range(5)]
        for first in firsts:
            pub.publish(waveform(first, np.full(BLOCK, 5.0), FS, "voltage", "V"))
        assert test_node.spin_until(lambda: len(drive) >= len(firsts), 30), len(drive)
        assert [m.first_sample for m in drive] == firsts
        for m in drive:
            assert (m.quantity, m.unit, m.sample_rate) == ("voltage", "V", FS)
            assert len(m.samples) == BLOCK
        y = np.concatenate([samples_of(m) for m in drive])
        assert np.all(np.isfinite(y))
        assert np.all(np.abs(np.diff(y)) <= SLEW_PER_SAMPLE * (1 + 1e-9))
        # Gain 20 (Table 1), settled after the first block.
        assert np.allclose(y[BLOCK:], 100.0, rtol=1e-3), (y[BLOCK:].min(), y[BLOCK:].max())
        last_output = float(y[-1])

        assert change(test_node, fqn, Transition.TRANSITION_DEACTIVATE)
        assert state(test_node, fqn) == "inactive"
        # The stop ramp (piezo_model.stop_ramp): a raised cosine over stop_ramp_s from the last output,
        # published as blocks that follow the stream, the last sample exactly 0.
        assert test_node.spin_until(lambda: len(drive) > len(firsts) and samples_of(drive[-1])[-1] == 0.0, 30), \
            "no ramp to 0 V on deactivate"
        ramp_msgs = drive[len(firsts):]
        assert [m.first_sample for m in ramp_msgs] == list(np.cumsum([firsts[-1] + BLOCK] + [
            len(m.samples) for m in ramp_msgs[:-1]]))
        assert all((m.quantity, m.unit) == ("voltage", "V") for m in ramp_msgs)
        ramp = np.concatenate([[last_output]] + [samples_of(m) for m in ramp_msgs])
        n = len(ramp) - 1
        assert n == STOP_RAMP_SAMPLES, n
        k = np.arange(n + 1)
        np.testing.assert_allclose(ramp, last_output * (1 + np.cos(np.pi * k / n)) / 2, rtol=1e-9, atol=1e-9)
        # Smooth: from 100 V the largest step is 100 * sin(pi / (2 n)) = 0.05 V, far within the slew limit.
        assert np.abs(np.diff(ramp)).max() <= abs(last_output) * math.sin(math.pi / (2 * n)) * (1 + 1e-9)
        assert ramp[-1] == 0.0
        # Inactive: the subscription is gone, nothing more comes out.
        assert test_node.spin_until(lambda: pub.get_subscription_count() == 0, 30)
        pub.publish(waveform(firsts[-1] + 2 * BLOCK, np.full(BLOCK, 5.0), FS, "voltage", "V"))
        test_node.spin_for(1.0)
        assert len(drive) == len(firsts) + 1

        assert change(test_node, fqn, Transition.TRANSITION_CLEANUP)
        assert state(test_node, fqn) == "unconfigured"
        assert change(test_node, fqn, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert state(test_node, fqn) == "finalized"
        assert proc.poll() is None or proc.returncode == 0
    finally:
        stop_process(proc)


def test_tube_sim_refuses_a_bad_truth_model_then_configures(test_node, tmp_path):

    fqn = "/piezo/tube_sim"
    proc = start_executable("piezo_plant_sim", "tube_sim", "-p", "truth_model:=/nonexistent.yaml",
                            "-p", "wait_for_subscribers:=0", log_path=tmp_path / "tube_sim.log")
    try:
        assert state(test_node, fqn) == "unconfigured"
        assert not change(test_node, fqn, Transition.TRANSITION_CONFIGURE)
        assert state(test_node, fqn) == "unconfigured"
        assert proc.poll() is None
        log = (tmp_path / "tube_sim.log").read_text(errors="replace")
        assert "nonexistent" in log, log

        # Unconfigured: parameters may change; the shipped truth ('') then configures.
        req = SetParameters.Request()
        req.parameters = [Parameter(name="truth_model",
                                    value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=""))]
        res = test_node.lifecycle()._call(SetParameters, f"{fqn}/set_parameters", req, 30.0)
        assert [r.successful for r in res.results] == [True], res

        assert change(test_node, fqn, Transition.TRANSITION_CONFIGURE)
        assert state(test_node, fqn) == "inactive"
        # Configured: the simulator refuses parameter changes with a reason.
        res = test_node.lifecycle()._call(SetParameters, f"{fqn}/set_parameters", req, 30.0)
        assert [r.successful for r in res.results] == [False]
        assert "tube_sim parameters change only while unconfigured (now inactive" in res.results[0].reason, res

        assert change(test_node, fqn, Transition.TRANSITION_ACTIVATE)
        assert state(test_node, fqn) == "active"
        assert change(test_node, fqn, Transition.TRANSITION_DEACTIVATE)
        assert state(test_node, fqn) == "inactive"
        assert change(test_node, fqn, Transition.TRANSITION_CLEANUP)
        assert state(test_node, fqn) == "unconfigured"
        assert change(test_node, fqn, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert state(test_node, fqn) == "finalized"
    finally:
        stop_process(proc)
