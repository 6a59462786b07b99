"""``piezo-experiment analyse BAG`` on bags another writer made (the rosbags library, with rosbag2's naming).

The recorded run is made up so that its numbers are known exactly: a +-2 um triangle of period
200 samples, measured 0.04 um above the desired position on the rising branch and 0.04 um below
on the falling one. Its rms error is 0.04 um = 1 % of the 4 um range, and the output deviation
between the branches at mid-range 0.08 um = 2 %; the amplifier input is y_d / 2 (a DC gain) and
the drive a charge.
"""

import json

import numpy as np
import pytest
from piezo_bringup.analysis import AnalysisError, estimate_period, replay_pace
from piezo_bringup.bagio import WAVEFORM_MSGTYPE, waveform_typestore
from piezo_experiments.analyse_cmd import analyse
from piezo_experiments.cli import main
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header
from ruamel.yaml import YAML

TS = waveform_typestore()
FS = 10_000.0
PERIOD = 200       # samples: 50 Hz
BLOCK = 100
OFFSET_UM = 0.04


def triangle(n, cycle=PERIOD):
    p = np.mod(n, cycle) / cycle
    return np.where(p < 0.5, 2 * (4 * p - 1), 2 * (3 - 4 * p)), p < 0.5


def waveform(first, samples, quantity, unit):
    msg = TS.types[WAVEFORM_MSGTYPE](header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), first_sample=first,
                                     sample_rate=FS, quantity=quantity, unit=unit, samples=samples)
    return TS.serialize_cdr(msg, WAVEFORM_MSGTYPE)


