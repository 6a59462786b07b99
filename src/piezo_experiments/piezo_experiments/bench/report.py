"""The benchmark's headline numbers against their targets, and its Markdown."""

from __future__ import annotations

import math

from piezo_experiments.bench.node_costs import TABLE_HEADERS, table_rows
from piezo_experiments.bench.stats import format_table

__all__ = ["BATCH_TARGETS", "TARGETS", "headline", "render"]

# Issue 21's targets: the graph keeps >= 0.7 of the relay chain at every block size; batch runs
# >= 20x real time at 1024-sample blocks and >= 50x at 4096. Issue 23's: the DAQ driver + emulator
# sustain 500 kS/s on one axis and 250 kS/s per axis on two.
TARGETS = {"max_rate_sps": 200_000.0, "graph_relay_ratio": 0.7, "batch_realtime_factor": 20.0,
           "p99_hop_latency_ms": 2.0, "stall_return_s": 1.0, "daq_1axis_sps": 500_000.0,
           "daq_2axes_sps": 250_000.0, "view_cpu_percent": 10.0}
BATCH_TARGETS = {1024: 20.0, 4096: 50.0}


def _worst_hop(latency: dict, key: str = "p99_ms") -> float | None:
    """The largest ``key`` (p50_ms, p99_ms) over the hops (feedforward, amplifier, tube_sim, -> reader) of a summary."""
    hops = [latency.get(k, {}).get(key) for k in ("feedforward", "amplifier", "tube_sim", "transport_measured")]
    hops = [h for h in hops if h is not None and math.isfinite(h)]
    return max(hops) if hops else None


def headline(results: dict) -> dict:
    s = results.get("streaming", {}).get("1024", {})
    g, rl = s.get("graph", {}), s.get("relay", {})
    lat_trial = results.get("latency_trial")
    lat = lat_trial["latency"] if lat_trial else g.get("latency", {})
    relay_lat = (results.get("latency_trial_relay") or {}).get("latency", {})
    batch = results.get("batch") or {}
    by_block = {b["block"]: b.get("realtime_factor") for b in results.get("batch_trials", [])}
    core = results.get("core", {})
    return {
        "max_rate_sps": g.get("rate_sps"),
        "relay_max_rate_sps": rl.get("rate_sps"),
        "ratio": s.get("ratio"),
        "batch_realtime_factor": batch.get("realtime_factor"),
        "batch_block": batch.get("block"),
        "batch_realtime_factor_1024": by_block.get(1024),
        "p99_hop_latency_ms": _worst_hop(lat),
        "relay_p99_hop_latency_ms": _worst_hop(relay_lat),
        "latency_measured_at_sps": lat_trial["rate"] if lat_trial else g.get("latency_at_sps"),
        "e2e_p99_ms_excl_preview": lat.get("e2e", {}).get("p99_ms"),
        "e2e_processing_p99_ms": lat.get("e2e_processing", {}).get("p99_ms"),
        "feedforward_1s_at_100ksps_ms": core.get("feedforward_1s_at_100ksps_ms"),
        "simulator_ns_per_sample": core.get("simulator_ns_per_sample"),
        "confirmed": bool(g.get("confirmed")),
        "soak_ok": (results.get("soak") or {}).get("ok"),
        **_daq_headline(results.get("daq_driver")),
        **_daq_headline(results.get("daq_driver_2axes"), "daq_driver_2axes"),
        **_split_headline(results.get("split")),
    }


def _split_headline(split: dict | None) -> dict:
    """The two-host rows: rate at 1024 and 4096 across the link, its ratio to loopback, p99 per hop."""
    if not split or "skipped" in split:
        return {}
    e1, e4 = split.get("1024", {}), split.get("4096", {})
    lat = (split.get("latency_trial") or {}).get("latency", {})
    lat_d = (split.get("latency_trial_defaults") or {}).get("latency", {})
    return {"split_max_rate_sps": e1.get("rate_sps"), "split_ratio_to_loopback": e1.get("ratio_to_loopback"),
            "split_max_rate_sps_4096": e4.get("rate_sps"), "split_ratio_to_loopback_4096": e4.get("ratio_to_loopback"),
            "split_p99_hop_latency_ms": _worst_hop(lat),
            "split_p50_hop_latency_ms": _worst_hop(lat, "p50_ms"),
            "split_defaults_p99_hop_latency_ms": _worst_hop(lat_d),
            "split_defaults_ok_at_rate_1024": (e1.get("defaults_at_rate") or {}).get("ok"),
            "split_defaults_ok_at_rate_4096": (e4.get("defaults_at_rate") or {}).get("ok")}


