"""The trials of ``make bench``: the graph or a relay chain, streaming in real time or in batch.

Every trial starts its graph with :func:`piezo_bringup.graph_run.run_until` and watches it through
the session's probe node: header stamps of the waveform topics (per-hop latency), the diagnostics
(underruns, overflows, stream events) and the CPU time of each node process.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from piezo_bringup.graph import NodeSpec, default_params_file, positioning_graph
from piezo_bringup.graph_run import GraphSession, run_until
from piezo_bringup.hosts import PROFILE_ENVS, RIG_ENV, graph_environment
from piezo_bringup.launcher import GraphError, GraphProcesses
from piezo_model.builders.feedforward import feedforward_design_from_params
from piezo_model.parameters import resolve
from piezo_waveform.ros_glue import waveform_qos

from piezo_experiments.bench.stats import (
    TOPICS,
    count_lost,
    cumulative_at,
    hop_latencies,
    relay_latencies,
    summarise,
)
from piezo_experiments.bench.view_trials import ViewWatcher, free_ports
from piezo_msgs.msg import Waveform

__all__ = ["NAMESPACE", "RELAY_PARAMETERS", "Bench", "TrialResult", "graph_overrides", "preview_samples"]

NAMESPACE = "/piezo"
#: Each relay of the relay chain: readers of its output are the next relay (or the monitor) and the bench.
RELAY_PARAMETERS = {"wait_for_subscribers": 2, "stamp_output": True}


@dataclasses.dataclass
class TrialResult:
    kind: str            # graph | relay | batch | soak | stall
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
    stall: dict = dataclasses.field(default_factory=dict)
    hosts: str = "one"      # one: every node on one host; split: the hardware side across the rig's link
    profile: bool = True    # the shipped Fast DDS profile (False: Fast DDS's defaults)
    view: dict = dataclasses.field(default_factory=dict)   # with the live view: what its watcher got


def graph_overrides(fs: float, block: int, realtime: bool, preview: int, lead_margin_s: float,
                    duration_s: float = 0.0) -> tuple[dict, float]:
    """The bench graph's per-node overrides at ``fs`` [S/s] and ``block`` samples, and the generator's lead [s].

    The lead covers the feedforward's ``preview`` [samples], the DAQ prefill and ``lead_margin_s``.
    """
    prefill = 4
    lead = max(0.25, preview / fs + prefill * block / fs + lead_margin_s)
    overrides = {
        "trajectory_generator": {"sample_rate_hz": fs, "block_size": block, "realtime": realtime,
                                 "lead_s": round(lead, 4), "duration_s": duration_s, "start_sample": 0,
                                 "frequency_hz": 10.0},
        "feedforward": {"sample_rate_hz": fs, "block_size": block},
        "amplifier": {"sample_rate_hz": fs},
        "tube_sim": {"sample_rate_hz": fs, "block_size": block, "realtime": realtime, "prefill_blocks": prefill,
                     "hysteresis_enabled": True},
    }
    return overrides, lead


def remapped(remaps: dict):
    """A GraphProcesses factory that adds per-node topic remaps (the relay chain)."""
    class _Remapped(GraphProcesses):
        def command(self, spec):
            cmd = super().command(spec)
            for src, dst in remaps.get(spec.name, {}).items():
                cmd += ["-r", f"{src}:={dst}"]
            return cmd
    return _Remapped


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


def preview_samples(fs: float, params_files) -> int:
    """The feedforward's preview at ``fs`` with the parameters the graph uses (the same design code)."""
    p = resolve("feedforward", NAMESPACE, params_files, overrides={"mode": "optimal_inverse",
                                                                    "model_file": "table1_voltage",
                                                                    "sample_rate_hz": fs})
    return int(feedforward_design_from_params(p)[0].preview_samples)


