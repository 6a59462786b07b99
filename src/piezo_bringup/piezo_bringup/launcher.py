"""Process launcher for the graph, for machines without launch_ros (and for tests and experiments).

Each node runs as its own process, resolved as ``ros2 run`` resolves it: the package's prefix
from the ament index (``AMENT_PREFIX_PATH``), then ``<prefix>/lib/<pkg>/<exe>``. Each process
gets its own process group, so Ctrl-C (SIGINT) reaches it through the launcher, and a process
that ignores SIGINT is killed after a timeout. Managed (lifecycle) nodes are taken to *active*
over their lifecycle services once, at start, as nav2's lifecycle manager does.

Stopping is safe, whatever stops the graph (Ctrl-C once or twice, SIGTERM, a node that died):
the generator stops first, the managed nodes are deactivated (the amplifier ramps its output to
zero within the slew limit), then every node gets SIGINT. Exit status: 0 after Ctrl-C or SIGTERM,
1 if a node died or could not be started, 2 for bad arguments or parameters, 3 if a graph already
runs in the namespace (it is left alone).

Usage::

    piezo-launch [--namespace /piezo] [--params-file FILE ...] [--drive-mode voltage]
                 [--feedforward-mode dc_gain] [--hardware sim|external|daq] [--batch] [--record]
                 [--nodes NAME,...]
                 [-p node.param:=value ...]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
import yaml
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from piezo_waveform.claim import held_claims
from piezo_waveform.ros_glue import NAMESPACE_CHECKED_ENV, find_running

from piezo_bringup.graph import (
    DEFAULT_NAMESPACE,
    DRIVE_MODES,
    FEEDFORWARD_MODES,
    GRAPH_NODE_NAMES,
    HARDWARE,
    NodeSpec,
    default_params_file,
    positioning_graph,
    write_params_file,
)
from piezo_bringup.hosts import command_prefix, graph_environment, interrupt_when_parent_dies, pid_alive, with_profile

__all__ = ["EXIT_ALREADY_RUNNING", "GraphError", "GraphProcesses", "GraphRunning", "LifecycleClient",
           "localhost_environment", "main", "resolve_executable"]

EXIT_NODE_FAILED = 1
EXIT_BAD_ARGUMENTS = 2
EXIT_ALREADY_RUNNING = 3
TMP_PREFIX = "piezo_graph_"


class GraphError(RuntimeError):
    """A node could not be started, configured or activated, or died."""


class GraphRunning(GraphError):
    """A graph already runs in this domain and namespace."""


def resolve_executable(package: str, executable: str, environ: dict | None = None) -> Path:
    """Find ``<prefix>/lib/<package>/<executable>`` the way ``ros2 run`` does."""
    env = os.environ if environ is None else environ
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        marker = Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / package
        if marker.is_file():
            exe = Path(prefix) / "lib" / package / executable
            if exe.is_file() and os.access(exe, os.X_OK):
                return exe
            raise GraphError(f"package {package!r} (prefix {prefix}) has no executable {executable!r}")
    raise GraphError(f"package {package!r} not found in AMENT_PREFIX_PATH; did you build and source the workspace "
                     "(./env.sh, or source install/setup.bash)?")


def localhost_environment(domain_id: int | None = None, base: dict | None = None) -> dict:
    """Environment for graphs started by tests, benchmarks and experiments: DDS stays on loopback.

    On a two-host rig (:mod:`piezo_bringup.hosts`, ``--hosts split``) it is the rig's settings instead:
    discovery on the link between the two network namespaces, and the shipped Fast DDS profile.
    """
    env = graph_environment(dict(os.environ if base is None else base), domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def remove_stale_temp_dirs(root: str | None = None, prefix: str = TMP_PREFIX) -> list[Path]:
    """Remove ``<prefix><pid>_*`` directories whose launcher is gone (it was SIGKILLed)."""
    removed = []
    for d in Path(root or tempfile.gettempdir()).glob(prefix + "*"):
        parts = d.name[len(prefix):].split("_", 1)
        if d.is_dir() and parts[0].isdigit() and not pid_alive(int(parts[0])):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


class GraphProcesses:
    """Start, supervise and stop the node processes of one graph.

    Parameters
    ----------
    specs : list of NodeSpec
        Nodes, in start order (the trajectory generator last).
    namespace : str
        Namespace of every node (and so of the relative topic names).
    params_files : list of path
        Standard ROS 2 parameter files given to every node, in order.
    env : dict, optional
        Environment of the node processes.
    log_dir : path, optional
        Where each node's output goes (``<name>.log``); ``None`` inherits the terminal.
    stop_timeout_s : float
        How long a node may take to exit after SIGINT before it is killed.

    """

    def __init__(self, specs: list[NodeSpec], namespace: str = DEFAULT_NAMESPACE, params_files=(),
                 env: dict | None = None, log_dir=None, stop_timeout_s: float = 5.0):
        self.specs = list(specs)
        self.namespace = "/" + namespace.strip("/")
        self.params_files = [Path(p) for p in params_files if p]
        self.env = dict(os.environ if env is None else env)
        self.log_dir = Path(log_dir) if log_dir else None
        self.stop_timeout_s = stop_timeout_s
        self.procs: dict[str, subprocess.Popen] = {}
        self.lifecycle: LifecycleClient | None = None
        self._logs = []
        remove_stale_temp_dirs()
        self._tmp = tempfile.TemporaryDirectory(prefix=f"{TMP_PREFIX}{os.getpid()}_")
        self._stopping = False

    def fqn(self, spec: NodeSpec) -> str:
        return f"{self.namespace.rstrip('/')}/{spec.name}"

    # ------------------------------------------------------------------ start
    def command(self, spec: NodeSpec) -> list[str]:
        exe = resolve_executable(spec.package, spec.executable, self.env)
        # On a two-host rig the hardware side runs on host B (`ip netns exec`, which execs: same process).
        cmd = command_prefix(spec.name, self.env) + [str(exe), "--ros-args", "-r", f"__ns:={self.namespace}",
                                                     "-r", f"__node:={spec.name}"]
        for f in self.params_files:
            cmd += ["--params-file", str(f)]
        if spec.parameters:
            own = write_params_file(Path(self._tmp.name) / f"{spec.name}.yaml", self.namespace, [spec])
            cmd += ["--params-file", str(own)]
        return cmd

    def start_node(self, spec: NodeSpec) -> subprocess.Popen:
        cmd = self.command(spec)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{spec.name}.log", "wb")  # noqa: SIM115 - closed in stop()
            self._logs.append(out)
            stdout, stderr = out, subprocess.STDOUT
        else:
            stdout = stderr = None
        proc = subprocess.Popen(cmd, env=self.env, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL,
                                start_new_session=True, preexec_fn=interrupt_when_parent_dies)
        self.procs[spec.name] = proc
        return proc

    def start(self, lifecycle: LifecycleClient | None = None, activate_timeout_s: float = 30.0) -> None:
        """Start every node; managed nodes are configured and activated once.

        ``lifecycle`` (a :class:`LifecycleClient`) takes the managed nodes to *active*, and deactivates
        them on :meth:`stop`; without it, managed nodes are left unconfigured.
        """
        if lifecycle is not None and not isinstance(lifecycle, LifecycleClient):
            raise TypeError(f"lifecycle must be a LifecycleClient, got {type(lifecycle).__name__}")
        # All at once: start-up dominates a short run, and every producer holds its first
        # blocks until its readers are matched (managed nodes subscribe only when active).
        self.lifecycle = lifecycle
        for spec in self.specs:
            self.start_node(spec)
        managed = [self.fqn(s) for s in self.specs if s.lifecycle]
        if lifecycle is not None and managed:
            self.check_alive()
            lifecycle.activate_all(managed, activate_timeout_s, alive=self.check_alive)
            self.check_alive()

    # -------------------------------------------------------------- supervise
    def dead(self) -> dict[str, int]:
        """Nodes whose process has exited, with their exit codes."""
        return {name: p.returncode for name, p in self.procs.items() if p.poll() is not None}

    def wait(self, poll_s: float = 0.2) -> int:
        """Block until a node exits; 0 if every exited node exited with 0, else 1."""
        while True:
            dead = self.dead()
            if dead:
                return 0 if all(c == 0 for c in dead.values()) else 1
            time.sleep(poll_s)

    def check_alive(self) -> None:
        dead = self.dead()
        if dead and not self._stopping:
            detail = ", ".join(f"{n} (exit code {c})" for n, c in dead.items())
            raise GraphError(f"node died: {detail}" + self._log_hint(dead))

    def _log_hint(self, names) -> str:
        if self.log_dir is None:
            return ""
        tails = []
        for n in names:
            log = self.log_dir / f"{n}.log"
            if log.exists():
                lines = log.read_text(errors="replace").strip().splitlines()[-5:]
                tails.append(f"\n--- {n} (last lines of {log}):\n" + "\n".join(lines))
        return "".join(tails)

    # ------------------------------------------------------------------ stop
    def stop(self) -> dict[str, int]:
        """Stop safely (see :meth:`_stop`); Ctrl-C and SIGTERM meanwhile are held until it is done."""
        held: list[int] = []
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda signum, _frame: held.append(signum))
        try:
            return self._stop()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if held and previous.get(held[0]) is signal.default_int_handler:
                raise KeyboardInterrupt   # the stop is complete; now the interrupt may end the program

    def _stop(self) -> dict[str, int]:
        """Stop safely: the generator first, then deactivate the managed nodes (ramp to zero), then SIGINT all.

        What outlives ``stop_timeout_s`` after SIGINT is killed. Idempotent.
        """
        if self._stopping and not self.procs:
            return {}
        self._stopping = True
        try:
            self._stop_generator_and_ramp()
        except Exception as exc:  # noqa: BLE001 - whatever happened, every process is stopped below
            print(f"[launcher] safe stop incomplete ({type(exc).__name__}: {exc}); the nodes ramp on SIGINT",
                  file=sys.stderr, flush=True)
        order = sorted(self.procs, key=lambda n: 0 if n == "trajectory_generator" else 1)
        for name in order:
            self._signal(self.procs[name], signal.SIGINT)
        deadline = time.monotonic() + self.stop_timeout_s
        codes = {}
        for name in order:
            proc = self.procs[name]
            try:
                codes[name] = proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._signal(proc, signal.SIGKILL)
                codes[name] = proc.wait()
        for f in self._logs:
            f.close()
        self._logs.clear()
        self._tmp.cleanup()
        return codes

    def _stop_generator_and_ramp(self) -> None:
        # The source first, so that nothing new arrives; then each managed node deactivates, which
        # ramps its output to zero while the process still runs.
        gen = self.procs.get("trajectory_generator")
        if gen is not None:
            self._signal(gen, signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                gen.wait(timeout=self.stop_timeout_s)
        if self.lifecycle is not None:
            for spec in self.specs:
                proc = self.procs.get(spec.name)
                if spec.lifecycle and proc is not None and proc.poll() is None:
                    self.lifecycle.deactivate(self.fqn(spec), timeout_s=3.0)

    @staticmethod
    def _signal(proc: subprocess.Popen, sig) -> None:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False


class LifecycleClient:
    """Takes managed nodes through their transitions over ``<node>/change_state`` (lifecycle_msgs)."""

    def __init__(self, node, executor=None):
        self.node = node
        self.executor = executor

    def _spin(self, timeout_s: float) -> None:
        if self.executor is not None:
            self.executor.spin_once(timeout_sec=timeout_s)
        else:
            rclpy.spin_once(self.node, timeout_sec=timeout_s)

    def _call(self, service_type, name: str, request, timeout_s: float, attempt_s: float = 2.0):
        """Call a service, retrying: a request sent right after discovery can be lost."""
        client = self.node.create_client(service_type, name)
        deadline = time.monotonic() + timeout_s
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise GraphError(f"{name} not available after {timeout_s:.0f} s")
            while True:
                future = client.call_async(request)
                end = time.monotonic() + min(attempt_s, max(0.1, deadline - time.monotonic()))
                while not future.done() and time.monotonic() < end:
                    self._spin(0.02)
                if future.done():
                    return future.result()
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise GraphError(f"{name}: no answer after {timeout_s:.0f} s")
        finally:
            self.node.destroy_client(client)

    def state(self, fqn: str, timeout_s: float = 10.0) -> str:
        return self._call(GetState, f"{fqn}/get_state", GetState.Request(), timeout_s).current_state.label

    def transition(self, fqn: str, transition_id: int, timeout_s: float = 10.0) -> bool:
        """Request one transition; True if the node took it (False: refused, see the node's log)."""
        req = ChangeState.Request()
        req.transition = Transition(id=transition_id)
        return bool(self._call(ChangeState, f"{fqn}/change_state", req, timeout_s).success)

    def activate(self, fqn: str, timeout_s: float = 30.0) -> None:
        """Configure (if unconfigured) then activate; re-reads the state if a reply was lost."""
        steps = {"unconfigured": Transition.TRANSITION_CONFIGURE, "inactive": Transition.TRANSITION_ACTIVATE}
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.state(fqn, timeout_s)
            if state == "active":
                return
            if state not in steps or time.monotonic() > deadline:
                raise GraphError(f"{fqn} is {state!r}, cannot be made active (see its log)")
            took = self.transition(fqn, steps[state], max(1.0, deadline - time.monotonic()))
            if not took and self.state(fqn, timeout_s) == state:
                raise GraphError(f"{fqn}: {'configure' if state == 'unconfigured' else 'activate'} refused "
                                 "(see the node's log for why)")

    def deactivate(self, fqn: str, timeout_s: float = 3.0) -> bool:
        """Deactivate an active node (it ramps its output to zero); False if it could not be reached."""
        try:
            if self.state(fqn, timeout_s) != "active":
                return True
            return self.transition(fqn, Transition.TRANSITION_DEACTIVATE, timeout_s)
        except GraphError:
            return False

    def activate_all(self, fqns, timeout_s: float = 30.0, alive=None) -> None:
        """Take several managed nodes to *active* at once (each step sent to all, then awaited).

        Falls back to :meth:`activate` one by one if a concurrent step does not complete.
        ``alive`` (callable) is checked while waiting, so a node that died is reported at once.
        """
        fqns = list(fqns)
        clients = {f: self.node.create_client(ChangeState, f"{f}/change_state") for f in fqns}
        try:
            deadline = time.monotonic() + timeout_s
            for f, c in clients.items():
                while not c.wait_for_service(timeout_sec=0.2):
                    if alive is not None:
                        alive()
                    if time.monotonic() > deadline:
                        raise GraphError(f"{f}/change_state not available after {timeout_s:.0f} s")
            for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                futures = {}
                for f, c in clients.items():
                    req = ChangeState.Request()
                    req.transition = Transition(id=tid)
                    futures[f] = c.call_async(req)
                end = time.monotonic() + 2.0
                while time.monotonic() < end and not all(x.done() for x in futures.values()):
                    self._spin(0.02)
                if not all(x.done() and x.result().success for x in futures.values()):
                    break
            else:
                return
        finally:
            for c in clients.values():
                self.node.destroy_client(c)
        for f in fqns:  # slow path: state by state, with retries (also reports a refused configure)
            self.activate(f, timeout_s)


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


def parse_overrides(items) -> dict:
    """``node.param:=value`` strings to ``{node: {param: value}}`` (values parsed as YAML, as ros2 param does)."""
    out: dict = {}
    for item in items or []:
        key, sep, value = item.partition(":=")
        node, dot, param = key.partition(".")
        if not sep or not dot:
            raise ValueError(f"bad override {item!r}: expected node.param:=value")
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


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
    parser.add_argument("-p", "--param", action="append", metavar="NODE.PARAM:=VALUE", help="override a parameter")
    parser.add_argument("--nodes", default="",
                        help="start only these nodes of the graph, comma separated (the others run on another host, "
                             "started there with the same options: README 'Two machines')")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        specs = positioning_graph(args.drive_mode, args.feedforward_mode, parse_overrides(args.param),
                                  with_recorder=args.record, hardware=args.hardware, realtime=not args.batch)
    except ValueError as exc:
        print(f"[launcher] {exc}", file=sys.stderr, flush=True)
        return EXIT_BAD_ARGUMENTS
    if args.nodes:
        # The counts (who waits for how many readers) stay those of the whole graph: the other
        # host's nodes are readers too.
        wanted = [n.strip() for n in args.nodes.split(",") if n.strip()]
        unknown = sorted(set(wanted) - {s.name for s in specs})
        if unknown:
            print(f"[launcher] --nodes: {unknown} not in this graph (its nodes: {[s.name for s in specs]})",
                  file=sys.stderr, flush=True)
            return EXIT_BAD_ARGUMENTS
        specs = [s for s in specs if s.name in wanted]
    # The shipped defaults, then the user's files (their node-specific sections win), as the launch file does.
    files = [str(default_params_file())] + [f for f in (args.params_file or []) if Path(f) != default_params_file()]
    return run_graph(specs, args.namespace, files)


if __name__ == "__main__":
    sys.exit(main())