def _daq_headline(d: dict | None, key: str = "daq_driver") -> dict:
    """A DAQ driver row (``key``): its highest sustained rate per axis, the emulator alone, their ratio, the load.

    With the run at 63 kS/s (underflows = fault trials) where there is one.
    """
    if not d:
        return {}
    out = {f"{key}_max_rate_sps": d.get("highest_sustained_hz"),
           f"{key}_short_trials_max_rate_sps": d.get("highest_in_short_trials_hz"),
           f"{key}_alone_sps": d.get("emulator_alone_sps"), f"{key}_ratio": d.get("ratio"),
           f"{key}_alone_median_sps": d.get("emulator_alone_median_sps"),
           f"{key}_alone_runs": d.get("emulator_alone_runs"), f"{key}_ratio_to_median": d.get("ratio_to_median"),
           f"{key}_load": d.get("load"), f"{key}_block": d.get("block_size_at_best"),
           f"{key}_confirm_s": d.get("confirm_s"), f"{key}_prefill_blocks": d.get("prefill_blocks")}
    at63 = d.get("at_confirm_hz") or {}
    if key == "daq_driver":
        out.update(daq_driver_63ksps_s=at63.get("duration_s"),
                   daq_driver_63ksps_underflows=(at63.get("faults") or []).count("ao_underflow") if at63 else None,
                   daq_driver_63ksps_ok=at63.get("ok"))
    return out


def _daq_rows(h: dict) -> list[list]:
    """Summary rows of the DAQ driver per axis count: the emulator alone, the driver against its target, the ratio."""
    rows = []
    for key, axes, target in (("daq_driver", 1, TARGETS["daq_1axis_sps"]),
                              ("daq_driver_2axes", 2, TARGETS["daq_2axes_sps"])):
        best, short = h.get(f"{key}_max_rate_sps"), h.get(f"{key}_short_trials_max_rate_sps")
        if best is None and short is None:
            continue
        what = "1 axis" if axes == 1 else f"{axes} axes, per axis"
        load = f"load {h.get(f'{key}_load')}"
        secs = h.get(f"{key}_confirm_s")
        span = f"{secs:g} s" if secs else "the confirmation"
        verdict = ("met" if best >= target else f"missed by {(target - best) / target:.0%}") if best else \
            f"not confirmed (short trials: {short})"
        rows += [[f"DAQ emulator alone, trivial client, {what}, {h.get(f'{key}_block')}-sample blocks [S/s] ({load})",
                  h.get(f"{key}_alone_sps"), "", "the pair's limit (the run before the driver's)"],
                 [f"DAQ emulator alone, same, median of {h.get(f'{key}_alone_runs')} runs in this search [S/s]",
                  h.get(f"{key}_alone_median_sps"), "", ""],
                 [f"DAQ driver + emulator, {what}: highest rate with 0 underflows for {span} "
                  f"[S/s] ({load})", best, f">= {target:,.0f}", verdict],
                 [f"DAQ driver / emulator alone, {what} (to the run before / to the median)",
                  f"{_fmt(h.get(f'{key}_ratio'))} / {_fmt(h.get(f'{key}_ratio_to_median'))}", "", ""]]
    if h.get("daq_driver_63ksps_s") is not None:
        rows.append([f"DAQ driver + emulator, {h.get('daq_driver_63ksps_s')} s at 63 kS/s: underflows",
                     h.get("daq_driver_63ksps_underflows"), "0",
                     {True: "met", False: "missed", None: "not measured"}[h.get("daq_driver_63ksps_ok")]])
    return rows


def _daq_lines(results: dict) -> list[str]:
    """Every DAQ trial next to the emulator-alone run before it (same rate, block size and axes; one run)."""
    rows = []
    for key in ("daq_driver", "daq_driver_2axes"):
        for t in (results.get(key) or {}).get("trials", []):
            alone = t.get("emulator_alone") or {}
            sps = alone.get("samples_per_s")
            rows.append([t["axes"], t["rate_hz"], t["block_size"], t["duration_s"],
                         "pass" if t["ok"] else ("fail (busy machine)" if t.get("inconclusive") else "fail"),
                         sps, round(t["rate_hz"] / sps, 3) if sps else None, t.get("writes_per_block"),
                         t["driver_cpu_pct"], t["emulator_cpu_pct"], t["others_cpu_pct"], t.get("load")])
    if not rows:
        return []
    return ["DAQ driver + emulator trials, each after the emulator alone (a trivial client, data-paced: its S/s is "
            "the pair's limit at that block size; rates per axis; cpu in % of one core; load = 1-minute load "
            "average):", "",
            format_table(rows, ["axes", "S/s", "block", "s", "driver", "alone S/s", "ratio", "writes/block",
                                "driver cpu", "emulator cpu", "others cpu", "load"]), ""]


