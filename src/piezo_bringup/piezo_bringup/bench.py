"""``make bench``: throughput, latency and cost benchmarks of the positioning graph.

Every figure that depends on how loaded this machine is comes as a ratio of two
measurements taken side by side in one run: each streaming trial of the full graph is
interleaved with a trial of a chain of trivial ``relay`` nodes (same message type, same
source, same hop count, same sink), so the transport's own limit is measured under the
same background load.

Measurements
------------
- Streaming throughput, per block size (256, 1024, 4096 by default): the highest sample
  rate the full graph (trajectory_generator -> feedforward (optimal inverse) -> amplifier
  -> tube_sim -> tracking_monitor, generator and tube_sim in real-time mode) sustains
  with zero DAQ underruns and zero lost blocks, and the same for the relay chain. The
  rate is bracketed with short trials (``--trial-s``, geometric doubling then
  bisection) and confirmed with a ``--confirm-s`` (60 s) trial unless ``--quick``.
- Latency per hop (p50, p99) from the header stamps every node puts on its output at
  publish time: hop = stamp(out) - stamp(the input block that let the node emit it),
  i.e. transport + executor wait + processing. The feedforward's preview window is
  excluded (its trigger is the block holding sample n + block - 1 + preview), the DAQ's
  deliberate FIFO wait is excluded (its hop is measured from max(arrival, due time)),
  the last hop is measured_position's publish -> the bench's subscriber.
- End-to-end latency, excluding the preview: stamp(measured n) - stamp(trigger block of
  the feedforward for n); "processing" leaves the DAQ FIFO residence (lead_s, by design)
  out as well.
- Batch speed: real-time factor of the full graph with ``realtime: false`` at 50 kS/s.
- Core costs (in process): the feedforward for 1 s of trajectory at 100 kS/s, and the
  simulator (tube + hysteresis + sensor) per sample.
- ``--soak``: a 10-minute trial of the full graph at the target rate.

Output: a Markdown table on stdout and in ``<out>/bench.md``, everything in
``<out>/bench.json``, and, as the last line on stdout, one JSON object with the headline
numbers. Every ROS process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a
ROS_DOMAIN_ID of the benchmark's own (``--domain-id``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

__all__ = [
    "RateSearch", "percentiles", "count_lost", "nice_rate", "hop_latencies", "relay_latencies", "cumulative_at",
    "format_table",
    "summarise", "main",
]

TARGETS = {"max_rate_sps": 200_000.0, "ratio": 0.5, "batch_realtime_factor": 20.0, "p99_hop_latency_ms": 2.0}
NAMESPACE = "/piezo"
TOPICS = ("desired_position", "amplifier_input", "drive", "measured_position")


# =========================================================================== pure parts
def percentiles(values, qs=(50, 99)) -> dict:
    """``{'p50': .., 'p99': .., 'n': ..}`` of ``values`` (NaN when empty); same units as the input."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    out = {f"p{q:g}": (float(np.percentile(arr, q)) if len(arr) else float("nan")) for q in qs}
    out["max"] = float(arr.max()) if len(arr) else float("nan")
    out["n"] = int(len(arr))
    return out


def nice_rate(rate: float, step: float = 1000.0) -> float:
    """Round a sample rate to a multiple of ``step`` (at least one step)."""
    return float(max(step, round(rate / step) * step))


def count_lost(first_samples, block: int) -> int:
    """Blocks missing between the lowest and highest ``first_sample`` seen (duplicates ignored)."""
    firsts = sorted(set(int(f) for f in first_samples))
    if len(firsts) < 2:
        return 0
    expected = (firsts[-1] - firsts[0]) // block + 1
    return int(expected - len(firsts))


def cumulative_at(events, t: float) -> int:
    """Largest cumulative count among ``(time, count)`` events at or before ``t`` (0 if none)."""
    best = 0
    for te, c in events:
        if te <= t and c > best:
            best = c
    return best


