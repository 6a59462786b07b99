"""The pure parts of ``piezo_experiments.bench``: statistics, rate search, loss counting, latencies, report."""

import math

import pytest
from piezo_experiments.bench.report import headline, render
from piezo_experiments.bench.stats import (
    RateSearch,
    count_lost,
    cumulative_at,
    format_table,
    hop_latencies,
    nice_rate,
    percentiles,
    relay_latencies,
    summarise,
)


def run_search(search: RateSearch, limit: float) -> list:
    tried = []
    while (r := search.next_rate()) is not None:
        tried.append(r)
        search.report(r, r <= limit)
    return tried


def test_percentiles():
    p = percentiles(list(range(1, 101)))
    assert p["p50"] == pytest.approx(50.5)
    assert p["p99"] == pytest.approx(99.01)
    assert p["max"] == 100 and p["n"] == 100
    empty = percentiles([None, float("nan")])
    assert empty["n"] == 0 and math.isnan(empty["p50"])


def test_nice_rate():
    assert nice_rate(123_456) == 123_000
    assert nice_rate(10) == 1000


def test_search_brackets_up_then_bisects():
    s = RateSearch(200_000, factor=2, tolerance=0.1, max_trials=20)
    tried = run_search(s, limit=330_000)
    assert tried[:2] == [200_000, 400_000]
    assert s.best <= 330_000
    assert s.hi / s.best <= 1.1
    assert s.best >= 300_000


def test_search_steps_down_when_start_fails():
    s = RateSearch(200_000, factor=2, tolerance=0.1, max_trials=20)
    tried = run_search(s, limit=70_000)
    assert tried[:3] == [200_000, 100_000, 50_000]
    assert 63_000 <= s.best <= 70_000


def test_search_respects_trial_budget_and_min_rate():
    s = RateSearch(200_000, max_trials=3)
    assert len(run_search(s, limit=1e12)) == 3
    assert s.best == 800_000
    never = RateSearch(4000, min_rate=1000, max_trials=50)
    run_search(never, limit=0)
    assert never.best is None and never.done


def test_search_noisy_verdict_trusts_newest():
    s = RateSearch(100_000)
    s.report(100_000, True)
    s.report(50_000, False)   # contradicts the pass above
    assert s.lo is None and s.hi == 50_000


def test_count_lost():
    assert count_lost([0, 1024, 2048, 3072], 1024) == 0
    assert count_lost([0, 1024, 3072, 3072], 1024) == 1
    assert count_lost([5 * 256], 256) == 0


def test_cumulative_at():
    ev = [(1.0, 1), (2.0, 3), (5.0, 4)]
    assert cumulative_at(ev, 0.5) == 0
    assert cumulative_at(ev, 2.0) == 3
    assert cumulative_at(ev, 10) - cumulative_at(ev, 1.5) == 3


