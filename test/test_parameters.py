"""Parameter validation of every node, discovered over the parameter services.

For each executable the declared parameters and their ranges are read with
ListParameters / DescribeParameters; every ranged parameter must refuse a value below
and above its range at run time (SetParameters: successful=False with a reason, value
unchanged), and the executable must refuse out-of-range values at start-up (non-zero
exit within 30 s, the output names the parameter). Plus the cases whose refusal is the
node's own: a negative frequency, a triangle beyond Nyquist, invalid mode choices.
"""

from __future__ import annotations

import dataclasses

import pytest
from graph_helpers import run_executable, start_executable, stop_process
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters

EXECUTABLES = [
    ("piezo_feedforward", "trajectory_generator"),
    ("piezo_feedforward", "feedforward"),
    ("piezo_charge_amp", "amplifier"),
    ("piezo_plant_sim", "tube_sim"),
    ("piezo_plant_sim", "probe_sim"),
    ("piezo_bringup", "tracking_monitor"),
]
STARTUP_TIMEOUT_S = 30.0


@dataclasses.dataclass(frozen=True)
class Ranged:
    name: str
    type: int  # ParameterType
    low: float
    high: float

    def out_of_range(self) -> list:
        """A value just below and one well above the range, in the parameter's own type."""
        if self.type == ParameterType.PARAMETER_INTEGER:
            return [int(self.low) - 1, int(self.high) + 1]
        return [self.low - max(1.0, abs(self.low)), self.high + max(1.0, abs(self.high))]

    def ros_arg(self, value) -> str:
        return f"{self.name}:={value!r}" if isinstance(value, float) else f"{self.name}:={value}"


def call(test_node, srv_type, name: str, request):
    return test_node.lifecycle()._call(srv_type, name, request, 30.0)


def param_value(type_: int, value) -> ParameterValue:
    if type_ == ParameterType.PARAMETER_INTEGER:
        return ParameterValue(type=type_, integer_value=int(value))
    if type_ == ParameterType.PARAMETER_DOUBLE:
        return ParameterValue(type=type_, double_value=float(value))
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(value))


def set_param(test_node, fqn: str, name: str, type_: int, value):
    req = SetParameters.Request(parameters=[Parameter(name=name, value=param_value(type_, value))])
    res = call(test_node, SetParameters, f"{fqn}/set_parameters", req)
    assert len(res.results) == 1
    return res.results[0]


def get_param(test_node, fqn: str, name: str):
    res = call(test_node, GetParameters, f"{fqn}/get_parameters", GetParameters.Request(names=[name]))
    v = res.values[0]
    return {ParameterType.PARAMETER_INTEGER: v.integer_value, ParameterType.PARAMETER_DOUBLE: v.double_value,
            ParameterType.PARAMETER_STRING: v.string_value, ParameterType.PARAMETER_BOOL: v.bool_value}.get(v.type)


def discover(test_node, fqn: str) -> tuple[list[str], list[Ranged]]:
    names = list(call(test_node, ListParameters, f"{fqn}/list_parameters", ListParameters.Request()).result.names)
    descs = call(test_node, DescribeParameters, f"{fqn}/describe_parameters",
                 DescribeParameters.Request(names=names)).descriptors
    assert [d.name for d in descs] == names
    ranged = []
    for d in descs:
        if d.integer_range:
            r = d.integer_range[0]
            ranged.append(Ranged(d.name, ParameterType.PARAMETER_INTEGER, r.from_value, r.to_value))
        elif d.floating_point_range:
            r = d.floating_point_range[0]
            ranged.append(Ranged(d.name, ParameterType.PARAMETER_DOUBLE, r.from_value, r.to_value))
        if d.integer_range or d.floating_point_range:
            assert d.type == ranged[-1].type, (d.name, d.type)
            assert ranged[-1].low < ranged[-1].high, d
    return names, ranged


def assert_startup_refused(package: str, executable: str, *args: str, mentions: tuple[str, ...]) -> str:
    code, out = run_executable(package, executable, *args, timeout_s=STARTUP_TIMEOUT_S)
    assert code not in (0, None) and code > 0, (code, out)  # > 0: it exited itself, not killed on timeout
    for word in mentions:
        assert word in out, (word, out)
    return out


@pytest.mark.parametrize("package,executable", EXECUTABLES, ids=[e for _, e in EXECUTABLES])
def test_ranged_parameters_refuse_out_of_range_values(test_node, tmp_path, package, executable):
    fqn = f"/piezo/{executable}"
    proc = start_executable(package, executable, "-p", "wait_for_subscribers:=0" if executable != "tracking_monitor"
                            else "range_um:=4.0", log_path=tmp_path / f"{executable}.log")
    try:
        names, ranged = discover(test_node, fqn)
        # Every node declares ranges (the sample rate at least: the monitor takes it from the streams,
        # its range_um instead) and their reason is the range.
        key = "range_um" if executable == "tracking_monitor" else "sample_rate_hz"
        assert len(ranged) >= 3, ranged
        assert key in names and key in [r.name for r in ranged]
        for r in ranged:
            before = get_param(test_node, fqn, r.name)
            assert r.low <= before <= r.high, (r, before)  # the default is in range
            for value in r.out_of_range():
                res = set_param(test_node, fqn, r.name, r.type, value)
                assert not res.successful, (r, value)
                assert "out of range" in res.reason and r.name in res.reason, (r, value, res.reason)
                assert get_param(test_node, fqn, r.name) == before, (r, value)
        assert proc.poll() is None
    finally:
        stop_process(proc)

    # Start-up: the first ranged parameter below its range, the last one above.
    for r, value in ((ranged[0], ranged[0].out_of_range()[0]), (ranged[-1], ranged[-1].out_of_range()[1])):
        assert_startup_refused(package, executable, "-p", r.ros_arg(value), mentions=(r.name,))


