"""Pure parts of ``piezo-experiment table3``: tables, CSV/Markdown, fidelity criteria, resume/Ctrl-C."""

import copy
import csv
import json

import pytest
from piezo_experiments.records import Progress
from piezo_experiments.table3 import commands, sweep
from piezo_experiments.table3.fidelity import RULES, evaluate_fidelity, format_fidelity
from piezo_experiments.table3.sweep import write_markdown
from piezo_experiments.table3.tables import COLUMNS, ILC_COLUMNS, run_key, table_rows, write_csv

from piezo_experiments import paper

METHODS = list(paper.METHODS)


def paper_table():
    return {f: dict(zip(METHODS, row)) for f, row in paper.TABLE3.items()}


PAPER_HYST = {"voltage": 8.8, "charge": 1.5}


def test_run_key_and_rows():
    assert run_key("charge_ff", 75) == "charge_ff_75Hz"
    assert run_key("voltage_dc", 12.5) == "voltage_dc_12.5Hz"
    rows = table_rows({10: {"voltage_dc": 3.0}})
    assert len(rows) == 11 and list(rows[0]) == ["f_hz"] + METHODS
    assert rows[0] == {"f_hz": 10, "voltage_dc": 3.0, "voltage_ff": None, "charge_dc": None, "charge_ff": None}


def test_csv_round_trip(tmp_path):
    table = paper_table()
    del table[250]["charge_ff"]
    path = write_csv(tmp_path / "table3.csv", table_rows(table))
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == ["f_hz", "voltage_dc", "voltage_ff", "charge_dc", "charge_ff"]
    assert [float(r["f_hz"]) for r in rows] == list(paper.FREQUENCIES_HZ)
    assert float(rows[3]["voltage_dc"]) == pytest.approx(24.642)
    assert rows[-1]["charge_ff"] == ""  # not run: blank, not zero


def test_paper_table_passes_every_criterion():
    fid = evaluate_fidelity(paper_table(), PAPER_HYST)
    assert fid["all_pass"] and fid["passed"] == 6 and fid["evaluated"] == 6
    for letter in "abcdef":
        assert fid[letter]["pass"] is True and fid[letter]["failing"] == [] and fid[letter]["missing"] == []
    assert fid["d"]["reduction_percent"] == {"voltage_dc": pytest.approx(93.68, abs=0.01),
                                             "voltage_ff": pytest.approx(31.59, abs=0.01)}


def _only_failing(fid, letters):
    assert {k for k in "abcdef" if fid[k]["pass"] is False} == set(letters)


def test_criterion_a_charge_not_below_voltage():
    t = paper_table()
    t[25]["charge_dc"] = 3.5  # above voltage DC 3.446, still within x2 and still above charge_ff
    fid = evaluate_fidelity(t, PAPER_HYST)
    _only_failing(fid, "a")
    assert fid["a"]["failing"] == [{"f_hz": 25, "method": "charge_dc", "value": 3.5, "versus": "voltage_dc",
                                    "versus_value": 3.446}]


def test_criterion_b_and_c():
    t = paper_table()
    t[150]["charge_ff"] = 40.0  # worse than charge DC 32.1: fails (b), (c) and the factor of 2 (e)
    fid = evaluate_fidelity(t, PAPER_HYST)
    _only_failing(fid, "bce")
    assert [(x["f_hz"], x["method"]) for x in fid["b"]["failing"]] == [(150, "charge_ff")]
    assert fid["c"]["failing"][0]["versus"] == "voltage_ff"
    assert fid["e"]["failing"][0]["ratio"] == pytest.approx(40 / 3.698, abs=1e-3)


def test_criterion_c_alone():
    t = paper_table()
    t[10]["voltage_ff"] = 0.99  # voltage FF now beats charge FF 0.996 (and is within x2... no: 0.37)
    t[10]["charge_dc"] = 1.2
    fid = evaluate_fidelity(t, PAPER_HYST)
    assert fid["c"]["pass"] is False and fid["c"]["failing"][0]["versus"] == "voltage_ff"
    assert fid["e"]["pass"] is False  # 0.99 / 2.695 < 0.5