class Bench:
    def __init__(self, args):
        self.args = args
        self.session = GraphSession(args.domain_id, NAMESPACE)
        base = default_params_file()
        self.params_files = [base, base.parent / "paper.yaml"]
        self.log_root = Path(args.out) / "logs"
        self._previews: dict = {}
        self.n_trial = 0
        # Every trial runs on this host unless it asks for the split (the probe itself sees both).
        self.session.env = self.trial_environment("one")

    @property
    def on_rig(self) -> bool:
        """Whether the benchmark runs on host A of a two-host rig (split trials possible)."""
        return bool(os.environ.get(RIG_ENV))

    def trial_environment(self, hosts: str = "one", profile: bool = True) -> dict:
        """The node processes' environment: all on this host (loopback), or split across the rig's link."""
        base = dict(os.environ)
        if hosts == "one":
            base.pop(RIG_ENV, None)
        elif not self.on_rig:
            raise GraphError("split trials need the benchmark to run on a two-host rig")
        if not profile:
            for key in PROFILE_ENVS:
                base[key] = ""   # graph_environment then leaves Fast DDS at its defaults
        env = graph_environment(base, self.session.domain_id)
        env.setdefault("PYTHONUNBUFFERED", "1")
        return env

    def log(self, text: str) -> None:
        print(f"[bench] {text}", flush=True, file=sys.stderr)

    def preview(self, fs: float) -> int:
        if fs not in self._previews:
            self._previews[fs] = preview_samples(fs, self.params_files)
        return self._previews[fs]

    # ------------------------------------------------------------------ graphs
    def _common(self, fs: float, block: int, realtime: bool, duration_s: float = 0.0):
        preview = self.preview(fs)
        overrides, lead = graph_overrides(fs, block, realtime, preview, self.args.lead_margin_s, duration_s)
        return overrides, preview, lead

    def graph_specs(self, fs, block, realtime, duration_s, probe_topics=TOPICS, view_ports=None):
        """The bench graph; ``view_ports=(ws, http)`` adds the live view on those ports."""
        overrides, preview, lead = self._common(fs, block, realtime, duration_s)
        if view_ports is not None:
            overrides["live_view"] = {"view_port": view_ports[0], "view_http_port": view_ports[1]}
        extra = {t: 1 for t in probe_topics}   # the producers wait for the probe's readers too
        return positioning_graph("voltage", "optimal_inverse", overrides, extra_subscribers=extra,
                                 realtime=realtime, params_files=self.params_files, namespace=NAMESPACE,
                                 with_view=view_ports is not None), preview, lead

    def relay_specs(self, fs, block):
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
            specs.append(NodeSpec("piezo_bringup", "relay", name, dict(RELAY_PARAMETERS)))
            remaps[name] = {"input": src, "output": dst}
        specs.append(NodeSpec("piezo_bringup", "tracking_monitor", "tracking_monitor", {}))
        specs.append(NodeSpec("piezo_feedforward", "trajectory_generator", "trajectory_generator", gen))
        return specs, remapped(remaps), lead

    # ------------------------------------------------------------------ recording
    def _listen(self, topics=TOPICS):
        """Subscriptions (for run_until) recording stamps and diagnostics; and the record they fill."""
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

        def on_diag(msg):
            now = clock()
            for s in msg.status:
                rec["diag"].append((now, s.name, {kv.key: kv.value for kv in s.values}))

        subs = [(Waveform, f"{NAMESPACE}/{t}", on_wave(t), waveform_qos()) for t in topics]
        subs.append((DiagnosticArray, "/diagnostics", on_diag, 1000))
        return rec, subs

    # ------------------------------------------------------------------ trials
    def streaming_trial(self, kind: str, fs: float, block: int, window_s: float,
                        warmup_s: float | None = None, stall: tuple[str, float] | None = None,
                        hosts: str = "one", profile: bool = True, view: str | None = None) -> TrialResult:
        """Real-time trial; ``stall=(node, seconds)`` SIGSTOPs that node for that long in the middle of the window.

        ``view='browser'`` (or ``'client'``) adds the live view and a headless browser on its page
        (or a protocol client of ours), watching from the graph's start to the window's end.

        ``hosts="split"`` runs the hardware side (amplifier, tube_sim) on host B of the rig, the rest
        on host A with the benchmark; ``profile=False`` leaves Fast DDS at its defaults.
        """
        saved = self.session.env
        self.session.env = self.trial_environment(hosts, profile)
        try:
            res = self._streaming_trial(kind, fs, block, window_s, warmup_s, stall, view)
        finally:
            self.session.env = saved
        res.hosts, res.profile = hosts, profile
        return res

    def _streaming_trial(self, kind, fs, block, window_s, warmup_s, stall, view=None) -> TrialResult:
        self.n_trial += 1
        log_dir = self.log_root / f"{self.n_trial:03d}_{kind}_{block}_{int(fs)}"
        factory = GraphProcesses
        if kind == "relay":
            specs, factory, lead = self.relay_specs(fs, block)
            preview = 0
        else:
            ports = free_ports(2) if view else None
            specs, preview, lead = self.graph_specs(fs, block, True, 0.0, view_ports=ports)
        res = TrialResult(kind=kind, rate=fs, block=block, duration_s=window_s, lead_s=lead, preview_samples=preview)
        rec, subs = self._listen()
        warm = self.args.warmup_s if warmup_s is None else warmup_s
        box: dict = {}

        def after_start(procs):
            box["procs"] = procs
            box["start_deadline"] = time.monotonic() + self.args.start_timeout_s
            if view:
                box["watcher"] = ViewWatcher(*ports, prefer=view).start()

        def done():
            procs = box.get("procs")
            if procs is None:
                return False
            now = time.time()
            if rec["first_measured_t"] is None:
                if time.monotonic() > box["start_deadline"]:
                    raise GraphError(f"no measured_position block within {self.args.start_timeout_s:.0f} s")
                return False
            t_start = rec["first_measured_t"] + warm
            if "cpu_start" not in box and now >= t_start:
                box["cpu_start"] = _cpu_snapshot(procs)
            if stall is not None and "stalled" not in box and now >= t_start + window_s / 2 - stall[1] / 2:
                box["stalled"] = self._stall(procs, stall[0], stall[1], rec)
            if now >= t_start + window_s + 0.3:   # grace for in-flight blocks and diagnostics
                box["cpu_end"] = _cpu_snapshot(procs)
                return True
            return False

        t_wall = time.monotonic()
        try:
            run_until(self.session, specs, self.params_files, done, self.args.start_timeout_s + window_s + 60,
                      namespace=NAMESPACE, log_dir=log_dir, subscriptions=subs, after_start=after_start,
                      grace_s=0.0, procs_factory=factory)
        except GraphError as exc:
            res.reason = f"graph error: {exc}"
            return res
        finally:
            res.wall_s = time.monotonic() - t_wall
            if "watcher" in box:
                res.view = box["watcher"].stop()
        if "cpu_start" in box:
            res.cpu_percent = _cpu_percent(box["cpu_start"], box["cpu_end"])
        t_start = rec["first_measured_t"] + warm
        self._judge(res, rec, t_start, t_start + window_s, preview)
        if stall is not None:
            res.stall = self._stall_report(rec, box.get("stalled", {}), fs, block, lead, preview)
        return res

    def _stall(self, procs, node: str, seconds: float, rec) -> dict:
        """SIGSTOP a node's process group for ``seconds``, then SIGCONT; the times, for the report."""
        proc = procs.procs[node]
        t0 = time.time()
        os.killpg(proc.pid, signal.SIGSTOP)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.session.spin(0.05)
        os.killpg(proc.pid, signal.SIGCONT)
        return {"node": node, "seconds": seconds, "t_stop": t0, "t_cont": time.time()}

    def _stall_report(self, rec, stalled: dict, fs: float, block: int, lead: float, preview: int) -> dict:
        """Underruns, late drops, blocks lost before the stall and the time back to the lead after it."""
        if not stalled:
            return {}
        leads = []   # (t, lead_ms) from tube_sim's diagnostics
        counts: dict = {}
        for t, name, vals in rec["diag"]:
            if "tube_sim" not in name:
                continue
            if "lead_ms" in vals:
                leads.append((t, float(vals["lead_ms"])))
            for key in ("underrun", "late_dropped", "underrun_samples"):
                if key in vals:
                    counts.setdefault(key, []).append((t, int(float(vals[key]))))
        before = [v for t, v in leads if stalled["t_stop"] - 5.0 <= t < stalled["t_stop"]]
        steady = sorted(before)[len(before) // 2] if before else None
        t_back = None
        if steady is not None:
            for t, v in leads:
                if t > stalled["t_cont"] and v >= 0.8 * steady:
                    t_back = t - stalled["t_cont"]
                    break
        me = rec["stamps"]["measured_position"]
        pre = {n for n, (_, tr) in me.items() if tr < stalled["t_stop"]}
        return {"node": stalled["node"], "stall_s": stalled["seconds"],
                "underruns": {k: cumulative_at(v, float("inf")) - cumulative_at(v, stalled["t_stop"])
                              for k, v in counts.items()},
                "lost_blocks_before_stall": count_lost(pre, block),
                "steady_lead_ms": steady, "return_to_lead_s": t_back, "configured_lead_s": lead,
                "preview_ms": 1e3 * preview / fs}

    def _judge(self, res: TrialResult, rec: dict, t_start: float, t_end: float, preview: int) -> None:
        fs, block, window_s = res.rate, res.block, res.duration_s
        me = rec["stamps"]["measured_position"]
        window = {n for n, (_, tr) in me.items() if t_start <= tr <= t_end}
        res.measured_blocks = len(window)
        res.expected_blocks = window_s * fs / block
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
        under = events.get(("tube_sim", "underrun"), [])
        res.underruns = cumulative_at(under, t_end) - cumulative_at(under, t_start)
        res.underruns_total = cumulative_at(under, float("inf"))
        over = events.get(("tube_sim", "fifo_overflow"), [])
        res.fifo_overflows = cumulative_at(over, t_end) - cumulative_at(over, t_start)
        counted = ("gap", "restart", "duplicate", "overlap", "fifo_overflow", "samples_missing", "bad_kind",
                   "late_dropped", "messages_lost")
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
        self.n_trial += 1
        log_dir = self.log_root / f"{self.n_trial:03d}_batch_{block}_{int(fs)}"
        # Only the output: a Python reader of all four topics at 10x real time would cost the
        # graph a core's share and, falling behind a depth-1000 history, lose blocks itself.
        specs, preview, _ = self.graph_specs(fs, block, False, signal_s, probe_topics=("measured_position",))
        res = TrialResult(kind="batch", rate=fs, block=block, duration_s=signal_s, preview_samples=preview)
        rec, subs = self._listen(topics=("measured_position",))
        total = -(-int(round(signal_s * fs)) // block)
        expected = total - -(-preview // block) - 1   # the last preview's worth never leaves the feedforward
        me = rec["stamps"]["measured_position"]
        box = {"last": -1, "last_change": time.monotonic()}

        def after_start(procs):
            box["procs"] = procs

        def done():
            if len(me) != box["last"]:
                box["last"], box["last_change"] = len(me), time.monotonic()
                if "cpu_start" not in box and me:   # CPU shares from the first measured block on
                    box["cpu_start"] = _cpu_snapshot(box["procs"])
                box["cpu_end"] = _cpu_snapshot(box["procs"])
            idle = time.monotonic() - box["last_change"]
            return (len(me) >= expected and idle > 0.5) or (len(me) > 0 and idle > 10)

        try:
            run_until(self.session, specs, self.params_files, done, self.args.start_timeout_s + 10 * signal_s,
                      namespace=NAMESPACE, log_dir=log_dir, subscriptions=subs, after_start=after_start, grace_s=0.0)
        except GraphError as exc:
            res.reason = f"graph error: {exc}"
            return res
        if "cpu_start" in box:
            res.cpu_percent = _cpu_percent(box["cpu_start"], box["cpu_end"])
        res.measured_blocks, res.expected_blocks = len(me), expected
        res.lost_blocks = count_lost(me, block) + max(0, expected - len(me))
        if len(me) >= 2:
            times = sorted(tr for _, tr in me.values())
            # Signal between the first and the last measured block over the wall time between them.
            res.wall_s = times[-1] - times[0]
            res.realtime_factor = (len(me) - 1) * block / fs / res.wall_s if res.wall_s > 0 else None
        res.ok = res.lost_blocks == 0 and res.realtime_factor is not None and math.isfinite(res.realtime_factor)
        res.reason = "ok" if res.ok else f"{res.lost_blocks} lost blocks"
        return res

    def close(self):
        self.session.close()