def test_hop_latencies_pairs_by_first_sample_and_excludes_preview():
    fs, block, preview = 1000.0, 10, 25
    dp, ai, dr, me = {}, {}, {}, {}
    for k in range(20):
        n = 10 * k
        t = 100.0 + n / fs            # generator stamps on the sample clock
        dp[n] = (t, t + 0.0005)
    for k in range(15):
        n = 10 * k
        trig = n + block - 1 + preview                 # the block holding the last sample the FIR needs
        trig_first = (trig // block) * block
        ai[n] = (dp[trig_first][0] + 0.002, 0)        # 2 ms feedforward hop
        dr[n] = (ai[n][0] + 0.001, 0)                 # 1 ms amplifier hop
        due = 200.0 + n / fs                          # the DAQ plays long after the drive arrived
        me[n] = (due + 0.0003, due + 0.0008)
    lat = hop_latencies({"desired_position": dp, "amplifier_input": ai, "drive": dr, "measured_position": me},
                        block, preview, fs)
    s = summarise(lat)
    assert s["feedforward"]["p50_ms"] == pytest.approx(2.0)
    assert s["amplifier"]["p50_ms"] == pytest.approx(1.0)
    # The DAQ clock origin comes from the blocks themselves: every block is equally late.
    assert s["tube_sim"]["max_ms"] == pytest.approx(0.0, abs=1e-6)
    assert s["transport_measured"]["p50_ms"] == pytest.approx(0.5)
    assert s["e2e_processing"]["p50_ms"] == pytest.approx(3.0)
    assert s["daq_fifo"]["p50_ms"] > 1000


def test_hop_latencies_window_and_empty():
    assert all(v == [] for v in hop_latencies({}, 10, 0, 1000.0).values())
    me = {0: (1.0, 1.001), 10: (1.01, 1.011)}
    lat = hop_latencies({"desired_position": {0: (0.9, 0.9)}, "measured_position": me}, 10, 0, 1000.0, window={10})
    assert len(lat["transport_measured"]) == 1


def test_format_table():
    text = format_table([[1024, 200000.0, None, 0.51234]], ["block", "rate", "x", "ratio"])
    lines = text.splitlines()
    assert lines[0] == "| block | rate | x | ratio |"
    assert lines[2] == "| 1024 | 200,000 | - | 0.512 |"


def test_relay_latencies_pair_each_block_with_itself_hop_by_hop():
    # stamps[topic][n] = (publish stamp, bench receive time)
    st = {"desired_position": {0: (10.0, 10.1), 1024: (11.0, 11.1)},
          "amplifier_input": {0: (10.001, 10.2), 1024: (11.003, 11.2)},
          "drive": {0: (10.003, 10.3), 1024: (11.004, 11.3)},
          "measured_position": {0: (10.006, 10.0065), 1024: (11.0045, 11.0050)}}
    lat = relay_latencies(st)
    assert lat["feedforward"] == pytest.approx([0.001, 0.003])
    assert lat["amplifier"] == pytest.approx([0.002, 0.001])
    assert lat["tube_sim"] == pytest.approx([0.003, 0.0005])
    assert lat["transport_measured"] == pytest.approx([0.0005, 0.0005])
    assert lat["e2e"] == pytest.approx([0.006, 0.0045])
    assert relay_latencies(st, window={1024})["feedforward"] == pytest.approx([0.003])


def test_daq_driver_row_counts_underflows_and_shows_in_the_summary():
    at63 = {"duration_s": 60.0, "faults": ["ao_underflow"], "ok": False}
    results = {"daq_driver": {"highest_sustained_hz": 252_000.0, "highest_in_short_trials_hz": 276_000.0,
                              "at_confirm_hz": at63, "prefill_blocks": 4}}
    h = headline(results)
    assert h["daq_driver_max_rate_sps"] == 252_000.0
    assert h["daq_driver_63ksps_underflows"] == 1 and h["daq_driver_63ksps_ok"] is False
    text = render(results)
    assert "highest rate with 0 underflows" in text and "| missed" in text
    at63.update(faults=[], ok=True)
    assert headline(results)["daq_driver_63ksps_underflows"] == 0
    assert "daq_driver_max_rate_sps" not in headline({})


class _FakeBench:
    """Trials that pass up to a per-kind limit [S/s], logged in the order they ran."""

    def __init__(self, limits: dict):
        self.limits, self.tried = limits, []

    def streaming_trial(self, kind, rate, block, duration_s, *args, **kwargs):
        from piezo_experiments.bench.trials import TrialResult
        self.tried.append((kind, rate))
        return TrialResult(kind, rate, block, duration_s, ok=rate <= self.limits[kind], reason="fake")

    def log(self, text):
        pass


def test_the_graph_search_starts_at_the_target_share_of_the_relay_rate_of_the_same_run():
    from piezo_experiments.bench.cli import _streaming_block, parse_args, split_start_rate
    args = parse_args(["--quick", "--relay-start", "400000"])
    bench = _FakeBench({"relay": 150_000.0, "graph": 60_000.0})
    results = {"trials": [], "streaming": {}}
    entry = _streaming_block(bench, args, 1024, results)
    # The relay chain alone until a rate passes: 400k and 200k fail, 100k passes.
    assert bench.tried[:3] == [("relay", 400_000.0), ("relay", 200_000.0), ("relay", 100_000.0)]
    # The graph's first rate is 0.7 of that 100k; from then on graph and relay alternate.
    assert bench.tried[3] == ("graph", 70_000.0)
    assert [k for k, _ in bench.tried[3:7]] == ["graph", "relay", "graph", "relay"]
    assert 54_000 <= entry["graph"]["rate_sps"] <= 60_000
    assert 136_000 <= entry["relay"]["rate_sps"] <= 150_000
    results["streaming"]["1024"] = entry
    # The two-host search starts where the loopback graph ended, not at a fixed guess.
    assert split_start_rate(args, results, 1024) == entry["graph"]["rate_sps"]
    assert split_start_rate(parse_args(["--graph-start", "123000"]), results, 1024) == 123_000.0


def test_the_summary_judges_the_ratio_at_every_block_size_and_batch_per_block():
    def entry(ratio):
        return {"graph": {"rate_sps": 100_000.0}, "relay": {"rate_sps": 100_000.0 / ratio if ratio else None},
                "ratio": ratio}

    results = {"streaming": {"256": entry(0.71), "1024": entry(0.65), "4096": entry(None)},
               "batch_trials": [{"block": 1024, "realtime_factor": 25.0, "ok": True},
                                {"block": 4096, "realtime_factor": 40.0, "ok": True}]}
    text = render(results)
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("|")}
    assert "met" in rows["graph / relay chain, 256-sample blocks"]
    assert "missed by 7%" in rows["graph / relay chain, 1024-sample blocks"]
    assert "not measured" in rows["graph / relay chain, 4096-sample blocks"]
    assert "met" in rows["batch real-time factor at 50 kS/s, 1024-sample blocks"]
    assert "missed by 20%" in rows["batch real-time factor at 50 kS/s, 4096-sample blocks"]