def rosbags_bag(path, storage="mcap", first=0, periods=30, topics=("desired_position", "amplifier_input",
                "measured_position", "drive"), trajectory=False, log_step_ns=10**7,
                measured_gap=(0, 0), cycle_samples=PERIOD, info_period=PERIOD):
    """A bag written by the rosbags library, then named as rosbag2 names its files (``<bag>_0.<ext>``).

    The triangle has ``cycle_samples`` (any float) a cycle; the trajectory topic announces ``info_period``.
    """
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    writer.open()
    conns = {t: writer.add_connection(f"/piezo/{t}", WAVEFORM_MSGTYPE, typestore=TS) for t in topics}
    if trajectory:
        info_type = "piezo_msgs/msg/TrajectoryInfo"
        info = TS.types[info_type](header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""), kind="triangle",
                                   sample_rate=FS, frequency_hz=FS / cycle_samples, period_samples=info_period,
                                   first_sample=0,
                                   transition_samples=0, amplitude_um=2.0, offset_um=0.0)
        conn = writer.add_connection("/piezo/trajectory", info_type, typestore=TS)
        writer.write(conn, 1, TS.serialize_cdr(info, info_type))
    for k, start in enumerate(range(first, first + periods * PERIOD, BLOCK)):
        n = np.arange(start, start + BLOCK)
        yd, rising = triangle(n, cycle_samples)
        streams = {"desired_position": (yd, "position", "um"), "amplifier_input": (yd / 2.0, "voltage", "V"),
                   "measured_position": (yd + np.where(rising, OFFSET_UM, -OFFSET_UM), "position", "um"),
                   "drive": (yd * 1e-7, "charge", "C")}
        for t, conn in conns.items():
            if t == "measured_position" and measured_gap[0] <= start < measured_gap[1]:
                continue   # blocks the hardware side never measured
            writer.write(conn, 10**9 + k * log_step_ns, waveform(start, *streams[t]))
    writer.close()
    ext = "mcap" if storage == "mcap" else "db3"
    (path / f"{path.name}.{ext}").rename(path / f"{path.name}_0.{ext}")
    yaml = YAML(typ="safe")
    meta = yaml.load((path / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = [f"{path.name}_0.{ext}"]
    info["files"][0]["path"] = f"{path.name}_0.{ext}"
    with open(path / "metadata.yaml", "w") as f:
        yaml.dump(meta, f)
    return path


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_analyse_a_bag_of_another_writer_from_its_desired_signal(tmp_path, storage):
    bag = rosbags_bag(tmp_path / "theirs", storage)
    r = analyse(bag)
    assert r["trajectory_source"] == "desired signal"
    assert r["period_samples"] == PERIOD and r["frequency_hz"] == 50.0 and r["range_um"] == 4.0
    # run's window: max(2, ceil(0.3 * 50)) = 15 periods discarded; 50 wanted, 15 left in the recording.
    assert (r["discarded_periods"], r["measured_periods"], r["window_first_sample"]) == (15, 15, 15 * PERIOD)
    assert r["rms_error_percent"] == pytest.approx(1.0, abs=1e-9)
    assert r["hysteresis_width_percent"] == pytest.approx(2.0, abs=1e-6)
    assert r["samples_compared"] == 15 * PERIOD and r["samples_missing"] == 0
    assert (r["drive"], r["input"], r["method"]) == ("charge", "dc", "charge_dc")
    assert r["peak_input_v"] == pytest.approx(1.0)


def test_analyse_takes_the_trajectory_topic_and_starts_on_a_period_boundary(tmp_path):
    # Recording started mid-stream, at sample 1234: periods still count from sample 0.
    bag = rosbags_bag(tmp_path / "late", first=1234, periods=40, trajectory=True)
    r = analyse(bag, periods=4)
    assert r["trajectory_source"] == "trajectory topic" and r["trajectory_kind"] == "triangle"
    assert r["window_first_sample"] == 4400          # ceil((1234 + 15 * 200) / 200) * 200
    assert r["measured_periods"] == 4 and r["samples_compared"] == 4 * PERIOD
    assert r["rms_error_percent"] == pytest.approx(1.0, abs=1e-9)
    assert r["hysteresis_width_percent"] == pytest.approx(2.0, abs=1e-6)


def test_analyse_a_period_of_three_cycles_windows_whole_cycles(tmp_path):
    # 30 Hz at 10 kS/s: 333.33 samples a cycle; the trajectory's period is its repeat, 1000 samples = 3 cycles.
    bag = rosbags_bag(tmp_path / "repeat", periods=100, trajectory=True, cycle_samples=FS / 30.0, info_period=1000)
    r = analyse(bag, periods=20)
    assert (r["period_samples"], r["cycles_per_period"], r["frequency_hz"]) == (1000, 3, 30.0)
    # Discarded and measured in cycles (333 samples, as analyse_bag's window): max(2, ceil(0.3 * 30)) = 9.
    assert (r["discarded_periods"], r["measured_periods"], r["window_first_sample"]) == (9, 20, 9 * 333)
    assert r["samples_compared"] == 20 * 333 and r["samples_missing"] == 0
    assert r["rms_error_percent"] == pytest.approx(1.0, abs=1e-9)
    assert r["hysteresis_width_percent"] == pytest.approx(2.0, abs=1e-6)


def test_analyse_cli_prints_the_run_report_and_writes_figures(tmp_path, capsys):
    bag = rosbags_bag(tmp_path / "theirs")
    out = tmp_path / "out"
    assert main(["analyse", str(bag), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("charge drive, DC gain, 50 Hz: rms error 1.000 %, max 1.000 %, hysteresis 2.00 %")
    assert json.loads(lines[-1])["rms_error_percent"] == pytest.approx(1.0)
    assert (out / "figures" / "analysis.png").stat().st_size > 10_000
    assert json.loads((out / "analysis.json").read_text())["window_first_sample"] == 15 * PERIOD


def test_a_bag_without_the_topics_it_needs_names_them(tmp_path, capsys):
    bag = rosbags_bag(tmp_path / "partial", topics=("desired_position",))
    with pytest.raises(AnalysisError, match="no measured_position, amplifier_input topics"):
        analyse(bag)
    assert main(["analyse", str(bag)]) == 1
    err = capsys.readouterr().err
    assert "measured_position, amplifier_input" in err and "/piezo/desired_position" in err


def test_estimate_period_finds_the_whole_sample_period():
    n = np.arange(37 * 211)
    x = np.sin(2 * np.pi * n / 211) + 0.3 * np.sin(6 * np.pi * n / 211)
    x[500:520] = np.nan   # a gap: the longest stretch after it is used
    assert estimate_period(x) == 211
    with pytest.raises(AnalysisError, match="constant"):
        estimate_period(np.ones(1000))


@pytest.mark.parametrize(("log_step_ns", "pace", "realtime"), [(10**7, 1.0, True), (10**7 // 8, 8.0, False),
                                                                (10**7 * 21 // 20, 1 / 1.05, False)])
def test_replay_pace_tells_a_real_time_recording_from_a_batch_one(tmp_path, log_step_ns, pace, realtime):
    # Blocks of 100 samples at 10 kS/s are 10 ms of signal: received every 10 ms is the sample clock's pace.
    bag = rosbags_bag(tmp_path / "paced", log_step_ns=log_step_ns)
    r = replay_pace(bag)
    assert r["blocks"] == 60 and r["signal_s"] == pytest.approx(0.6)
    assert r["pace"] == pytest.approx(pace, rel=0.02) and r["realtime"] is realtime
    if realtime:
        assert r["max_late_s"] == pytest.approx(0.0, abs=1e-9) and r["max_early_s"] == pytest.approx(0.0, abs=1e-9)
    elif pace > 1:
        assert r["max_early_s"] == pytest.approx(0.59 * (1 - 1 / 8), rel=1e-6)   # the last block, 590 ms in


def test_analyse_says_whether_a_bag_replays_in_real_time(tmp_path, capsys):
    assert main(["analyse", str(rosbags_bag(tmp_path / "rt"))]) == 0
    assert "feeds a real-time graph as the generator did" in capsys.readouterr().out.splitlines()[3]
    assert main(["analyse", str(rosbags_bag(tmp_path / "batch", log_step_ns=10**6))]) == 0
    line = capsys.readouterr().out.splitlines()[3]
    assert "recorded at 10.000x the sample clock" in line and "piezo-launch --batch" in line


def test_a_gap_in_the_measured_stream_moves_the_window_after_it(tmp_path):
    # Measured samples 400..1199 never came (a real-time hardware side underran at its start): the
    # window starts 15 periods after the gap, at 1200 + 3000, with the 9 whole periods left.
    bag = rosbags_bag(tmp_path / "gap", measured_gap=(400, 1200))
    r = analyse(bag)
    assert (r["window_first_sample"], r["measured_periods"]) == (4200, 9)
    assert r["samples_compared"] == 9 * PERIOD and r["samples_missing"] == 0
    assert r["rms_error_percent"] == pytest.approx(1.0, abs=1e-9)
