"""figures.py draws from bags: tiny synthetic bags written with bagio.BagWriter."""

import numpy as np
import pytest
from piezo_bringup.bagio import WAVEFORM_MSGTYPE, BagWriter, waveform_typestore
from piezo_model.lti import load_model
from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Header as Header

from piezo_experiments import figures, paper

TS = waveform_typestore()
Waveform = TS.types[WAVEFORM_MSGTYPE]
BLOCK = 128
PNG = b"\x89PNG\r\n\x1a\n"


def _triangle(n, period):
    phase = (np.arange(n) % period) / period
    return 2.0 * np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))


def write_bag(path, f_hz, width_um=0.2, periods=7, samples_per_period=160):
    """A run's four topics: output = desired + width/2 on the falling branch - width/2 on the rising one."""
    fs = f_hz * samples_per_period
    n = periods * samples_per_period
    yd = _triangle(n, samples_per_period)
    slope = np.gradient(yd)
    y = 0.98 * yd - 0.5 * width_um * np.sign(slope)
    u = yd / 0.3
    streams = {"desired_position": (yd, "position", "um"), "measured_position": (y, "position", "um"),
               "amplifier_input": (u, "voltage", "V"), "drive": (u * 20, "voltage", "V")}
    topics = {f"/piezo/{t}": WAVEFORM_MSGTYPE for t in streams}
    with BagWriter(path, topics=topics) as w:
        for name, (x, q, unit) in streams.items():
            for first in range(0, n, BLOCK):
                t_ns = int(first / fs * 1e9)
                msg = Waveform(header=Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=""),
                               first_sample=first, sample_rate=float(fs), quantity=q, unit=unit,
                               samples=np.asarray(x[first:first + BLOCK], np.float64))
                w.write_message(f"/piezo/{name}", msg, t_ns)
    return {"bag": str(path), "frequency_hz": float(f_hz), "discarded_periods": 2, "measured_periods": 5}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for f in (10, 75):
        for i, m in enumerate(paper.METHODS):
            r = write_bag(root / f"{m}_{f}Hz", f, width_um=0.1 * (i + 1))
            out[f"{m}_{f}Hz"] = r
    return out


def _is_png(path):
    with open(path, "rb") as fh:
        return fh.read(8) == PNG


def test_load_run_window_and_hysteresis(runs):
    d = figures.load_run(runs["charge_dc_10Hz"])  # width 0.3 um
    assert d.period == 160 and len(d.desired) == 5 * 160
    assert d.hysteresis_width_percent == pytest.approx(100 * 0.3 / 4.0, rel=1e-6)
    assert np.isfinite(d.rms_error_percent) and d.u_unit == "V"
    assert len(d.rising) == 5 and len(d.falling) == 5


def test_demo_figures_writes_fig3_and_fig5(runs, tmp_path):
    at75 = {m: runs[f"{m}_75Hz"] for m in paper.METHODS}
    pngs = figures.demo_figures(at75, tmp_path)
    assert set(pngs) == {"fig3_75hz", "fig5_75hz"}
    for p in pngs.values():
        assert _is_png(p) and p.startswith(str(tmp_path / "figures"))


def test_report_figures_and_table_from_bags(runs, tmp_path):
    frf_dir = tmp_path / "frf"
    frf_dir.mkdir()
    f = np.logspace(1, 3, 30)

    g = load_model("table1_voltage").frequency_response(f)
    lines = ["f_hz,mag_db,phase_deg,model_mag_db,model_phase_deg"]
    lines += [f"{a},{20 * np.log10(abs(b))},{np.degrees(np.angle(b))},0,0" for a, b in zip(f, g)]
    (frf_dir / "frf.csv").write_text("\n".join(lines) + "\n")
    frf = {"voltage": {"csv": [str(frf_dir / "frf.csv")]}, "charge": {"error": "not run"}}
    pngs, notes = figures.report_figures(runs, frf, tmp_path / "figs")
    assert {"fig2_bode", "fig3_paper_layout", "fig3_10hz", "fig3_75hz", "fig4_hysteresis_10hz", "fig5_75hz",
            "error_vs_frequency"} <= set(pngs)
    assert all(_is_png(p) for p in pngs.values())
    assert len(notes) == 1 and "charge" in notes[0]  # the missing charge FRF is reported, not hidden

    rec = figures.table_from_bags(runs)
    assert sorted(rec["table"]) == [10, 75] and len(rec["table"][10]) == 4
    assert rec["hysteresis"]["voltage"] == pytest.approx(2.5, rel=1e-6)  # 0.1 um of 4 um
    md = figures.report_markdown(tmp_path, pngs, notes, rec, {}, "TABLE", "FIDELITY", {}, frf)
    assert "![Fig. 4" in md and "figs/fig4_hysteresis_10hz.png" in md and "TABLE" in md


def test_read_frf_csv_magnitude_phase_and_model(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("# comment\nfrequency_hz,magnitude,phase_deg,model_re,model_im\n10,2.0,-90,1.0,0.5\n20,1.0,0,,\n")
    d = figures.read_frf_csv(p)
    assert d["f_hz"].tolist() == [10.0, 20.0]
    assert d["measured"][0] == pytest.approx(-2j)
    assert d["model"][0] == pytest.approx(1 + 0.5j) and np.isnan(d["model"][1])