class RateSearch:
    """Highest passing rate: geometric steps from ``start`` until pass and fail bracket it, then bisection.

    ``next_rate()`` gives the rate to try (``None`` when done), ``report(rate, ok)`` the verdict.
    Done when ``hi / lo <= 1 + tolerance`` or after ``max_trials`` trials; ``best`` is the highest
    passing rate (``None`` if none passed, e.g. when even ``min_rate`` fails).
    """

    def __init__(self, start: float, factor: float = 2.0, tolerance: float = 0.1, max_trials: int = 7,
                 min_rate: float = 1000.0, max_rate: float = 1.0e7, step: float = 1000.0):
        if factor <= 1.0:
            raise ValueError("factor must be > 1")
        self.start, self.factor, self.tolerance = float(start), float(factor), float(tolerance)
        self.max_trials, self.min_rate, self.max_rate, self.step = int(max_trials), min_rate, max_rate, step
        self.lo: float | None = None  # highest pass
        self.hi: float | None = None  # lowest fail
        self.trials: list[tuple[float, bool]] = []

    @property
    def best(self) -> float | None:
        return self.lo

    @property
    def done(self) -> bool:
        return self.next_rate() is None

    def next_rate(self) -> float | None:
        if len(self.trials) >= self.max_trials:
            return None
        lo, hi = self.lo, self.hi
        if lo is None and hi is None:
            return nice_rate(min(max(self.start, self.min_rate), self.max_rate), self.step)
        if lo is None:  # only failures: step down
            if hi <= self.min_rate:
                return None
            return nice_rate(max(self.min_rate, hi / self.factor), self.step)
        if hi is None:  # only passes: step up
            if lo >= self.max_rate:
                return None
            return nice_rate(min(self.max_rate, lo * self.factor), self.step)
        if hi / lo <= 1.0 + self.tolerance:
            return None
        r = nice_rate(math.sqrt(lo * hi), self.step)
        if r <= lo or r >= hi:
            return None
        return r

    def report(self, rate: float, ok: bool) -> None:
        self.trials.append((float(rate), bool(ok)))
        if ok and (self.lo is None or rate > self.lo):
            self.lo = float(rate)
        if not ok and (self.hi is None or rate < self.hi):
            self.hi = float(rate)
        if self.lo is not None and self.hi is not None and self.hi <= self.lo:
            # An inconsistent (noisy) verdict: trust the newest one.
            if ok:
                self.hi = None
            else:
                self.lo = None


def hop_latencies(stamps: dict, block: int, preview: int, fs: float, window: set | None = None) -> dict:
    """Per-hop and end-to-end latencies [s] from header stamps.

    ``stamps[topic][first_sample] = (stamp_s, receive_s)`` for the four waveform topics.
    Returns lists keyed ``feedforward``, ``amplifier``, ``tube_sim`` (from max(arrival, due)),
    ``transport_measured`` (publish -> bench), ``e2e`` (excluding preview) and
    ``e2e_processing`` (also excluding the DAQ's FIFO residence), plus ``daq_fifo``.
    """
    dp, ai, dr, me = (stamps.get(t, {}) for t in TOPICS)
    keys = sorted(k for k in me if window is None or k in window)
    out = {k: [] for k in ("feedforward", "amplifier", "tube_sim", "transport_measured", "e2e", "e2e_processing",
                           "daq_fifo")}
    if not keys or not dp:
        return out
    first0 = min(dp)
    # DAQ clock origin: due(n) = t0 + (n - n_ref) / fs, t0 the earliest publish relative to the sample clock.
    n_ref = keys[0]
    t0 = min(me[n][0] - (n - n_ref) / fs for n in keys)
    for n in keys:
        trig_idx = n + block - 1 + preview
        trig = first0 + ((trig_idx - first0) // block) * block
        t_me = me[n][0]
        out["transport_measured"].append(me[n][1] - t_me)
        ff_lat = None
        if n in ai and trig in dp:
            ff_lat = ai[n][0] - dp[trig][0]
            out["feedforward"].append(ff_lat)
            out["e2e"].append(t_me - dp[trig][0])
        amp_lat = None
        if n in dr and n in ai:
            amp_lat = dr[n][0] - ai[n][0]
            out["amplifier"].append(amp_lat)
        if n in dr:
            due = t0 + (n - n_ref) / fs
            start = max(dr[n][0], due)
            daq = t_me - start
            out["tube_sim"].append(daq)
            out["daq_fifo"].append(start - dr[n][0])
            if ff_lat is not None and amp_lat is not None:
                out["e2e_processing"].append(ff_lat + amp_lat + daq)
    return out


def relay_latencies(stamps: dict, window: set | None = None) -> dict:
    """Per-hop latencies [s] of the relay chain, keyed like :func:`hop_latencies` (the relay in each place).

    A relay passes block n on as block n, so hop = stamp(out n) - stamp(in n): transport,
    executor wait and a republish, the floor under each hop of the graph.
    """
    dp, ai, dr, me = (stamps.get(t, {}) for t in TOPICS)
    keys = sorted(k for k in me if window is None or k in window)
    pairs = {"feedforward": (dp, ai), "amplifier": (ai, dr), "tube_sim": (dr, me)}
    out = {k: [b[n][0] - a[n][0] for n in keys if n in a and n in b] for k, (a, b) in pairs.items()}
    out["transport_measured"] = [me[n][1] - me[n][0] for n in keys]
    out["e2e"] = [me[n][0] - dp[n][0] for n in keys if n in dp]
    return out


def summarise(latencies: dict) -> dict:
    """Percentiles in ms of each list of :func:`hop_latencies`."""
    res = {}
    for k, v in latencies.items():
        p = percentiles([1e3 * x for x in v])
        res[k] = {"p50_ms": p["p50"], "p99_ms": p["p99"], "max_ms": p["max"], "n": p["n"]}
    return res


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def format_table(rows, header) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(c) for c in r) + " |")
    return "\n".join(lines)


