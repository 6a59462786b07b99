"""CPU per block of each node's block path, in process and without the middleware: graph nodes next to a relay.

The graph's feedforward, amplifier and tube_sim (real time, as in the streaming trials) and the
bench's ``relay`` are built in one process from the parameters of the bench's graph at one sample
rate and block size, their publishers replaced by a stub that keeps the messages (no DDS: taking,
deserialising and publishing a message costs a graph node what it costs a relay, and the streaming
trials measure that). The generator's ``desired_position`` blocks go through the chain in order:
each node's subscription callback gets the messages the node before it put out, and tube_sim's DAQ
timer runs once per block period on a simulated clock. The relay gets the ``desired_position``
messages.

The figure is this thread's CPU time (``time.thread_time_ns``) per block of each node's callbacks
over ``n_blocks`` blocks, from the cheapest of ``repeats`` passes (CPU time another process takes
is not counted; what is left can only be inflated by load, never deflated). The passes time these
parts apart (each timed call adds about a microsecond, counted in ``glue``):

- ``core``: the pure kernel (the feedforward's streaming FIR, the amplifier model, the tube and
  sensor simulation);
- ``intake``: the block intake (sequence check, NaN hold, clamp, their reports);
- ``message``: building the output message (``waveform_msg``);
- ``diagnostics``: ``DiagnosticsReporter`` calls (values, events, publish checks);
- ``glue``: everything but the core (the total less ``core``: intake, message and diagnostics
  included, and the rest: reading the message, the clock stamp, tube_sim's DAQ FIFO).

Beside them, ``wakeup``: the CPU of one wake-up of the node's executor with nothing to do
(:func:`wakeup_us`), which every callback costs on top of its own work.

``python -m piezo_experiments.bench.node_costs`` prints the table; :func:`node_costs` runs that
in a child process (rclpy is initialised there with the nodes' parameters, and discovery is off).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import gc
import json
import math
import os
import pstats
import subprocess
import sys
import tempfile
import time
import types
from collections import defaultdict
from pathlib import Path

__all__ = ["NODES", "SECTIONS", "measure", "node_costs", "table_rows"]

#: The graph's nodes in chain order, and the node the bench's relay chain puts in each place.
NODES = ("feedforward", "amplifier", "tube_sim")
#: The parts of a block path the instrumented pass times apart (``glue`` = total - ``core``).
SECTIONS = ("core", "intake", "message", "diagnostics")


class _Stub:
    """A publisher without middleware: keeps what is published, reports enough readers."""

    def __init__(self):
        self.messages: list = []

    def publish(self, msg) -> None:
        self.messages.append(msg)

    def get_subscription_count(self) -> int:
        return 1 << 20

    def take(self) -> list:
        out, self.messages = self.messages, []
        return out


class _Clock:
    """CPU time of this thread per node, and, while ``sections_on``, per (node, section)."""

    def __init__(self, profiled: str = ""):
        self.node = ""
        self.sections_on = False
        self.in_section = False
        self.profiler = None         # a cProfile.Profile run around ``profiled`` node's callbacks
        self.profiled = profiled
        self.reset()
        self._undo: list = []

    def reset(self) -> None:
        self.total_ns: dict[str, int] = defaultdict(int)
        self.section_ns: dict[tuple[str, str], int] = defaultdict(int)

    def run(self, node: str, callback, *args) -> None:
        """``callback(*args)``, its CPU time counted to ``node``."""
        self.node = node
        profile = self.profiler is not None and node == self.profiled
        if profile:
            self.profiler.enable()
        t = time.thread_time_ns()
        callback(*args)
        self.total_ns[node] += time.thread_time_ns() - t
        if profile:
            self.profiler.disable()

    def wrap(self, owner, attr: str, section: str) -> None:
        """Count the CPU time of ``owner.attr`` (a method, on an instance or a class, or a module's function)."""
        original = getattr(owner, attr)
        own = attr in vars(owner)
        clock = self

        def timed(*args, **kwargs):
            if not clock.sections_on or clock.in_section:
                return original(*args, **kwargs)   # sections do not nest: an event inside the intake is intake
            clock.in_section = True
            t = time.thread_time_ns()
            try:
                return original(*args, **kwargs)
            finally:
                clock.section_ns[(clock.node, section)] += time.thread_time_ns() - t
                clock.in_section = False

        setattr(owner, attr, timed)
        self._undo.append((owner, attr, original if own else None))

    def restore(self) -> None:
        for owner, attr, original in reversed(self._undo):
            if original is None:
                delattr(owner, attr)   # an instance attribute that shadowed the class's method
            else:
                setattr(owner, attr, original)
        self._undo.clear()


def _specs(fs: float, block: int):
    """The bench graph's specs (real time) plus a relay's, the parameter files every node gets, the namespace."""
    from piezo_bringup.graph import NodeSpec, default_params_file, positioning_graph

    from piezo_experiments.bench.trials import NAMESPACE, RELAY_PARAMETERS, graph_overrides, preview_samples

    base = default_params_file()
    files = [base, base.parent / "paper.yaml"]
    overrides, _ = graph_overrides(fs, block, True, preview_samples(fs, files), 0.1)
    specs = positioning_graph("voltage", "optimal_inverse", overrides, realtime=True, params_files=files,
                              namespace=NAMESPACE)
    specs.append(NodeSpec("piezo_bringup", "relay", "relay", dict(RELAY_PARAMETERS)))
    return specs, files, NAMESPACE


def _init_rclpy(specs: list, files: list, namespace: str) -> None:
    """Rclpy initialised with the graph's parameter files and the chain's own, as the launcher gives them."""
    import rclpy
    from piezo_bringup.graph import write_params_file

    with tempfile.TemporaryDirectory(prefix="piezo_node_costs_") as tmp:
        own = write_params_file(Path(tmp) / "params.yaml", namespace, specs)
        args = ["node_costs", "--ros-args", "-r", f"__ns:={namespace}", "--log-level", "error"]
        for f in [*files, own]:
            args += ["--params-file", str(f)]
        rclpy.init(args=args)


def _wrap_sections(clock, ff, amp, tube) -> None:
    """Time the sections of the block path apart: the pure cores, the intake, the message, the diagnostics."""
    from piezo_feedforward.stream import FeedforwardStream
    from piezo_waveform import ros_diagnostics

    from piezo_charge_amp import amplifier_node
    from piezo_feedforward import feedforward_node
    from piezo_plant_sim import tube_sim_node

    clock.wrap(FeedforwardStream, "push", "core")
    clock.wrap(amp.core.amplifier, "process", "core")
    clock.wrap(tube.core, "simulate_with_truth", "core")   # the tube and the sensor (the clamp check with them)
    for node in (ff, amp, tube):
        clock.wrap(node.core.intake, "accept", "intake")
    for module in (feedforward_node, amplifier_node, tube_sim_node):
        clock.wrap(module, "waveform_msg", "message")
    for method in ("event", "set_value", "publish", "condition"):
        clock.wrap(ros_diagnostics.DiagnosticsReporter, method, "diagnostics")


def _stub_outputs(nodes: dict) -> dict:
    """Activate the managed nodes, put stubs in place of every publisher; ``{node: its output stub}``."""
    for node in (nodes["amplifier"], nodes["tube_sim"]):
        node.trigger_configure()
        node.trigger_activate()
    nodes["tube_sim"].timer.cancel()   # the DAQ tick runs from step() on the simulated clock, never the executor
    out = {}
    for name, node in nodes.items():
        out[name] = node.pub.publisher = _Stub()
        node.pub.flush()
        if getattr(node, "diag", None) is not None:
            node.diag.pub = _Stub()
    return out


def _row(name: str, passes: list, n_blocks: int, wakeup: float) -> dict:
    """One node's figures: those of its cheapest pass (load only ever adds CPU time)."""
    totals = sorted(p[0][name] for p in passes)
    best = min(passes, key=lambda p: p[0][name])
    row = {"total_us": best[0][name], "median_us": totals[len(totals) // 2], "blocks": n_blocks,
           "published": best[2][name]}
    for section in SECTIONS:
        row[f"{section}_us"] = best[1].get((name, section), 0.0)
    row["glue_us"] = row["total_us"] - row["core_us"]
    row["wakeup_us"] = wakeup
    return row


def _measure_block(fs: float, block: int, n_blocks: int, repeats: int, profile: str = "", profiler=None) -> dict:
    """One block size: ``{node: {"total_us": ..., "<section>_us": ..., "glue_us": ...}}`` (module notes)."""
    import rclpy
    from piezo_feedforward.generator import GeneratorCore
    from piezo_model.parameters import resolve
    from piezo_waveform.ros_glue import drive_limits_msg, waveform_msg

    from piezo_bringup import relay_node
    from piezo_charge_amp import amplifier_node
    from piezo_feedforward import feedforward_node
    from piezo_plant_sim import tube_sim_node

    specs, files, namespace = _specs(fs, block)
    by_name = {s.name: s for s in specs}
    _init_rclpy(specs, files, namespace)
    # tube_sim's DAQ clock runs on a simulated wall clock: one block period per step.
    now = [1000.0]
    real_time = tube_sim_node.time
    tube_sim_node.time = types.SimpleNamespace(monotonic=lambda: now[0])
    nodes: dict = {}
    clock = _Clock(profiled=profile)
    try:
        nodes.update(feedforward=feedforward_node.Feedforward(), amplifier=amplifier_node.Amplifier(),
                     tube_sim=tube_sim_node.TubeSim(), relay=relay_node.Relay())
        ff, amp, tube, relay = (nodes[n] for n in ("feedforward", "amplifier", "tube_sim", "relay"))
        out = _stub_outputs(nodes)
        # The amplifier's limits reach the feedforward, so its saturation check runs as in the graph.
        ff._on_limits(drive_limits_msg(amp.core.drive_limits))
        gen = GeneratorCore(resolve("trajectory_generator", namespace, files,
                                    overrides={**by_name["trajectory_generator"].parameters, "realtime": False}), 0)
        period_s = block / fs

        published = {name: 0 for name in nodes}

        def passed_on(name: str) -> list:
            msgs = out[name].take()
            published[name] += len(msgs)
            return msgs

        def step() -> None:
            first, y = gen.next_block()
            clock.run("relay", relay.on_input, waveform_msg(first, y, fs, "position", "um"))
            passed_on("relay")
            clock.run("feedforward", ff._on_desired, waveform_msg(first, y, fs, "position", "um"))
            for msg in passed_on("feedforward"):
                clock.run("amplifier", amp._on_input, msg)
            for msg in passed_on("amplifier"):
                clock.run("tube_sim", tube._on_drive, msg)
            now[0] += period_s
            clock.run("tube_sim", tube._daq_tick)   # the DAQ timer: simulates and publishes
            passed_on("tube_sim")

        # Warm-up: the preview fills, the DAQ FIFO's prefill starts its clock, every path is called once.
        for _ in range(-(-ff.core.fir.preview_samples // block) + tube.params.values["prefill_blocks"] + 20):
            step()
        if not (ff.blocks_out and tube.blocks_published):
            raise RuntimeError(f"block {block}: the chain did not stream after the warm-up")
        _wrap_sections(clock, ff, amp, tube)
        gc.collect()
        gc.freeze()   # as run_node does once the node is built
        passes = []
        clock.sections_on = True
        clock.profiler = profiler
        for _ in range(repeats):
            clock.reset()
            published.update({name: 0 for name in nodes})
            for _ in range(n_blocks):
                step()
            passes.append(({n: t / n_blocks / 1e3 for n, t in clock.total_ns.items()},
                           {k: t / n_blocks / 1e3 for k, t in clock.section_ns.items()}, dict(published)))
        clock.sections_on = False
        clock.profiler = None
        return {name: _row(name, passes, n_blocks, wakeup_us(node, repeats)) for name, node in nodes.items()}
    finally:
        clock.restore()
        tube_sim_node.time = real_time
        gc.unfreeze()
        for node in nodes.values():
            node.destroy_node()
        rclpy.shutdown()


def wakeup_us(node, repeats: int = 3, spins: int = 300) -> float:
    """CPU of one executor wake-up with nothing to do [us]: what a node pays per callback on top of it.

    ``SingleThreadedExecutor.spin_once`` with a zero timeout: the wait set is built from every
    subscription, timer, service and waitable of the node, waited on, and found empty. Each block
    costs a node at least one (its input), tube_sim two (the drive and its DAQ timer).
    """
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        for _ in range(20):
            executor.spin_once(timeout_sec=0)
        best = math.inf
        for _ in range(repeats):
            t = time.thread_time_ns()
            for _ in range(spins):
                executor.spin_once(timeout_sec=0)
            best = min(best, (time.thread_time_ns() - t) / spins / 1e3)
        return best
    finally:
        executor.remove_node(node)
        executor.shutdown()


def measure(blocks=(256, 1024, 4096), sample_rate_hz: float = 200_000.0, signal_s: float = 1.0,
            repeats: int = 3, profile: str = "", profiler=None) -> dict:
    """Per-node CPU per block at each block size, in this process (rclpy must not be initialised here).

    Parameters
    ----------
    blocks : iterable of int
        Block sizes [samples].
    sample_rate_hz : float
        The graph's sample rate (the feedforward's taps grow with it).
    signal_s : float
        Signal per pass [s] (at least 20 blocks).
    repeats : int
        Passes; each node's figures are those of its cheapest pass.
    profile : str
        A node (``feedforward``, ``amplifier``, ``tube_sim``, ``relay``) whose callbacks ``profiler``
        profiles; its figures are then inflated by the profiler.
    profiler : cProfile.Profile, optional
        The profiler for ``profile``.

    """
    by_block = {}
    for block in blocks:
        n_blocks = max(20, int(round(signal_s * sample_rate_hz / block)))
        by_block[str(int(block))] = _measure_block(float(sample_rate_hz), int(block), n_blocks, int(repeats),
                                                 profile, profiler)
    return {"sample_rate_hz": float(sample_rate_hz), "signal_s": float(signal_s), "repeats": int(repeats),
            "by_block": by_block}


def node_costs(blocks=(256, 1024, 4096), sample_rate_hz: float = 200_000.0, signal_s: float = 1.0,
               repeats: int = 3, timeout_s: float = 600.0) -> dict:
    """:func:`measure` in a child process (its own rclpy, discovery off); the same dict.

    Raises
    ------
    RuntimeError
        The child failed (its stderr's tail in the message).

    """
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"   # these nodes are never seen by a graph
    cmd = [sys.executable, "-m", "piezo_experiments.bench.node_costs", "--json", "--blocks",
           ",".join(str(int(b)) for b in blocks), "--rate", repr(float(sample_rate_hz)), "--signal-s",
           repr(float(signal_s)), "--repeats", str(int(repeats))]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"node costs failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def table_rows(costs: dict) -> list[list]:
    """bench.md's rows: block, node, graph node's µs per block (core, glue), the relay's, node / relay."""
    rows = []
    for block, by_node in costs.get("by_block", {}).items():
        relay = by_node["relay"]["total_us"]
        for name in NODES:
            r = by_node[name]
            rows.append([int(block), name, round(r["total_us"], 1), round(r["core_us"], 1), round(r["glue_us"], 1),
                         round(r["intake_us"], 1), round(r["message_us"], 1), round(r["diagnostics_us"], 1),
                         round(relay, 1), round(r["total_us"] / relay, 1) if relay > 0 else math.nan,
                         round(r["wakeup_us"], 1), round(by_node["relay"]["wakeup_us"], 1)])
    return rows


TABLE_HEADERS = ["block", "node", "graph node", "core", "glue", "of which intake", "message", "diagnostics",
                 "relay node", "node / relay", "wake-up", "relay wake-up"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m piezo_experiments.bench.node_costs",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--blocks", default="256,1024,4096", help="block sizes, comma separated")
    ap.add_argument("--rate", type=float, default=200_000.0, help="sample rate [S/s]")
    ap.add_argument("--signal-s", type=float, default=1.0, help="signal per pass [s]")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    ap.add_argument("--profile", default="", choices=["", *NODES, "relay"],
                    help="profile this node's callbacks (cProfile) and print where its time goes")
    a = ap.parse_args(argv)
    profiler = cProfile.Profile() if a.profile else None
    costs = measure([int(b) for b in a.blocks.split(",") if b.strip()], a.rate, a.signal_s, a.repeats,
                    a.profile, profiler)
    if profiler is not None:
        pstats.Stats(profiler, stream=sys.stderr).sort_stats("tottime").print_stats(30)
    if a.json:
        print(json.dumps(costs), flush=True)
    else:
        from piezo_experiments.bench.stats import format_table

        print(f"CPU per block [us] at {costs['sample_rate_hz']:,.0f} S/s, in process, without the middleware:")
        print(format_table(table_rows(costs), TABLE_HEADERS))
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(main())