def test_criterion_d_reductions_at_75hz():
    t = paper_table()
    t[75]["charge_ff"] = 2.0  # -91.9 % vs voltage DC (ok) but only -12 % vs voltage FF
    fid = evaluate_fidelity(t, PAPER_HYST)
    _only_failing(fid, "d")
    assert fid["d"]["failing"] == [{"f_hz": 75, "method": "charge_ff", "versus": "voltage_ff",
                                    "reduction_percent": pytest.approx(12.13, abs=0.01), "required_percent": 25.0}]


def test_criterion_e_factor_two_boundaries():
    t = paper_table()
    t[100]["voltage_dc"] = 2 * 13.599  # exactly x2: inside
    t[200]["voltage_ff"] = 5.301 / 2.01  # just outside
    fid = evaluate_fidelity(t, PAPER_HYST)
    assert [(x["f_hz"], x["method"]) for x in fid["e"]["failing"]] == [(200, "voltage_ff")]


def test_criterion_f_hysteresis_tolerance():
    assert evaluate_fidelity(paper_table(), {"voltage": 8.8 * 1.149, "charge": 1.5 * 0.851})["f"]["pass"]
    fid = evaluate_fidelity(paper_table(), {"voltage": 8.43, "charge": 1.13})
    assert fid["f"]["pass"] is False
    assert [x["method"] for x in fid["f"]["failing"]] == ["charge_dc"]
    assert fid["f"]["failing"][0]["allowed"] == [1.275, 1.725]


def test_incomplete_table_is_not_evaluable_but_keeps_failures():
    t = {75: {"voltage_dc": 21.0, "charge_ff": 0.6}}
    fid = evaluate_fidelity(t, {})
    assert fid["a"]["pass"] is None and fid["f"]["pass"] is None
    assert fid["e"]["pass"] is False  # 0.6 vs 1.557 already fails, whatever the rest brings
    assert fid["evaluated"] == 1 and not fid["all_pass"]
    assert "75Hz voltage_ff" in fid["d"]["missing"]


def test_markdown_has_ratios_and_fidelity(tmp_path):
    t = paper_table()
    t[10]["voltage_dc"] = 6.018
    fid = evaluate_fidelity(t, PAPER_HYST)
    md = write_markdown(tmp_path / "table3.md", t, fid, meta={"params": "paper.yaml"},
                           hysteresis=PAPER_HYST).read_text()
    assert "| 10 | 6.018 (3.009, x2.00) |" in md
    assert "## Fidelity to the paper" in md
    assert "**(e) PASS**" in md and "**(a) PASS**" in md
    text = format_fidelity(evaluate_fidelity({10: {"voltage_dc": 7.0}}, {}))
    assert "FAIL" in text and "n/a (incomplete)" in text


def test_parser_registers_table3_and_report():
    from piezo_experiments.cli import build_parser

    p = build_parser()
    a = p.parse_args(["table3", "--out", "x", "--resume", "--params", "paper.yaml"])
    assert a.func is commands.cmd_table3 and a.resume and a.periods is None  # auto: the whole periods in 1 s
    a = p.parse_args(["report", "--out", "x"])
    assert a.func is commands.cmd_report


class _FakeSession:
    def __init__(self, *a, **k):
        self.closed = False

    def close(self):
        self.closed = True


