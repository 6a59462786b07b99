"""``make bench``: throughput, latency, stall recovery and cost benchmarks of the positioning graph.

Every figure that depends on how loaded this machine is comes as a ratio of two measurements taken
side by side in one run: each streaming trial of the full graph is interleaved with a trial of a
chain of trivial ``relay`` nodes (same message type, same source, same hop count, same sink), so
the transport's own limit is measured under the same background load.

Measurements
------------
- Streaming throughput, per block size (256, 1024, 4096 by default): the highest sample rate the
  full graph (trajectory_generator -> feedforward (optimal inverse) -> amplifier -> tube_sim ->
  tracking_monitor, all real time) sustains with zero DAQ underruns and zero lost blocks, and the
  same for the relay chain; bracketed with short trials (``--trial-s``), confirmed with a
  ``--confirm-s`` (60 s) trial unless ``--quick``.
- Latency per hop (p50, p99) from the header stamps every node puts on its output at publish time
  (the feedforward's preview and the DAQ's deliberate FIFO wait excluded).
- Stall recovery: one node SIGSTOPped for ``--stall-s`` (3 s) at 200 kS/s, then SIGCONT: the
  underruns and late drops the DAQ counts, blocks lost before the stall (0), and the time until the
  DAQ's lead (``lead_ms`` on /diagnostics) is back to 80 % of its value before the stall.
- Batch speed: real-time factor of the full graph with ``realtime: false`` at 50 kS/s.
- Core costs (in process): the feedforward for 1 s at 100 kS/s, and the simulator per sample.
- CPU per block of each node's block path (in process, without the middleware; at every block size,
  ``--node-cost-rate``): feedforward, amplifier and tube_sim, the core's share and the glue's, next
  to the relay node (``piezo_experiments.bench.node_costs``).
- ``--soak``: a 10-minute trial of the full graph at the target rate.
- The live view's cost (``piezo_experiments.bench.view_trials``): the graph at 63 kS/s without the
  view, then with it and a headless browser on its page, side by side: underruns, late drops, lost
  blocks, p99 latency, and the view node's CPU share (target 10 % of a core).
- Two hosts (``piezo_bringup.hosts``; the whole benchmark then runs on host A of a rig it makes, and
  the loopback trials above run there with every node on host A): the same streaming search with the
  hardware side (amplifier, tube_sim) on host B across the link, per ``--split-blocks``; per-hop
  latency across the link; and the best split rate again with Fast DDS's defaults instead of the
  shipped profile. The split rate is reported as a ratio to the loopback graph rate of the same run.
- DAQ driver (``piezo_daq.bench``), on one axis and on two: the highest rate per axis ``daq_driver``'s
  I/O path (the real ``nidaqmx`` client over gRPC) and ``daq_emulator`` (wall-clock card, amplifier and
  tube behind it) sustain with zero underflows, confirmed for ``--confirm-s``; each trial right after
  the emulator alone with a trivial client (write one block, read one block, as fast as it goes: the
  pair's limit), and their ratio; and a ``--confirm-s`` run at 63 kS/s in 1024-sample blocks.

Output: a Markdown table on stdout and in ``<out>/bench.md``, everything in ``<out>/bench.json``, and,
as the last line on stdout, one JSON object with the headline numbers. Every ROS process runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of the benchmark's own (``--domain-id``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

from piezo_bringup.hosts import RIG_ENV, run_split
from piezo_daq.bench import sustained_rate

from piezo_experiments.bench.costs import core_costs
from piezo_experiments.bench.node_costs import node_costs
from piezo_experiments.bench.report import TARGETS, headline, render
from piezo_experiments.bench.stats import RateSearch, nice_rate
from piezo_experiments.bench.trials import Bench, TrialResult
from piezo_experiments.bench.view_trials import view_trials

__all__ = ["main", "parse_args", "run"]


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m piezo_experiments.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/bench", help="output directory (bench.json, bench.md, logs/)")
    ap.add_argument("--blocks", default="256,1024,4096", help="block sizes, comma separated")
    ap.add_argument("--quick", action="store_true", help="skip the --confirm-s confirmation trials")
    ap.add_argument("--soak", action="store_true", help="also run a --soak-s trial of the graph at --soak-rate")
    ap.add_argument("--trial-s", type=float, default=10.0, help="measurement window of a search trial [s]")
    ap.add_argument("--confirm-s", type=float, default=60.0, help="measurement window of a confirmation [s]")
    ap.add_argument("--soak-s", type=float, default=600.0)
    ap.add_argument("--soak-rate", type=float, default=TARGETS["max_rate_sps"])
    ap.add_argument("--warmup-s", type=float, default=1.0, help="skipped after the first measured block [s]")
    ap.add_argument("--relay-start", type=float, default=400_000.0, help="first rate tried for the relays [S/s]")
    ap.add_argument("--graph-start", type=float, default=None,
                    help="first rate tried for the graph [S/s]; default: --graph-start-ratio times the relay "
                         "chain's highest passing rate so far at the same block size, in the same run")
    ap.add_argument("--graph-start-ratio", type=float, default=TARGETS["graph_relay_ratio"],
                    help="the graph's first rate as a share of the relay chain's (default: the target ratio)")
    ap.add_argument("--factor", type=float, default=2.0, help="step of the bracketing phase")
    ap.add_argument("--tolerance", type=float, default=0.1, help="stop bisecting when hi/lo <= 1 + this")
    ap.add_argument("--max-trials", type=int, default=6, help="search trials per block size and chain")
    ap.add_argument("--latency-rate", type=float, default=TARGETS["max_rate_sps"],
                    help="rate of the 1024-block latency trial [S/s]; 0 skips it (then latency is taken "
                    "from the highest passing 1024-block trial)")
    ap.add_argument("--latency-s", type=float, default=30.0,
                    help="measurement window of each latency trial (graph, then relay chain) [s]")
    ap.add_argument("--latency-warmup-s", type=float, default=5.0,
                    help="latency trials: skipped after the first measured block, so that the start-up "
                         "backlog (first calls, JIT, discovery) has drained [s]")
    ap.add_argument("--batch-rate", type=float, default=50_000.0)
    ap.add_argument("--batch-s", type=float, default=60.0, help="signal length of the batch run [s]")
    ap.add_argument("--batch-blocks", default="1024,4096", help="block sizes of the batch runs, comma separated")
    ap.add_argument("--lead-margin-s", type=float, default=0.1,
                    help="generator lead beyond the feedforward preview + DAQ prefill [s]")
    ap.add_argument("--node-cost-rate", type=float, default=TARGETS["max_rate_sps"],
                    help="sample rate of the per-node CPU-per-block table (in process, at --blocks) [S/s]")
    ap.add_argument("--start-timeout-s", type=float, default=60.0)
    ap.add_argument("--skip-streaming", action="store_true")
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--stall-s", type=float, default=3.0,
                    help="stall trial: how long a node is SIGSTOPped [s]; 0 skips")
    ap.add_argument("--stall-rate", type=float, default=TARGETS["max_rate_sps"], help="stall trial rate [S/s]")
    ap.add_argument("--stall-nodes", default="feedforward,amplifier,tube_sim",
                    help="nodes stalled, one trial each, comma separated")
    ap.add_argument("--skip-daq", action="store_true", help="skip the DAQ driver + emulator trials")
    ap.add_argument("--view-s", type=float, default=30.0,
                    help="live view trials: measurement window of each (without, then with a browser) [s]; 0 skips")
    ap.add_argument("--view-rate", type=float, default=63_000.0, help="live view trials' rate [S/s]")
    ap.add_argument("--skip-split", action="store_true", help="skip the two-host trials (they need root)")
    ap.add_argument("--split-blocks", default="1024,4096", help="block sizes of the two-host search")
    ap.add_argument("--daq-prefill-blocks", type=int, default=4, help="the DAQ driver's FIFO depth in blocks")
    ap.add_argument("--domain-id", type=int,
                    default=int(os.environ.get("PIEZO_BENCH_DOMAIN_ID", 101 + os.getpid() % 100)),
                    help="ROS_DOMAIN_ID of every process (default: 101 + pid %% 100)")
    return ap.parse_args(argv)


def _trial_dict(r: TrialResult) -> dict:
    return dataclasses.asdict(r)


def run(args) -> dict:
    """Every trial the arguments ask for, in order; the results (also written to OUT/bench.json)."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    blocks = [int(b) for b in args.blocks.split(",") if b.strip()]
    bench = Bench(args)
    results: dict = {"config": {k: v for k, v in vars(args).items()}, "streaming": {}, "trials": []}
    try:
        bench.log("core costs")
        results["core"] = core_costs()
        bench.log(f"core: {results['core']}")
        bench.log(f"node costs: CPU per block of each node's block path at {args.node_cost_rate:,.0f} S/s")
        try:
            results["node_costs"] = node_costs(blocks, args.node_cost_rate)
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            results["node_costs"] = {"error": str(exc)}
        bench.log(f"node costs: {results['node_costs']}")
        if not args.skip_streaming:
            for block in blocks:
                entry = _streaming_block(bench, args, block, results)
                results["streaming"][str(block)] = entry
                _write(out, results)
        if not args.skip_split:
            _split_trials(bench, args, results)
            _write(out, results)
        _fixed_rate_trials(bench, args, results, out)
        if args.view_s > 0:
            view_trials(bench, args, results)
            _write(out, results)
        if not args.skip_daq:
            _daq_trials(bench, args, results, out)
        _batch_trials(bench, args, results)
    finally:
        bench.close()
    results["summary"] = headline(results)
    _write(out, results)
    return results


