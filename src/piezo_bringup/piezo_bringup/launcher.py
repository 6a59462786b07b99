"""The ``piezo-launch`` command: run the graph in the foreground until Ctrl-C, SIGTERM or a node dies.

For machines without launch_ros (and for tests and experiments): the nodes are processes
(:mod:`piezo_bringup.processes`), the managed ones taken to *active* over their lifecycle services
(:mod:`piezo_bringup.lifecycle_client`). Stopping is safe, whatever stops the graph (Ctrl-C once or
twice, SIGTERM, a node that died): the generator stops first, the managed nodes are deactivated
(the amplifier ramps its output to zero within the slew limit), then every node gets SIGINT. Exit
status: 0 after Ctrl-C or SIGTERM, 1 if a node died or could not be started, 2 for bad arguments or
parameters, 3 if a graph already runs in the namespace (it is left alone).

Usage::

    piezo-launch [--namespace /piezo] [--params-file FILE ...] [--drive-mode voltage]
                 [--feedforward-mode dc_gain] [--hardware sim|external|daq] [--batch] [--record] [--view]
                 [--nodes NAME,...]
                 [-p node.param:=value ...]
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

import rclpy
from piezo_model.parameters import parse_overrides
from piezo_waveform.claim import held_claims
from piezo_waveform.ros_glue import NAMESPACE_CHECKED_ENV, find_running

from piezo_bringup.card_clock import follow_card_rate
from piezo_bringup.errors import GraphError, GraphRunning
from piezo_bringup.graph import (
    DEFAULT_NAMESPACE,
    DRIVE_MODES,
    FEEDFORWARD_MODES,
    GRAPH_NODE_NAMES,
    HARDWARE,
    NodeSpec,
    default_params_file,
    hardware_params_files,
    positioning_graph,
    spec_values,
)
from piezo_bringup.hosts import with_profile
from piezo_bringup.lifecycle_client import LifecycleClient
from piezo_bringup.processes import (
    TMP_PREFIX,
    GraphProcesses,
    localhost_environment,
    remove_stale_temp_dirs,
    resolve_executable,
)

# The names below were all defined here before the split: their import paths keep working.
__all__ = ["EXIT_ALREADY_RUNNING", "EXIT_BAD_ARGUMENTS", "TMP_PREFIX", "GraphError", "GraphProcesses",
           "GraphRunning", "LifecycleClient", "check_not_running", "graph_from_arguments", "localhost_environment",
           "main", "remove_stale_temp_dirs", "resolve_executable", "run_graph"]

EXIT_NODE_FAILED = 1
EXIT_BAD_ARGUMENTS = 2
EXIT_ALREADY_RUNNING = 3


def check_not_running(context, namespace: str, names=GRAPH_NODE_NAMES, wait_s: float = 1.5) -> None:
    """Raise :class:`GraphRunning` if a node of ``names`` already runs in ``namespace`` (this domain).

    The node claims of this machine answer at once (``piezo_waveform.claim``); DDS discovery, given
    ``wait_s``, finds nodes on other hosts.
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    running = sorted(held_claims(context.get_domain_id(), [f"{ns}/{n}" for n in names]))
    if not running:
        running = find_running(context, names, namespace, wait_s)
    if running:
        raise GraphRunning(
            f"a positioning graph already runs in {namespace} (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}): "
            f"{', '.join(running)}. Change it with `ros2 param set {running[0]} ...`, stop it first, or use another "
            "--namespace.")