# ====================================================================== ROS side
@dataclasses.dataclass
class TrialResult:
    kind: str            # graph | relay | batch | soak
    rate: float
    block: int
    duration_s: float
    ok: bool = False
    reason: str = ""
    measured_blocks: int = 0
    expected_blocks: float = 0.0
    lost_blocks: int = 0
    underruns: int = 0
    underruns_total: int = 0
    fifo_overflows: int = 0
    diag_events: dict = dataclasses.field(default_factory=dict)
    latency: dict = dataclasses.field(default_factory=dict)
    cpu_percent: dict = dataclasses.field(default_factory=dict)
    realtime_factor: float | None = None
    wall_s: float = 0.0
    lead_s: float = 0.0
    preview_samples: int = 0


class RemappedProcesses:
    """GraphProcesses with per-node topic remaps (the relay chain)."""

    def __new__(cls, specs, namespace, params_files, env, log_dir, remaps):
        from piezo_bringup.launcher import GraphProcesses

        class _P(GraphProcesses):
            def command(self, spec):
                cmd = super().command(spec)
                for src, dst in remaps.get(spec.name, {}).items():
                    cmd += ["-r", f"{src}:={dst}"]
                return cmd

        return _P(specs, namespace, params_files, env=env, log_dir=log_dir)


def _cpu_ticks(pid: int) -> float:
    """CPU time (user + system) of a process [s]."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _cpu_snapshot(procs) -> tuple[float, dict]:
    """(monotonic time, CPU time of each node [s]) for :func:`_cpu_percent`."""
    return time.monotonic(), {n: _cpu_ticks(p.pid) for n, p in procs.procs.items()}


def _cpu_percent(start, end) -> dict:
    """CPU share of each node between two :func:`_cpu_snapshot` [% of one core]."""
    (t0, c0), (t1, c1) = start, end
    return {n: round(100 * (c1[n] - c0[n]) / (t1 - t0), 1) for n in c0} if t1 > t0 else {}


class Probe:
    """The bench's own node: subscribes to the four waveform topics and /diagnostics."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("piezo_bench", namespace=NAMESPACE, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.subs = []
        self._thread = None
        self._stop = False

    def listen(self, topics=TOPICS):
        """Fresh subscriptions to ``topics`` and /diagnostics; returns the record dict they fill."""
        from diagnostic_msgs.msg import DiagnosticArray
        from piezo_waveform.ros_glue import waveform_qos

        from piezo_msgs.msg import Waveform

        self.unlisten()
        rec = {"stamps": {t: {} for t in TOPICS}, "diag": [], "first_measured_t": None}
        clock = time.time

        def on_wave(topic):
            box = rec["stamps"][topic]
            measured = topic == "measured_position"

            def cb(msg):
                now = clock()
                st = msg.header.stamp
                box[msg.first_sample] = (st.sec + 1e-9 * st.nanosec, now)
                if measured and rec["first_measured_t"] is None:
                    rec["first_measured_t"] = now
            return cb

        for t in topics:
            self.subs.append(self.node.create_subscription(Waveform, t, on_wave(t), waveform_qos()))

        def on_diag(msg):
            now = clock()
            for s in msg.status:
                vals = {kv.key: kv.value for kv in s.values}
                rec["diag"].append((now, s.name, vals))

        self.subs.append(self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 1000))
        return rec

    def unlisten(self):
        for s in self.subs:
            self.node.destroy_subscription(s)
        self.subs = []

    def start_spinning(self):
        self._stop = False

        def run():
            while not self._stop:
                self.executor.spin_once(timeout_sec=0.05)

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop_spinning(self):
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def close(self):
        self.stop_spinning()
        self.unlisten()
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def preview_samples(fs: float, params_files) -> int:
    """The feedforward's preview at ``fs`` with the parameters the graph uses (same design code)."""
    import yaml
    from piezo_feedforward.feedforward_node import PARAMETERS
    from piezo_feedforward.stream import design

    p = {k: v[0] for k, v in PARAMETERS.items()}
    for f in params_files:
        data = yaml.safe_load(Path(f).read_text()) or {}
        for key, section in data.items():
            if key in ("/**", "/**/feedforward"):
                p.update({k: v for k, v in section.get("ros__parameters", {}).items() if k in p})
    p.update(mode="optimal_inverse", model_file="table1_voltage", sample_rate_hz=fs)
    fir, _ = design(p)
    return int(fir.preview_samples)