def _daq_trials(bench: Bench, args, results: dict, out: Path) -> None:
    """The DAQ driver + emulator on one axis and on two, every trial right after the emulator alone (its limit)."""
    for key, axes, start in (("daq_driver", 1, TARGETS["daq_1axis_sps"]), ("daq_driver_2axes", 2,
                                                                           TARGETS["daq_2axes_sps"])):
        bench.log(f"daq driver, {axes} axis(es): highest rate with 0 underflows (driver I/O path + daq_emulator over "
                  "gRPC), each trial after the emulator alone with a trivial client")
        results[key] = d = sustained_rate(start_hz=start, axes=axes, trial_s=args.trial_s, confirm_s=args.confirm_s,
                                          quick=args.quick, prefill_blocks=args.daq_prefill_blocks,
                                          confirm_hz=63_000.0 if axes == 1 else None)
        bench.log(f"daq driver, {axes} axis(es): {d['highest_sustained_hz']} S/s per axis sustained "
                  f"(short trials {d['highest_in_short_trials_hz']}); emulator alone {d['emulator_alone_sps']} S/s; "
                  f"ratio {d['ratio']}; load {d['load']}"
                  + (f"; at 63 kS/s: {(d.get('at_confirm_hz') or {}).get('ok')}" if axes == 1 else ""))
        _write(out, results)