def test_negative_frequency_is_refused_at_startup_with_a_clear_message():
    out = assert_startup_refused("piezo_feedforward", "trajectory_generator", "-p", "frequency_hz:=-5.0",
                                 mentions=("frequency_hz", "-5.0"))
    assert "out of range" in out.lower() or "must be" in out.lower(), out


def test_triangle_beyond_nyquist_is_refused_at_startup_and_at_run_time(test_node, tmp_path):
    # harmonics 3 keeps f, 3f, 5f: at 20 kHz even the 3rd harmonic (60 kHz) is above 31.5 kHz.
    out = assert_startup_refused("piezo_feedforward", "trajectory_generator", "-p", "frequency_hz:=20000.0",
                                 "-p", "sample_rate_hz:=63000.0", "-p", "trajectory:=triangle",
                                 mentions=("Nyquist",))
    assert "31500" in out, out

    fqn = "/piezo/trajectory_generator"
    proc = start_executable("piezo_feedforward", "trajectory_generator", "-p", "wait_for_subscribers:=1",
                            log_path=tmp_path / "trajectory_generator.log")
    try:
        before = get_param(test_node, fqn, "frequency_hz")
        res = set_param(test_node, fqn, "frequency_hz", ParameterType.PARAMETER_DOUBLE, 20000.0)
        assert not res.successful
        assert "Nyquist" in res.reason, res.reason
        assert get_param(test_node, fqn, "frequency_hz") == before == 10.0
        # A legal change is still taken.
        res = set_param(test_node, fqn, "frequency_hz", ParameterType.PARAMETER_DOUBLE, 25.0)
        assert res.successful, res.reason
        assert get_param(test_node, fqn, "frequency_hz") == 25.0
        assert proc.poll() is None
    finally:
        stop_process(proc)


def test_feedforward_mode_bogus_is_refused(test_node, tmp_path):
    assert_startup_refused("piezo_feedforward", "feedforward", "-p", "mode:=bogus", mentions=("mode", "bogus"))

    fqn = "/piezo/feedforward"
    proc = start_executable("piezo_feedforward", "feedforward", "-p", "mode:=dc_gain", "-p",
                            "wait_for_subscribers:=0", log_path=tmp_path / "feedforward.log")
    try:
        res = set_param(test_node, fqn, "mode", ParameterType.PARAMETER_STRING, "bogus")
        assert not res.successful
        assert "mode" in res.reason and "dc_gain" in res.reason, res.reason
        assert get_param(test_node, fqn, "mode") == "dc_gain"
        res = set_param(test_node, fqn, "mode", ParameterType.PARAMETER_STRING, "exact_inverse")
        assert res.successful, res.reason
        assert get_param(test_node, fqn, "mode") == "exact_inverse"
        assert proc.poll() is None
    finally:
        stop_process(proc)


def test_amplifier_drive_mode_bogus_is_refused(test_node, tmp_path):
    """A value outside a parameter's choices is refused at declaration, as a range is, managed node or
    not: started with drive_mode bogus the amplifier exits naming the choices; at run time
    SetParameters refuses it."""
    choices = "drive_mode must be one of ['voltage', 'charge', 'charge_dc_accurate'], got 'bogus'"
    assert_startup_refused("piezo_charge_amp", "amplifier", "-p", "drive_mode:=bogus", mentions=(choices,))

    fqn = "/piezo/amplifier"
    proc = start_executable("piezo_charge_amp", "amplifier", log_path=tmp_path / "amplifier.log")
    try:
        res = set_param(test_node, fqn, "drive_mode", ParameterType.PARAMETER_STRING, "bogus")
        assert not res.successful
        assert "drive_mode" in res.reason, res.reason
        assert get_param(test_node, fqn, "drive_mode") == "voltage"
        res = set_param(test_node, fqn, "drive_mode", ParameterType.PARAMETER_STRING, "charge")
        assert res.successful, res.reason  # unconfigured: a legal mode may change
        assert get_param(test_node, fqn, "drive_mode") == "charge"
    finally:
        stop_process(proc)


def test_recorder_storage_bogus_is_refused_at_declaration_naming_the_choices(tmp_path):
    # "Reason:" is rclpy's refusal of a declared value: the bag writer, which refuses the same
    # value with the same words, is never reached.
    assert_startup_refused("piezo_bringup", "recorder", "-p", "storage:=bogus", "-p", f"output:={tmp_path / 'bag'}",
                           mentions=("Reason: storage must be one of ['mcap', 'sqlite3'], got 'bogus'",))
    assert not (tmp_path / "bag").exists()


@pytest.mark.parametrize(("executable", "name", "value"), [("recorder", "storage", "sqlite3"),
                                                           ("relay", "stamp_output", True)])
def test_parameters_read_at_start_are_refused_at_run_time_not_ignored(test_node, tmp_path, executable, name, value):
    fqn = f"/piezo/{executable}"
    args = ("-p", f"output:={tmp_path / 'bag'}") if executable == "recorder" else ()
    proc = start_executable("piezo_bringup", executable, *args, log_path=tmp_path / f"{executable}.log")
    try:
        pv = (ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value) if isinstance(value, bool)
              else ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))
        req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        res = call(test_node, SetParameters, f"{fqn}/set_parameters", req).results[0]
        assert not res.successful and "read at start-up" in res.reason, res.reason
        assert get_param(test_node, fqn, name) != value
    finally:
        stop_process(proc)