class Bench:
    def __init__(self, args):
        from piezo_bringup.graph import default_params_file
        from piezo_bringup.launcher import localhost_environment

        self.args = args
        self.domain_id = args.domain_id
        self.env = localhost_environment(self.domain_id)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ["ROS_DOMAIN_ID"] = str(self.domain_id)
        base = default_params_file()
        self.params_files = [base, base.parent / "paper.yaml"]
        self.probe = Probe(self.domain_id)
        self.log_root = Path(args.out) / "logs"
        self._previews: dict = {}
        self.n_trial = 0

    def log(self, text: str) -> None:
        print(f"[bench] {text}", file=sys.stderr, flush=True)

    def preview(self, fs: float) -> int:
        if fs not in self._previews:
            self._previews[fs] = preview_samples(fs, self.params_files)
        return self._previews[fs]

    # ------------------------------------------------------------------ specs
    def _common(self, fs: float, block: int, realtime: bool, duration_s: float = 0.0):
        preview = self.preview(fs)
        prefill = 4
        lead = max(0.25, preview / fs + prefill * block / fs + self.args.lead_margin_s)
        overrides = {
            "trajectory_generator": {"sample_rate_hz": fs, "block_size": block, "realtime": realtime,
                                     "lead_s": round(lead, 4), "duration_s": duration_s, "start_sample": 0,
                                     "frequency_hz": 10.0},
            "feedforward": {"sample_rate_hz": fs, "block_size": block},
            "amplifier": {"sample_rate_hz": fs},
            "tube_sim": {"sample_rate_hz": fs, "block_period_samples": block, "realtime": realtime,
                         "prefill_blocks": prefill, "hysteresis_enabled": True},
            "tracking_monitor": {"sample_rate_hz": fs, "frequency_hz": 10.0},
        }
        return overrides, preview, lead

    def graph_procs(self, fs, block, realtime, duration_s, log_dir, probe_topics=TOPICS):
        from piezo_bringup.graph import positioning_graph
        from piezo_bringup.launcher import GraphProcesses

        overrides, preview, lead = self._common(fs, block, realtime, duration_s)
        extra = {t: 1 for t in probe_topics}   # the producers wait for the probe's readers too
        specs = positioning_graph("voltage", "optimal_inverse", overrides, extra_subscribers=extra)
        return GraphProcesses(specs, NAMESPACE, self.params_files, env=self.env, log_dir=log_dir), preview, lead

    def relay_procs(self, fs, block, log_dir):
        from piezo_bringup.graph import NodeSpec

        overrides, _, lead = self._common(fs, block, True)
        gen = dict(overrides["trajectory_generator"])
        # Readers of desired_position: relay_1, the monitor and the bench.
        gen.update(wait_for_subscribers=3, wait_for_topics=["amplifier_input:2", "drive:2"])
        chain = [("relay_feedforward", "desired_position", "amplifier_input"),
                 ("relay_amplifier", "amplifier_input", "drive"),
                 ("relay_tube_sim", "drive", "measured_position")]
        specs, remaps = [], {}
        for name, src, dst in chain:
            # Readers of each output: the next relay (or the monitor) and the bench.
            specs.append(NodeSpec("piezo_bringup", "relay", name, {"wait_for_subscribers": 2, "stamp_output": True}))
            remaps[name] = {"input": src, "output": dst}
        specs.append(NodeSpec("piezo_bringup", "tracking_monitor", "tracking_monitor",
                              dict(overrides["tracking_monitor"])))
        specs.append(NodeSpec("piezo_feedforward", "trajectory_generator", "trajectory_generator", gen))
        return RemappedProcesses(specs, NAMESPACE, self.params_files, self.env, log_dir, remaps), 0, lead

    # ---------------------------------------------------------------- trials
    def streaming_trial(self, kind: str, fs: float, block: int, window_s: float,
                        warmup_s: float | None = None) -> TrialResult:
        from piezo_bringup.launcher import GraphError, LifecycleClient

        self.n_trial += 1
        log_dir = self.log_root / f"{self.n_trial:03d}_{kind}_{block}_{int(fs)}"
        if kind == "relay":
            procs, preview, lead = self.relay_procs(fs, block, log_dir)
        else:
            procs, preview, lead = self.graph_procs(fs, block, True, 0.0, log_dir)
        res = TrialResult(kind=kind, rate=fs, block=block, duration_s=window_s, lead_s=lead, preview_samples=preview)
        rec = self.probe.listen()
        t_wall = time.monotonic()
        try:
            procs.start(LifecycleClient(self.probe.node, self.probe.executor).activate)
            self.probe.start_spinning()
            deadline = time.monotonic() + self.args.start_timeout_s
            while rec["first_measured_t"] is None:
                procs.check_alive()
                if time.monotonic() > deadline:
                    raise GraphError(f"no measured_position block within {self.args.start_timeout_s:.0f} s")
                time.sleep(0.05)
            t_start = rec["first_measured_t"] + (self.args.warmup_s if warmup_s is None else warmup_s)
            t_end = t_start + window_s
            while time.time() < t_start:
                time.sleep(0.02)
            cpu_start = _cpu_snapshot(procs)
            while time.time() < t_end + 0.3:   # grace for in-flight blocks and diagnostics
                procs.check_alive()
                time.sleep(0.1)
            res.cpu_percent = _cpu_percent(cpu_start, _cpu_snapshot(procs))
        except GraphError as exc:
            res.reason = f"graph error: {exc}"
            return res
        finally:
            self.probe.stop_spinning()
            procs.stop()
            res.wall_s = time.monotonic() - t_wall
        self._judge(res, rec, t_start, t_end, preview)
        return res

    def _judge(self, res: TrialResult, rec: dict, t_start: float, t_end: float, preview: int) -> None:
        fs, block, W = res.rate, res.block, res.duration_s
        me = rec["stamps"]["measured_position"]
        window = {n for n, (_, tr) in me.items() if t_start <= tr <= t_end}
        res.measured_blocks = len(window)
        res.expected_blocks = W * fs / block
        res.lost_blocks = count_lost(window, block)
        # Desired blocks the bench saw in the window's sample range but which never came out.
        if window:
            lo, hi = min(window), max(window)
            sent = {n for n in rec["stamps"]["desired_position"] if lo <= n <= hi}
            res.lost_blocks = max(res.lost_blocks, len(sent - set(me)))
        # Diagnostics: cumulative counts by node, in the window.
        events: dict = {}
        for t, name, vals in rec["diag"]:
            node = name.split(":")[0].rsplit("/", 1)[-1]
            for k, v in vals.items():
                try:
                    c = int(float(v))
                except ValueError:
                    continue
                events.setdefault((node, k), []).append((t, c))
        under = events.get(("tube_sim", "underrun"), []) + events.get(("tube_sim", "underruns"), [])
        res.underruns = cumulative_at(under, t_end) - cumulative_at(under, t_start)
        res.underruns_total = cumulative_at(under, float("inf"))
        over = events.get(("tube_sim", "fifo_overflow"), [])
        res.fifo_overflows = cumulative_at(over, t_end) - cumulative_at(over, t_start)
        counted = ("gap", "restart", "duplicate", "overlap", "fifo_overflow", "samples_missing", "bad_kind")
        res.diag_events = {f"{n}.{k}": cumulative_at(ev, t_end) - cumulative_at(ev, t_start)
                           for (n, k), ev in events.items() if any(c in k for c in counted)}
        res.diag_events = {k: v for k, v in res.diag_events.items() if v}
        res.latency = summarise(hop_latencies(rec["stamps"], block, preview, fs, window)) if res.kind != "relay" \
            else summarise(relay_latencies(rec["stamps"], window))
        deficit = res.expected_blocks - res.measured_blocks
        allowed = max(3.0, 0.02 * res.expected_blocks)
        reasons = []
        if res.measured_blocks == 0:
            reasons.append("no measured blocks in the window")
        if deficit > allowed:
            reasons.append(f"{res.measured_blocks} of {res.expected_blocks:.0f} blocks in the window (fell behind)")
        if res.lost_blocks:
            reasons.append(f"{res.lost_blocks} lost blocks")
        if res.underruns:
            reasons.append(f"{res.underruns} underruns")
        if res.fifo_overflows:
            reasons.append(f"{res.fifo_overflows} FIFO overflows")
        gaps = {k: v for k, v in res.diag_events.items() if "samples_missing" not in k}
        if gaps:
            reasons.append(f"stream events {gaps}")
        res.ok = not reasons
        res.reason = "; ".join(reasons) or "ok"

    def batch_trial(self, fs: float, block: int, signal_s: float) -> TrialResult:
        from piezo_bringup.launcher import GraphError, LifecycleClient

        self.n_trial += 1
        log_dir = self.log_root / f"{self.n_trial:03d}_batch_{block}_{int(fs)}"
        procs, preview, _ = self.graph_procs(fs, block, False, signal_s, log_dir, probe_topics=("measured_position",))
        res = TrialResult(kind="batch", rate=fs, block=block, duration_s=signal_s, preview_samples=preview)
        # Only the output: a Python reader of all four topics at 10x real time would cost the
        # graph a core's share and, falling behind a depth-1000 history, lose blocks itself.
        rec = self.probe.listen(topics=("measured_position",))
        total = -(-int(round(signal_s * fs)) // block)
        expected = total - -(-preview // block) - 1   # the last preview's worth never leaves the feedforward
        try:
            procs.start(LifecycleClient(self.probe.node, self.probe.executor).activate)
            self.probe.start_spinning()
            me = rec["stamps"]["measured_position"]
            deadline = time.monotonic() + self.args.start_timeout_s + 10 * signal_s
            last, last_change = -1, time.monotonic()
            cpu_start = cpu_end = None
            while True:
                procs.check_alive()
                time.sleep(0.05)
                if len(me) != last:
                    last, last_change = len(me), time.monotonic()
                    if cpu_start is None and me:   # CPU shares from the first measured block on
                        cpu_start = _cpu_snapshot(procs)
                    cpu_end = _cpu_snapshot(procs)
                idle = time.monotonic() - last_change
                if len(me) >= expected and idle > 0.5:
                    break
                if (len(me) and idle > 10) or time.monotonic() > deadline:
                    break
        except GraphError as exc:
            res.reason = f"graph error: {exc}"
            return res
        finally:
            self.probe.stop_spinning()
            procs.stop()
        if cpu_start is not None:
            res.cpu_percent = _cpu_percent(cpu_start, cpu_end)
        me = rec["stamps"]["measured_position"]
        res.measured_blocks, res.expected_blocks = len(me), expected
        res.lost_blocks = count_lost(me, block) + max(0, expected - len(me))
        if len(me) >= 2:
            times = sorted(tr for _, tr in me.values())
            # Signal between the first and the last measured block over the wall time between them.
            res.wall_s = times[-1] - times[0]
            res.realtime_factor = (len(me) - 1) * block / fs / res.wall_s if res.wall_s > 0 else None
        res.ok = res.lost_blocks == 0 and res.realtime_factor is not None
        res.reason = "ok" if res.ok else f"{res.lost_blocks} lost blocks"
        return res

    def close(self):
        self.probe.close()


# ================================================================= core costs
def core_costs(repeats: int = 5) -> dict:
    """Feedforward for 1 s at 100 kS/s (optimal inverse, 1024 segments) and the simulator's cost per sample."""
    import yaml
    from piezo_feedforward.feedforward_node import PARAMETERS
    from piezo_feedforward.lti_model import load_model
    from piezo_feedforward.stream import FeedforwardStream, design
    from piezo_plant_sim.sensor import InductiveSensor
    from piezo_plant_sim.tube import TubeActuator, default_hysteresis_config

    from piezo_bringup.graph import default_params_file

    fs, block = 100_000.0, 1024
    p = {k: v[0] for k, v in PARAMETERS.items()}
    base = default_params_file()
    for f in (base, base.parent / "paper.yaml"):
        for key, section in (yaml.safe_load(Path(f).read_text()) or {}).items():
            if key in ("/**", "/**/feedforward"):
                p.update({k: v for k, v in section.get("ros__parameters", {}).items() if k in p})
    p.update(mode="optimal_inverse", model_file="table1_voltage", sample_rate_hz=fs, block_size=block)
    fir, model = design(p)
    n = int(fs)
    y = 2.0 * np.sin(2 * np.pi * 10 * np.arange(n) / fs)
    ff_times = []
    for _ in range(repeats):
        st = FeedforwardStream(fir, block, 0, 630)
        t = time.perf_counter()
        for i in range(0, n, block):
            st.push(y[i:i + block])
        ff_times.append(time.perf_counter() - t)
    truth = load_model("table1_voltage").perturbed(resonance_shift=-0.01, damping_scale=1.3)
    drive = 20.0 * y / model.dc_gain()
    sim_times = []
    for _ in range(repeats):
        tube = TubeActuator(truth, fs, hysteresis_enabled=True, hysteresis_config=default_hysteresis_config())
        sensor = InductiveSensor(noise_rms_um=0.03, sample_rate_hz=fs)
        sensor.process(tube.process(drive[:block]))   # JIT warm-up
        t = time.perf_counter()
        for i in range(0, n, block):
            sensor.process(tube.process(drive[i:i + block]))
        sim_times.append(time.perf_counter() - t)
    return {"feedforward_1s_at_100ksps_ms": 1e3 * min(ff_times), "feedforward_1s_median_ms": 1e3 * float(
        np.median(ff_times)), "feedforward_preview_samples": int(fir.preview_samples),
        "feedforward_taps": int(len(fir.taps)),
        "simulator_ns_per_sample": 1e9 * min(sim_times) / n,
        "simulator_ns_per_sample_median": 1e9 * float(np.median(sim_times)) / n}


# ====================================================================== driver
def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m piezo_bringup.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/bench", help="output directory (bench.json, bench.md, logs/)")
    ap.add_argument("--blocks", default="256,1024,4096", help="block sizes, comma separated")
    ap.add_argument("--quick", action="store_true", help="skip the --confirm-s confirmation trials")
    ap.add_argument("--soak", action="store_true", help="also run a --soak-s trial of the graph at --soak-rate")
    ap.add_argument("--trial-s", type=float, default=10.0, help="measurement window of a search trial [s]")
    ap.add_argument("--confirm-s", type=float, default=60.0, help="measurement window of a confirmation [s]")
    ap.add_argument("--soak-s", type=float, default=600.0)
    ap.add_argument("--soak-rate", type=float, default=TARGETS["max_rate_sps"])
    ap.add_argument("--warmup-s", type=float, default=1.0, help="skipped after the first measured block [s]")
    ap.add_argument("--graph-start", type=float, default=200_000.0, help="first rate tried for the graph [S/s]")
    ap.add_argument("--relay-start", type=float, default=400_000.0, help="first rate tried for the relays [S/s]")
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
    ap.add_argument("--start-timeout-s", type=float, default=60.0)
    ap.add_argument("--skip-streaming", action="store_true")
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--domain-id", type=int,
                    default=int(os.environ.get("PIEZO_BENCH_DOMAIN_ID", 101 + os.getpid() % 100)),
                    help="ROS_DOMAIN_ID of every process (default: 101 + pid %% 100)")
    return ap.parse_args(argv)


def _trial_dict(r: TrialResult) -> dict:
    return dataclasses.asdict(r)


def run(args) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    blocks = [int(b) for b in args.blocks.split(",") if b.strip()]
    bench = Bench(args)
    results: dict = {"config": {k: v for k, v in vars(args).items()}, "streaming": {}, "trials": []}
    try:
        bench.log("core costs")
        results["core"] = core_costs()
        bench.log(f"core: {results['core']}")
        if not args.skip_streaming:
            for block in blocks:
                searches = {"graph": RateSearch(args.graph_start, args.factor, args.tolerance, args.max_trials),
                            "relay": RateSearch(args.relay_start, args.factor, args.tolerance, args.max_trials)}
                best_trial: dict = {"graph": None, "relay": None}
                # Interleaved: one graph trial, one relay trial, ... (same background load for both).
                while not all(s.done for s in searches.values()):
                    for kind, s in searches.items():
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
                results["streaming"][str(block)] = entry
                _write(out, results)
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
    finally:
        bench.close()
    results["summary"] = headline(results)
    _write(out, results)
    return results


def _worst_hop_p99(latency: dict) -> float | None:
    """The largest p99 [ms] over the hops (feedforward, amplifier, tube_sim, -> reader) of a summary."""
    hops = [latency.get(k, {}).get("p99_ms") for k in ("feedforward", "amplifier", "tube_sim", "transport_measured")]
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
        "p99_hop_latency_ms": _worst_hop_p99(lat),
        "relay_p99_hop_latency_ms": _worst_hop_p99(relay_lat),
        "latency_measured_at_sps": lat_trial["rate"] if lat_trial else g.get("latency_at_sps"),
        "e2e_p99_ms_excl_preview": lat.get("e2e", {}).get("p99_ms"),
        "e2e_processing_p99_ms": lat.get("e2e_processing", {}).get("p99_ms"),
        "feedforward_1s_at_100ksps_ms": core.get("feedforward_1s_at_100ksps_ms"),
        "simulator_ns_per_sample": core.get("simulator_ns_per_sample"),
        "confirmed": bool(g.get("confirmed")),
        "soak_ok": (results.get("soak") or {}).get("ok"),
    }