def _streaming_block(bench: Bench, args, block: int, results: dict) -> dict:
    """Highest rate of the graph and of the relay chain at one block size: search, then confirm."""
    searches = {"relay": RateSearch(args.relay_start, args.factor, args.tolerance, args.max_trials)}
    best_trial: dict = {"graph": None, "relay": None}
    # The relay chain first, until one rate passes; the graph then starts at the target share of it,
    # so its first trial answers "does it reach the target?" whatever this machine can do today.
    # From there on interleaved: one graph trial, one relay trial, ... (same background load).
    while not all(s.done for s in searches.values()):
        if "graph" not in searches and (searches["relay"].best is not None or searches["relay"].done):
            searches = {"graph": RateSearch(graph_start_rate(args, searches["relay"].best), args.factor,
                                            args.tolerance, args.max_trials), **searches}
            bench.log(f"graph block {block}: first rate {searches['graph'].next_rate():,.0f} S/s")
        for kind, s in list(searches.items()):
            rate = s.next_rate()
            if rate is None:
                continue
            r = bench.streaming_trial(kind, rate, block, args.trial_s)
            s.report(rate, r.ok)
            results["trials"].append(_trial_dict(r))
            if r.ok and (best_trial[kind] is None or rate >= best_trial[kind].rate):
                best_trial[kind] = r
            bench.log(f"{kind} block {block} at {rate:,.0f} S/s: {'PASS' if r.ok else 'FAIL'} "
                      f"({r.reason}; cpu {r.cpu_percent})")
    entry = {}
    for kind in ("graph", "relay"):
        entry[kind] = {"search_rate_sps": searches[kind].best, "confirmed": None,
                       "trials": searches[kind].trials}
    if not args.quick:
        for kind in ("graph", "relay"):
            rate = searches[kind].best
            for _attempt in range(3):
                if rate is None:
                    break
                r = bench.streaming_trial(kind, rate, block, args.confirm_s)
                results["trials"].append(_trial_dict(r))
                bench.log(f"confirm {kind} block {block} at {rate:,.0f} S/s for {args.confirm_s:.0f} s: "
                          f"{'PASS' if r.ok else 'FAIL'} ({r.reason})")
                if r.ok:
                    best_trial[kind] = r
                    entry[kind]["confirmed"] = True
                    break
                entry[kind]["confirmed"] = False
                rate = nice_rate(rate / (1 + args.tolerance))
            entry[kind]["rate_sps"] = rate if entry[kind]["confirmed"] else None
    else:
        for kind in ("graph", "relay"):
            entry[kind]["rate_sps"] = searches[kind].best
    for kind in ("graph", "relay"):
        bt = best_trial[kind]
        entry[kind]["latency"] = bt.latency if bt else {}
        entry[kind]["cpu_percent"] = bt.cpu_percent if bt else {}
        entry[kind]["latency_at_sps"] = bt.rate if bt else None
    g, rl = entry["graph"]["rate_sps"], entry["relay"]["rate_sps"]
    entry["ratio"] = (g / rl) if g and rl else None
    return entry


