"""A raster through the graph: /piezo_x plays the fast axis, /piezo_y the slow axis of one raster, sample-aligned.

Two real ``trajectory_generator`` processes (as ``ros2 run`` starts them) in two namespaces, with the
shipped ``config/raster.yaml`` after ``params.yaml``; batch mode without flow control, so the test
waits for a count of blocks, never for time. The checks are on the topics only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from graph_helpers import run_executable, start_executable, stop_process
from piezo_bringup.graph import default_params_file
from piezo_bringup.monitor import MonitorCore
from piezo_feedforward.generator import GeneratorCore
from piezo_feedforward.raster import RasterScan
from piezo_model.parameters import resolve
from piezo_waveform.ros_glue import latched_qos
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters

from piezo_msgs.msg import TrajectoryInfo, Waveform

FS = 63000.0
BLOCK = 1024
LINE = 840                       # 63000 / 75 Hz
FRAME = LINE * (128 + 8)         # image lines and flyback lines
AXES = {"/piezo_x": "raster_fast", "/piezo_y": "raster_slow"}
SHIPPED = [default_params_file(), Path(default_params_file()).parent / "raster.yaml"]
N_BLOCKS = 10
START = 2 * FRAME - 5000         # the stream crosses into frame 2 at its sample 5000


def test_the_shipped_raster_config_gives_each_axis_one_axis_of_the_same_scan():
    scan = RasterScan(lines=128, pixels_per_line=128, line_rate_hz=75.0, scan_size_um=4.0, offset_um=0.0,
                      fast_shape="smoothed", slow_shape="staircase", sample_rate_hz=FS)
    for ns, axis in zip(AXES, (scan.fast, scan.slow)):
        values = resolve("trajectory_generator", ns, SHIPPED)
        core = GeneratorCore(values, START)
        assert core.describe().kind == AXES[ns] and core.describe().period_samples == FRAME == scan.frame_samples
        np.testing.assert_array_equal(core.trajectory.samples(START, 3 * BLOCK), axis.samples(START, 3 * BLOCK))


def test_the_daq_drivers_two_axes_config_plays_one_raster_at_the_cards_rate_and_the_simulators():
    config = Path(default_params_file()).parent
    two_axes = Path(__file__).resolve().parents[1] / "src/piezo_daq/config/raster_two_axes.yaml"
    for files, fs in (([default_params_file(), config / "daq.yaml", two_axes], 62500.0),
                      ([default_params_file(), two_axes], 63000.0)):
        scan = RasterScan(lines=64, pixels_per_line=64, line_rate_hz=62.5, scan_size_um=4.0, fast_shape="smoothed",
                          slow_shape="staircase", sample_rate_hz=fs)
        for ns, axis in zip(AXES, (scan.fast, scan.slow)):
            core = GeneratorCore(resolve("trajectory_generator", ns, files), 0)
            assert core.fs == fs and core.describe().kind == AXES[ns]
            assert core.describe().period_samples == scan.frame_samples == round(fs / 62.5) * 72
            np.testing.assert_array_equal(core.trajectory.samples(0, scan.frame_samples + BLOCK),
                                          axis.samples(0, scan.frame_samples + BLOCK))


@pytest.mark.parametrize("ns", list(AXES))
def test_the_tracking_monitor_windows_a_raster_in_whole_frames(ns):
    """The monitor's core on what each generator announces: after 2 frames discarded, one report per frame."""
    gen = GeneratorCore(resolve("trajectory_generator", ns, SHIPPED), 0)
    d = gen.describe()
    monitor = MonitorCore(resolve("tracking_monitor", ns, SHIPPED))
    assert monitor.params["discard_periods"] == 2 and monitor.params["range_um"] == 4.0
    monitor.set_trajectory(d.period_samples, d.first_sample, d.transition_samples, d.sample_rate, d.frequency_hz)
    stats = []
    for _ in range(int(4.2 * FRAME) // BLOCK):
        first, y_d = gen.next_block()
        stats += monitor.add("desired", first, y_d, FS)
        stats += monitor.add("measured", first, y_d + 0.04, FS)   # 40 nm off: 1 % of the 4 um range
    assert [(s.first_sample, s.periods, s.samples_compared) for s in stats] == [(2 * FRAME, 1, FRAME),
                                                                                 (3 * FRAME, 1, FRAME)]
    for s in stats:
        assert s.rms_error_percent == pytest.approx(1.0, rel=1e-9)
        # Zero crossings of the desired position per frame: twice a line on x, up and down once on y.
        assert (s.rising_crossings, s.falling_crossings) == ((136, 136) if ns == "/piezo_x" else (1, 1))


def test_two_generators_in_two_namespaces_stream_one_raster_sample_aligned(test_node, tmp_path):
    # After the shipped files, this test's own: a stream of N_BLOCKS from START, as fast as it goes.
    overlay = tmp_path / "overlay.yaml"
    overlay.write_text("".join(
        f"{ns}/trajectory_generator:\n  ros__parameters:\n    start_sample: {START}\n"
        f"    duration_s: {N_BLOCKS * BLOCK / FS!r}\n    realtime: false\n    max_blocks_ahead: 0\n"
        f"    wait_for_topics: [desired_position]\n" for ns in AXES))
    got = {ns: test_node.collect(Waveform, f"{ns}/desired_position") for ns in AXES}
    infos = {ns: test_node.collect(TrajectoryInfo, f"{ns}/trajectory", qos=latched_qos()) for ns in AXES}
    files = [a for f in [*SHIPPED, overlay] for a in ("--params-file", str(f))]
    procs = {ns: start_executable("piezo_feedforward", "trajectory_generator", *files, namespace=ns,
                                  log_path=tmp_path / f"{ns.strip('/')}.log") for ns in AXES}
    try:
        def done():
            return all(len(got[ns]) >= N_BLOCKS and infos[ns] for ns in AXES)

        assert test_node.spin_until(lambda: done() or any(p.poll() is not None for p in procs.values()), 120), \
            {ns: len(b) for ns, b in got.items()}
        assert done(), {ns: (len(got[ns]), procs[ns].poll()) for ns in AXES}
        test_node.spin_for(0.3)   # a block too many would show now
    finally:
        codes = {ns: stop_process(p) for ns, p in procs.items()}
    assert codes == dict.fromkeys(AXES, 0), codes

    for ns, kind in AXES.items():
        assert [b.first_sample for b in got[ns]] == [START + k * BLOCK for k in range(N_BLOCKS)], ns
        info = infos[ns][-1]
        assert (info.kind, info.period_samples, info.first_sample) == (kind, FRAME, START)
        assert info.frequency_hz == pytest.approx(75.0 if kind == "raster_fast" else 75.0 / 136, rel=1e-12)
    x = np.concatenate([b.samples for b in got["/piezo_x"]])
    y = np.concatenate([b.samples for b in got["/piezo_y"]])
    scan = RasterScan(lines=128, pixels_per_line=128, line_rate_hz=75.0, scan_size_um=4.0, fast_shape="smoothed",
                      slow_shape="staircase", sample_rate_hz=FS)
    want_x, want_y = scan.samples(START, N_BLOCKS * BLOCK)
    np.testing.assert_array_equal(x, want_x)
    np.testing.assert_array_equal(y, want_y)
    # Known pixels at known indices, from the geometry: frame 2's line j starts at the left edge (-2 um)
    # and turns at the right edge (+2 um) half a line later, with y on row j, -2 + (j + 1/2) 4 / 128 um;
    # the sample before the frame is the end of the flyback, back on row 0.
    at = 2 * FRAME - START
    for j in range(5):
        line = at + j * LINE
        assert x[line] == pytest.approx(-2.0, abs=1e-12) and x[line + LINE // 2] == pytest.approx(2.0, abs=1e-12)
        assert y[line + LINE // 2] == pytest.approx(-2.0 + (j + 0.5) * 4.0 / 128, abs=1e-12), j
    assert y[at - 1] == pytest.approx(-2.0 + 0.5 * 4.0 / 128, abs=1e-6)
    assert y[at - 4 * LINE] == pytest.approx(0.0, abs=1e-9)   # the flyback's middle: half way down the scan


def test_the_generator_refuses_an_invalid_raster_at_start_and_at_run_time_with_the_reason(test_node, tmp_path):
    reason = "raster_line_rate_hz 11.0 Hz gives 5727.27 samples per line at 63000.0 Hz"
    code, out = run_executable("piezo_feedforward", "trajectory_generator", "-p", "trajectory:=raster_fast",
                               "-p", "raster_line_rate_hz:=11.0", timeout_s=60.0)
    assert code is not None and code > 0 and reason in out, (code, out)

    fqn = "/piezo_x/trajectory_generator"
    files = [a for f in SHIPPED for a in ("--params-file", str(f))]
    proc = start_executable("piezo_feedforward", "trajectory_generator", *files, namespace="/piezo_x",
                            log_path=tmp_path / "generator.log")   # waits for a reader: streams nothing
    lc = test_node.lifecycle()

    def line_rate():
        res = lc._call(GetParameters, f"{fqn}/get_parameters", GetParameters.Request(names=["raster_line_rate_hz"]),
                       30.0)
        return res.values[0].double_value

    try:
        assert line_rate() == 75.0
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=11.0)
        res = lc._call(SetParameters, f"{fqn}/set_parameters",
                       SetParameters.Request(parameters=[Parameter(name="raster_line_rate_hz", value=value)]), 30.0)
        assert not res.results[0].successful and reason in res.results[0].reason, res.results[0].reason
        assert line_rate() == 75.0 and proc.poll() is None
    finally:
        assert stop_process(proc) == 0