def _view_lines(results: dict) -> list[str]:
    """The graph without the live view and with it (and a browser on its page), one trial after the other."""
    rows = []
    for t in results.get("view_trials") or []:
        watcher = t.get("view") or {}
        who = "without the view" if not watcher else (
            f"view + {'headless browser' if watcher.get('mode') == 'browser' else 'protocol client'} "
            f"({watcher.get('messages', 0)} messages{', ' + watcher['error'] if watcher.get('error') else ''})")
        e2e = (t.get("latency") or {}).get("e2e", {})
        rows.append([who, t["rate"], t["block"], t["duration_s"], t["underruns"],
                     (t.get("diag_events") or {}).get("tube_sim.late_dropped", 0), t["lost_blocks"],
                     _worst_hop(t.get("latency") or {}), e2e.get("p99_ms"),
                     (t.get("cpu_percent") or {}).get("live_view"),
                     "pass" if t["ok"] else t["reason"]])
    if not rows:
        return []
    return ["The live view's cost: the graph without the view, then with it and a browser on its page, one trial "
            "right after the other (same load); late = blocks tube_sim got after their due time; view cpu in % of "
            f"one core (target <= {TARGETS['view_cpu_percent']:g}):", "",
            format_table(rows, ["trial", "S/s", "block", "s", "underruns", "late", "lost", "p99 hop [ms]",
                                "p99 e2e [ms]", "view cpu %", "verdict"]), ""]


def _ratio(v) -> str:
    return f"x {v:.2f}" if v else ""


def _fmt(v) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def _okay(v) -> str:
    return {True: "ok", False: "failed", None: "not measured"}[v]


def _summary_rows(results: dict) -> list[list]:
    """The summary table: each headline figure against its target, with a verdict."""
    h = results.get("summary") or headline(results)
    t = TARGETS

    def verdict(v, target, higher=True):
        if v is None:
            return "not measured"
        ok = v >= target if higher else v <= target
        return "met" if ok else f"missed by {abs(v - target) / target:.0%}"

    b = results.get("batch") or {}
    summary = [
        ["sustained rate, 1024 blocks [S/s]", h["max_rate_sps"], f">= {t['max_rate_sps']:,.0f}",
         verdict(h["max_rate_sps"], t["max_rate_sps"])],
    ]
    ratio = t["graph_relay_ratio"]
    for block, entry in sorted(results.get("streaming", {}).items(), key=lambda kv: int(kv[0])):
        summary.append([f"graph / relay chain, {block}-sample blocks", entry.get("ratio"), f">= {ratio}",
                        verdict(entry.get("ratio"), ratio)])
    for b_ in sorted(results.get("batch_trials", []), key=lambda b_: b_["block"]):
        target = BATCH_TARGETS.get(b_["block"])
        summary.append([f"batch real-time factor at 50 kS/s, {b_['block']}-sample blocks", b_["realtime_factor"],
                        f">= {target:g}" if target else "", verdict(b_["realtime_factor"], target) if target else ""])
    summary += [
        ["p99 per-hop latency, 1024 blocks [ms]", h["p99_hop_latency_ms"], f"<= {t['p99_hop_latency_ms']}",
         verdict(h["p99_hop_latency_ms"], t["p99_hop_latency_ms"], higher=False)],
        ["p99 per-hop latency of the relay chain, same rate [ms]", h.get("relay_p99_hop_latency_ms"), "", ""],
        ["feedforward, 1 s at 100 kS/s [ms]", h["feedforward_1s_at_100ksps_ms"], "", ""],
        ["simulator with hysteresis [ns/sample]", h["simulator_ns_per_sample"], "", ""],
        ["batch lost blocks", b.get("lost_blocks"), "0", ""],
    ]
    summary += _daq_rows(h)
    if h.get("split_max_rate_sps") is not None or h.get("split_p99_hop_latency_ms") is not None:
        summary += [
            ["two hosts, 1024 blocks [S/s] (ratio to loopback, same run)", h.get("split_max_rate_sps"),
             "", _ratio(h.get("split_ratio_to_loopback"))],
            ["two hosts, 4096 blocks [S/s] (ratio to loopback, same run)", h.get("split_max_rate_sps_4096"),
             "", _ratio(h.get("split_ratio_to_loopback_4096"))],
            ["two hosts, p50 / p99 per-hop latency [ms]",
             f"{_fmt(h.get('split_p50_hop_latency_ms'))} / {_fmt(h.get('split_p99_hop_latency_ms'))}", "", ""],
            ["two hosts, Fast DDS defaults at the same rates (1024 / 4096)",
             f"{_okay(h.get('split_defaults_ok_at_rate_1024'))} / {_okay(h.get('split_defaults_ok_at_rate_4096'))}",
             "", f"p99 {_fmt(h.get('split_defaults_p99_hop_latency_ms'))} ms"],
        ]
    view = [t for t in results.get("view_trials") or [] if t.get("view")]
    if view:
        cpu = (view[-1].get("cpu_percent") or {}).get("live_view")
        summary.append(["live view node with a browser at 63 kS/s [% of a core]", cpu,
                        f"<= {t['view_cpu_percent']:g}", verdict(cpu, t["view_cpu_percent"], higher=False)])
    if results.get("soak"):
        s = results["soak"]
        summary.append([f"soak {s['duration_s']:.0f} s at {s['rate']:,.0f} S/s", s["reason"], "0 loss",
                        "met" if s["ok"] else "missed"])
    return summary