def graph_start_rate(args, relay_best: float | None) -> float:
    """The graph search's first rate: ``--graph-start``, or its target share of the relay chain's best.

    Without a passing relay rate (even its lowest trial failed) the relay's own start is the guess.
    """
    if args.graph_start is not None:
        return float(args.graph_start)
    return nice_rate(args.graph_start_ratio * (relay_best if relay_best else args.relay_start))


def split_start_rate(args, results: dict, block: int) -> float:
    """The two-host search's first rate: the loopback graph's rate at that block size, same run."""
    if args.graph_start is not None:
        return float(args.graph_start)
    graph = results.get("streaming", {}).get(str(block), {}).get("graph", {})
    loop = graph.get("rate_sps") or graph.get("search_rate_sps")
    return float(loop) if loop else graph_start_rate(args, None)


def _fixed_rate_trials(bench: Bench, args, results: dict, out: Path) -> None:
    """Latency at the target rate (graph, then the relay chain), the soak and the stall trials."""
    if args.latency_rate > 0:
        # Latency at a fixed rate (the target), not at the edge of saturation where queues are deep.
        bench.log(f"latency: graph and relay chain at {args.latency_rate:,.0f} S/s, 1024 blocks, "
                  f"{args.latency_s:.0f} s each")
        # The relay chain at the same rate, right after: the transport's and scheduler's own
        # per-hop latency under the same load, the floor under the graph's.
        for kind, key in (("graph", "latency_trial"), ("relay", "latency_trial_relay")):
            r = bench.streaming_trial(kind, args.latency_rate, 1024, args.latency_s, args.latency_warmup_s)
            results[key] = _trial_dict(r)
            bench.log(f"latency ({kind}): {'PASS' if r.ok else 'FAIL'} ({r.reason})")
    if args.soak:
        bench.log(f"soak: graph at {args.soak_rate:,.0f} S/s, 1024 blocks, {args.soak_s:.0f} s")
        r = bench.streaming_trial("soak", args.soak_rate, 1024, args.soak_s)
        results["soak"] = _trial_dict(r)
        bench.log(f"soak: {'PASS' if r.ok else 'FAIL'} ({r.reason})")
    if args.stall_s > 0:
        results["stall_trials"] = []
        for node in [n for n in args.stall_nodes.split(",") if n.strip()]:
            bench.log(f"stall: SIGSTOP {node} for {args.stall_s:g} s at {args.stall_rate:,.0f} S/s")
            r = bench.streaming_trial("stall", args.stall_rate, 1024, max(20.0, 4 * args.stall_s), stall=(node,
                                                                                                      args.stall_s))
            results["stall_trials"].append(_trial_dict(r))
            bench.log(f"stall {node}: {r.stall}")
            _write(out, results)


def _batch_trials(bench: Bench, args, results: dict) -> None:
    """Batch real-time factor per block size; the best passing one is the headline."""
    if not args.skip_batch:
        # Batch has no latency budget, so its block size is free: per-message rclpy overhead
        # (~0.4 ms per node and block) dominates at 1024 samples, a quarter of it at 4096.
        results["batch_trials"] = []
        for block in [int(b) for b in args.batch_blocks.split(",") if b.strip()]:
            bench.log(f"batch: {args.batch_s:.0f} s of signal at {args.batch_rate:,.0f} S/s, blocks of {block}")
            r = bench.batch_trial(args.batch_rate, block, args.batch_s)
            results["batch_trials"].append(_trial_dict(r))
            bench.log(f"batch: real-time factor {r.realtime_factor} ({r.reason}; cpu {r.cpu_percent})")
        passing = [b for b in results["batch_trials"] if b["ok"]]
        results["batch"] = max(passing, key=lambda b: b["realtime_factor"]) if passing else \
            (results["batch_trials"] or [None])[0]