def test_sweep_interrupt_then_resume(tmp_path, monkeypatch, capsys):
    """Ctrl-C keeps finished runs (results.json, partial CSV/MD, exit 130); --resume reuses them."""
    calls = []

    def fake_run(cfg, session, log_dir=None, **_):
        calls.append((cfg.drive, cfg.feedforward, cfg.frequency_hz))
        if len(calls) == 3 and fail["on"]:
            raise KeyboardInterrupt
        cfg.bag_dir.mkdir(parents=True, exist_ok=True)
        m = next(k for k, v in paper.METHODS.items() if v == (cfg.drive, cfg.feedforward))
        return {"rms_error_percent": paper.table3_row(cfg.frequency_hz)[m], "hysteresis_width_percent": 8.8,
                "bag": str(cfg.bag_dir), "frequency_hz": cfg.frequency_hz}

    fail = {"on": True}
    monkeypatch.setattr(sweep, "run_experiment", fake_run)
    monkeypatch.setattr(sweep, "GraphSession", _FakeSession)
    from piezo_experiments.cli import main

    out = tmp_path / "t3"
    rc = main(["table3", "--out", str(out), "--freqs", "10", "25"])
    assert rc == 130
    saved = json.loads((out / "results.json").read_text())
    assert sorted(saved["runs"]) == ["voltage_dc_10Hz", "voltage_ff_10Hz"]
    rows = list(csv.DictReader((out / "table3.csv").open()))
    assert rows[0]["voltage_dc"] and not rows[0]["charge_dc"]
    assert "Incomplete: 2 of" in (out / "table3.md").read_text()
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["interrupted"] is True

    fail["on"] = False
    calls.clear()
    assert main(["table3", "--out", str(out), "--freqs", "10", "25", "--resume"]) == 0
    assert len(calls) == 6  # the two finished runs were reused
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["runs_reused"] == 2 and last["runs_ran"] == 6
    assert [r["f_hz"] for r in last["table3"]] == [10, 25]
    assert last["table3"][1]["charge_ff"] == pytest.approx(0.877)
    assert last["fidelity"]["a"]["missing"]  # 50 Hz was not part of this sweep

    # A different measurement window invalidates the old runs.
    calls.clear()
    assert main(["table3", "--out", str(out), "--freqs", "10", "--resume", "--periods", "3"]) == 0
    assert len(calls) == 4


def test_progress_plain_lines_when_not_a_tty(capsys):
    p = Progress(2, "table3", enabled_tty=False)
    p.done("a")
    p.done("b")
    p.close()
    assert capsys.readouterr().out.splitlines() == ["[1/2] a", "[2/2] b"]


def test_fidelity_round_trips_through_json():
    # results.json and the JSON line carry the fidelity: nothing in it may be lost on the way.
    t = copy.deepcopy(paper_table())
    t[250]["charge_ff"] = 30.0    # x2.47 the paper: fails (e); above voltage_ff 13.4: fails (c)
    fid = evaluate_fidelity(t, PAPER_HYST)
    back = json.loads(json.dumps(fid))
    assert back == fid
    assert back["e"]["failing"] == [{"f_hz": 250, "method": "charge_ff", "value": 30.0, "paper": 12.168,
                                     "ratio": 2.465}]
    assert back["passed"] == 4 and back["c"]["pass"] is False


def test_rules_cover_the_criteria_and_the_cells():
    freqs = sorted(paper.TABLE3)
    assert set(RULES) == set("abcdef")
    assert len(RULES["a"][1](freqs)) == 6 and len(RULES["b"][1](freqs)) == 2 * 9 and len(RULES["e"][1](freqs)) == 44


def test_ilc_columns_have_one_name_per_statistic(tmp_path):
    # The same column name means the same statistic in table3.csv and table3_ilc.csv.
    assert ILC_COLUMNS == ("voltage_ilc_repeatable", "charge_ilc_repeatable", "voltage_ilc_raw", "charge_ilc_raw")
    rows = [{"f_hz": 10, **{m: 1.0 for m in paper.METHODS}, "voltage_ilc_repeatable": 0.2, "charge_ilc_repeatable": 0.1,
             "voltage_ilc_raw": 0.76, "charge_ilc_raw": 0.75}]
    path = write_csv(tmp_path / "t.csv", rows, COLUMNS + ILC_COLUMNS)
    header = path.read_text().splitlines()[0].split(",")
    assert "voltage_ilc" not in header and header[-4:] == list(ILC_COLUMNS)