def _node_cost_lines(costs: dict | None) -> list[str]:
    """The per-node table: CPU per block of each graph node's block path next to the relay node's."""
    if not costs:
        return []
    if "error" in costs:
        return [f"CPU per block per node: not measured ({costs['error'][-300:]})", ""]
    return [f"CPU per block of each node's block path (us; in process at {costs['sample_rate_hz']:,.0f} S/s, "
            "without the middleware, which a graph node and a relay pay alike; core = the pure kernel, glue = the "
            f"rest of the callback; lowest of {costs['repeats']} passes of {costs['signal_s']:g} s of signal; "
            "wake-up = one executor wake-up with nothing to do, paid per callback on top):", "",
            format_table(table_rows(costs), TABLE_HEADERS), ""]


def render(results: dict) -> str:
    """bench.md's section: streaming throughput, latency, CPU per node and the summary against the targets."""
    lines = ["## Benchmarks (`make bench`)", ""]
    rows = []
    for block, e in results.get("streaming", {}).items():
        g, rl = e["graph"], e["relay"]
        rows.append([int(block), g.get("rate_sps"), rl.get("rate_sps"), e.get("ratio"),
                     {True: "60 s ok", False: "failed", None: "search only"}[g.get("confirmed")]])
    if rows:
        lines += ["Streaming throughput (S/s; 0 underruns and 0 lost blocks; ratio = graph / relay chain, "
                  "measured interleaved in one run):", "",
                  format_table(rows, ["block", "full graph", "relay chain", "ratio", "confirmation"]), ""]
    lat_rows = []
    for block, e in results.get("streaming", {}).items():
        lat = e["graph"].get("latency", {})
        for hop in ("feedforward", "amplifier", "tube_sim", "transport_measured", "e2e", "e2e_processing"):
            if hop in lat:
                lat_rows.append([int(block), e["graph"].get("latency_at_sps"), hop, lat[hop]["p50_ms"],
                                 lat[hop]["p99_ms"], lat[hop]["max_ms"]])
    for key, label in (("latency_trial", "graph"), ("latency_trial_relay", "relay chain")):
        lt = results.get(key)
        if lt:
            for hop, v in lt["latency"].items():
                if hop != "daq_fifo":
                    lat_rows.append([f"{lt['block']} ({label}, latency trial)", lt["rate"], hop, v["p50_ms"],
                                     v["p99_ms"], v["max_ms"]])
    if lat_rows:
        lines += ["Latency from header stamps (ms; feedforward and e2e exclude the preview window, tube_sim "
                  "excludes the DAQ FIFO wait, e2e_processing excludes both):", "",
                  format_table(lat_rows, ["block", "at S/s", "hop", "p50", "p99", "max"]), ""]
    cpu_rows = []
    for block, e in results.get("streaming", {}).items():
        for kind in ("graph", "relay"):
            for node, pct in (e[kind].get("cpu_percent") or {}).items():
                cpu_rows.append([int(block), kind, e[kind].get("latency_at_sps"), node, pct])
    if cpu_rows:
        lines += ["CPU per node at the highest passing rate (% of one core):", "",
                  format_table(cpu_rows, ["block", "chain", "S/s", "node", "cpu %"]), ""]
    lines += _node_cost_lines(results.get("node_costs"))
    lines += _daq_lines(results)
    lines += _view_lines(results)
    summary = _summary_rows(results)
    lines += ["Summary:", "", format_table(summary, ["figure", "value", "target", "verdict"]), ""]
    return "\n".join(lines)