def _write(out: Path, results: dict) -> None:
    (out / "bench.json").write_text(json.dumps(results, indent=1, default=str))


def render(results: dict) -> str:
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
        ["graph / relay chain", h["ratio"], f">= {t['ratio']}", verdict(h["ratio"], t["ratio"])],
        [f"batch real-time factor at 50 kS/s, {h.get('batch_block')}-sample blocks", h["batch_realtime_factor"],
         f">= {t['batch_realtime_factor']:g}", verdict(h["batch_realtime_factor"], t["batch_realtime_factor"])],
    ]
    summary += [[f"batch real-time factor at 50 kS/s, {b_['block']}-sample blocks", b_["realtime_factor"], "", ""]
                for b_ in results.get("batch_trials", []) if b_["block"] != h.get("batch_block")]
    summary += [
        ["p99 per-hop latency, 1024 blocks [ms]", h["p99_hop_latency_ms"], f"<= {t['p99_hop_latency_ms']}",
         verdict(h["p99_hop_latency_ms"], t["p99_hop_latency_ms"], higher=False)],
        ["p99 per-hop latency of the relay chain, same rate [ms]", h.get("relay_p99_hop_latency_ms"), "", ""],
        ["feedforward, 1 s at 100 kS/s [ms]", h["feedforward_1s_at_100ksps_ms"], "", ""],
        ["simulator with hysteresis [ns/sample]", h["simulator_ns_per_sample"], "", ""],
        ["batch lost blocks", b.get("lost_blocks"), "0", ""],
    ]
    if results.get("soak"):
        s = results["soak"]
        summary.append([f"soak {s['duration_s']:.0f} s at {s['rate']:,.0f} S/s", s["reason"], "0 loss",
                        "met" if s["ok"] else "missed"])
    lines += ["Summary:", "", format_table(summary, ["figure", "value", "target", "verdict"]), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    results = run(args)
    text = render(results)
    Path(args.out, "bench.md").write_text(text + "\n")
    print(text, flush=True)
    print(json.dumps(results["summary"]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