def run_graph(specs: list[NodeSpec], namespace: str, params_files, env: dict | None = None) -> int:
    """Run a graph in the foreground until Ctrl-C, SIGTERM or until a node dies; the exit status says which."""
    stop_requests: list[int] = []

    def on_signal(signum, _frame):
        if stop_requests:
            print("[launcher] already stopping: the managed nodes ramp to zero first, then every node exits",
                  file=sys.stderr, flush=True)
        stop_requests.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=None, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("piezo_launcher", namespace=namespace)
    status = 0
    procs = None
    try:
        check_not_running(node.context, namespace, [s.name for s in specs])
        # Your environment as it is (discovery range, peers, domain), plus the shipped Fast DDS profile
        # unless you name one.
        env = with_profile(dict(os.environ if env is None else env, **{NAMESPACE_CHECKED_ENV: "1"}))
        procs = GraphProcesses(specs, namespace, params_files, env=env)
        procs.start(LifecycleClient(node))
        print(f"[launcher] {len(procs.procs)} nodes running in {namespace}; Ctrl-C stops them", flush=True)
        while not stop_requests:
            dead = procs.dead()
            if dead:
                print(f"[launcher] node exited: {dead}; stopping the graph", file=sys.stderr, flush=True)
                status = EXIT_NODE_FAILED
                break
            time.sleep(0.2)
    except GraphRunning as exc:
        print(f"[launcher] refused: {exc}", file=sys.stderr, flush=True)
        status = EXIT_ALREADY_RUNNING
    except GraphError as exc:
        print(f"[launcher] {exc}", file=sys.stderr, flush=True)
        status = EXIT_NODE_FAILED
    finally:
        if procs is not None:
            codes = procs.stop()
            print(f"[launcher] stopped: {codes}", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
        for sig in previous:   # exiting: a late Ctrl-C must not end in a traceback
            signal.signal(sig, signal.SIG_IGN)
    return status


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="piezo-launch", description=__doc__.split("\n\n")[0])
    parser.add_argument("--namespace", default=DEFAULT_NAMESPACE)
    parser.add_argument("--params-file", action="append", default=None,
                        help="your ROS 2 parameters file, after the shipped config/params.yaml (repeatable)")
    parser.add_argument("--drive-mode", choices=DRIVE_MODES, default="voltage")
    parser.add_argument("--feedforward-mode", choices=FEEDFORWARD_MODES, default="dc_gain")
    parser.add_argument("--hardware", choices=HARDWARE, default="sim",
                        help="sim: our amplifier and tube_sim; external: your DAQ driver; daq: piezo_daq's driver")
    parser.add_argument("--batch", action="store_true",
                        help="run as fast as the graph goes, with flow control (default: real time)")
    parser.add_argument("--record", action="store_true", help="also start the rosbag2 recorder")
    parser.add_argument("--view", action="store_true",
                        help="also start the live view: the graph in a browser on http://127.0.0.1:8080, or in "
                             "the Foxglove app or Lichtblick, ws://127.0.0.1:8765 (config/foxglove_layout.json)")
    parser.add_argument("-p", "--param", action="append", metavar="NODE.PARAM:=VALUE", help="override a parameter")
    parser.add_argument("--nodes", default="",
                        help="start only these nodes of the graph, comma separated (the others run on another host, "
                             "started there with the same options: README 'Two machines')")
    return parser


def graph_from_arguments(args: argparse.Namespace) -> tuple[list[NodeSpec], list[str]]:
    """The nodes to start and the parameter files they get, from the command line.

    The reader counts follow the parameters in force: the files and the ``-p`` values together.

    Raises
    ------
    ValueError
        Bad ``-p``, an unknown node or parameter (in ``-p`` or a file), or ``--nodes`` outside the graph.

    """
    # The shipped defaults (those of the hardware side too), then the user's files (their node-specific
    # sections win), as the launch file does.
    shipped = [default_params_file(), *hardware_params_files(args.hardware)]
    files = [str(f) for f in shipped] + [f for f in (args.params_file or []) if Path(f) not in shipped]
    overrides = parse_overrides(args.param)

    def graph(extra: dict) -> list[NodeSpec]:
        return positioning_graph(args.drive_mode, args.feedforward_mode, merge_overrides(overrides, extra),
                                 with_recorder=args.record, hardware=args.hardware, realtime=not args.batch,
                                 params_files=files, namespace=args.namespace, with_view=args.view)

    specs = graph({})
    wanted = [n.strip() for n in args.nodes.split(",") if n.strip()] if args.nodes else [s.name for s in specs]
    unknown = sorted(set(wanted) - {s.name for s in specs})
    if unknown:
        raise ValueError(f"--nodes: {unknown} not in this graph (its nodes: {[s.name for s in specs]})")
    driver = next((s for s in specs if s.executable == "daq_driver" and s.name in wanted), None)
    if driver is not None:
        # card_rate follow: the card is asked here, where its driver runs (on two hosts, give host A's
        # nodes the same sample_rate_hz yourself); every node gets the rate it makes.
        rate, note = follow_card_rate(spec_values(driver, files, args.namespace))
        if rate:
            print(f"[launcher] {note}", file=sys.stderr, flush=True)
            specs = graph(rate)
    # The counts (who waits for how many readers) stay those of the whole graph: the other host's
    # nodes are readers too.
    return [s for s in specs if s.name in wanted], files


def merge_overrides(*dicts) -> dict:
    """``{node: params}`` dicts merged node by node, later ones winning."""
    out: dict = {}
    for d in dicts:
        for node, params in (d or {}).items():
            out.setdefault(node, {}).update(params)
    return out


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        specs, files = graph_from_arguments(args)
    except GraphError as exc:  # card_rate follow: the card could not be asked
        print(f"[launcher] {exc}", file=sys.stderr, flush=True)
        return EXIT_NODE_FAILED
    except (ValueError, OSError) as exc:
        print(f"[launcher] {exc}", file=sys.stderr, flush=True)
        return EXIT_BAD_ARGUMENTS
    return run_graph(specs, args.namespace, files)


if __name__ == "__main__":
    sys.exit(main())