def _split_trials(bench: Bench, args, results: dict) -> None:
    """The graph with the hardware side across the rig's link: rate per block size, latency, defaults."""
    if not bench.on_rig:
        results["split"] = {"skipped": "not on a two-host rig (needs root)"}
        return
    split: dict = {}
    for block in [int(b) for b in args.split_blocks.split(",") if b.strip()]:
        search = RateSearch(split_start_rate(args, results, block), args.factor, args.tolerance, args.max_trials)
        best = None
        while not search.done:
            rate = search.next_rate()
            if rate is None:
                break
            r = bench.streaming_trial("split", rate, block, args.trial_s, hosts="split")
            search.report(rate, r.ok)
            results["trials"].append(_trial_dict(r))
            bench.log(f"split block {block} at {rate:,.0f} S/s: {'PASS' if r.ok else 'FAIL'} ({r.reason})")
            if r.ok and (best is None or rate >= best.rate):
                best = r
        entry = {"search_rate_sps": search.best, "confirmed": None, "trials": search.trials}
        rate = search.best
        if not args.quick:
            for _attempt in range(3):
                if rate is None:
                    break
                r = bench.streaming_trial("split", rate, block, args.confirm_s, hosts="split")
                results["trials"].append(_trial_dict(r))
                bench.log(f"confirm split block {block} at {rate:,.0f} S/s: {'PASS' if r.ok else 'FAIL'} ({r.reason})")
                entry["confirmed"] = r.ok
                if r.ok:
                    best = r
                    break
                rate = nice_rate(rate / (1 + args.tolerance))
        entry["rate_sps"] = rate if (args.quick or entry["confirmed"]) else None
        loop = results.get("streaming", {}).get(str(block), {}).get("graph", {}).get("rate_sps")
        entry["loopback_rate_sps"] = loop
        entry["ratio_to_loopback"] = entry["rate_sps"] / loop if entry["rate_sps"] and loop else None
        entry["cpu_percent"] = best.cpu_percent if best else {}
        if entry["rate_sps"]:
            # The same rate with Fast DDS's defaults: what the profile buys at the edge.
            d = bench.streaming_trial("split", entry["rate_sps"], block, args.trial_s, hosts="split", profile=False)
            results["trials"].append(_trial_dict(d))
            entry["defaults_at_rate"] = {"ok": d.ok, "reason": d.reason, "lost_blocks": d.lost_blocks,
                                         "underruns": d.underruns}
            bench.log(f"split block {block} at {entry['rate_sps']:,.0f} S/s with Fast DDS defaults: "
                      f"{'PASS' if d.ok else 'FAIL'} ({d.reason})")
        split[str(block)] = entry
    if args.latency_rate > 0:
        for key, profile in (("latency_trial", True), ("latency_trial_defaults", False)):
            r = bench.streaming_trial("split", args.latency_rate, 1024, args.latency_s, args.latency_warmup_s,
                                      hosts="split", profile=profile)
            split[key] = _trial_dict(r)
            bench.log(f"split latency ({'profile' if profile else 'defaults'}): {'PASS' if r.ok else 'FAIL'} "
                      f"({r.reason})")
    results["split"] = split


def _write(out: Path, results: dict) -> None:
    (out / "bench.json").write_text(json.dumps(results, indent=1, default=str))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    if not args.skip_split and not os.environ.get(RIG_ENV):
        if os.geteuid() == 0:
            # The whole benchmark on host A of a rig: loopback trials there, split ones across its link.
            return run_split([sys.executable, "-m", "piezo_experiments.bench", *argv])
        print("[bench] not root: no two-host rig, the split rows are skipped", file=sys.stderr, flush=True)
        args.skip_split = True
    results = run(args)
    text = render(results)
    Path(args.out, "bench.md").write_text(text + "\n")
    print(text, flush=True)
    print(json.dumps(results["summary"]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
