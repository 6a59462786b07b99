"""Process launcher for the graph, for machines without launch_ros (and for tests and experiments).

Each node runs as its own process, resolved as ``ros2 run`` resolves it: the package's
prefix from the ament index (``AMENT_PREFIX_PATH``), then ``<prefix>/lib/<pkg>/<exe>``.
Each process gets its own process group so Ctrl-C (SIGINT) can be forwarded to it, and
a process that ignores SIGINT is killed after a timeout. If any node dies, everything
is stopped and the launcher exits non-zero. Managed (lifecycle) nodes are taken to
*active* over their lifecycle services, as nav2's lifecycle manager does.

Usage::

    launcher [--namespace /piezo] [--params-file FILE] [--drive-mode voltage]
             [--feedforward-mode dc_gain] [-p node.param:=value ...]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from piezo_bringup.graph import (
    DEFAULT_NAMESPACE,
    DRIVE_MODES,
    FEEDFORWARD_MODES,
    NodeSpec,
    default_params_file,
    positioning_graph,
    write_params_file,
)

__all__ = ["GraphError", "GraphProcesses", "localhost_environment", "resolve_executable", "main"]


class GraphError(RuntimeError):
    """A node could not be started, configured or activated, or died."""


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
    """Environment for graphs started by tests, benchmarks and demos: DDS stays on loopback."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _interrupt_when_parent_dies() -> None:
    """In the child before exec: SIGINT it when the starting thread dies (Linux PR_SET_PDEATHSIG).

    The nodes run in sessions of their own (a Ctrl-C in the terminal reaches the launcher, which
    stops them in order); this keeps a launcher, benchmark or test that is itself killed
    (SIGKILL, a CI timeout) from leaving a graph running on the machine.
    """
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGINT)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass   # not Linux: no such guard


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
        self._logs = []
        self._tmp = tempfile.TemporaryDirectory(prefix="piezo_graph_")
        self._stopping = False

    # ------------------------------------------------------------------ start
    def command(self, spec: NodeSpec) -> list[str]:
        exe = resolve_executable(spec.package, spec.executable, self.env)
        cmd = [str(exe), "--ros-args", "-r", f"__ns:={self.namespace}", "-r", f"__node:={spec.name}"]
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
                                start_new_session=True, preexec_fn=_interrupt_when_parent_dies)
        self.procs[spec.name] = proc
        return proc

    def start(self, lifecycle_manager=None, activate_timeout_s: float = 30.0) -> None:
        """Start every node; managed nodes are configured and activated before the rest start.

        ``lifecycle_manager`` is a callable ``(fully_qualified_name, timeout_s) -> None``
        that takes a managed node to *active* (see :class:`LifecycleClient`); without it,
        managed nodes are left unconfigured.
        """
        # All at once: start-up dominates a short run, and every producer holds its first
        # blocks until its readers are matched (managed nodes subscribe only when active).
        for spec in self.specs:
            self.start_node(spec)
        managed = [f"{self.namespace.rstrip('/')}/{s.name}" for s in self.specs if s.lifecycle]
        if lifecycle_manager is not None and managed:
            self.check_alive()
            owner = getattr(lifecycle_manager, "__self__", None)
            if isinstance(owner, LifecycleClient):  # all managed nodes at once
                owner.activate_all(managed, activate_timeout_s)
            else:
                for fqn in managed:
                    lifecycle_manager(fqn, activate_timeout_s)
            self.check_alive()

    # -------------------------------------------------------------- supervise
    def dead(self) -> dict[str, int]:
        """Nodes whose process has exited, with their exit codes."""
        return {name: p.returncode for name, p in self.procs.items() if p.poll() is not None}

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

    def wait(self, poll_s: float = 0.2) -> int:
        """Block until a node exits; return 0 if none failed, else 1 (then stop the rest)."""
        while True:
            dead = self.dead()
            if dead:
                return 0 if all(c == 0 for c in dead.values()) else 1
            time.sleep(poll_s)

    # ------------------------------------------------------------------ stop
    def stop(self) -> dict[str, int]:
        """SIGINT every process group (the source first), SIGKILL what outlives the timeout."""
        self._stopping = True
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

    @staticmethod
    def _signal(proc: subprocess.Popen, sig) -> None:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False


class LifecycleClient:
    """Takes managed nodes to *active* over ``<node>/change_state`` (lifecycle_msgs)."""

    def __init__(self, node, executor=None):
        self.node = node
        self.executor = executor

    def _call(self, service_type, name: str, request, timeout_s: float, attempt_s: float = 2.0):
        """Call a service, retrying: a request sent right after discovery can be lost."""
        import rclpy

        client = self.node.create_client(service_type, name)
        deadline = time.monotonic() + timeout_s
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise GraphError(f"{name} not available after {timeout_s:.0f} s")
            while True:
                future = client.call_async(request)
                wait = min(attempt_s, max(0.1, deadline - time.monotonic()))
                if self.executor is not None:
                    self.executor.spin_until_future_complete(future, timeout_sec=wait)
                else:
                    rclpy.spin_until_future_complete(self.node, future, timeout_sec=wait)
                if future.done():
                    return future.result()
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise GraphError(f"{name}: no answer after {timeout_s:.0f} s")
        finally:
            self.node.destroy_client(client)

    def state(self, fqn: str, timeout_s: float = 10.0) -> str:
        from lifecycle_msgs.srv import GetState

        return self._call(GetState, f"{fqn}/get_state", GetState.Request(), timeout_s).current_state.label

    def transition(self, fqn: str, transition_id: int, timeout_s: float = 10.0) -> None:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        req = ChangeState.Request()
        req.transition = Transition(id=transition_id)
        if not self._call(ChangeState, f"{fqn}/change_state", req, timeout_s).success:
            raise GraphError(f"{fqn}: lifecycle transition {transition_id} refused (see the node's log for why)")

    def activate(self, fqn: str, timeout_s: float = 30.0) -> None:
        """Configure (if unconfigured) then activate; re-reads the state if a reply was lost."""
        from lifecycle_msgs.msg import Transition

        steps = {"unconfigured": Transition.TRANSITION_CONFIGURE, "inactive": Transition.TRANSITION_ACTIVATE}
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.state(fqn, timeout_s)
            if state == "active":
                return
            if state not in steps or time.monotonic() > deadline:
                raise GraphError(f"{fqn} is {state!r}, cannot be made active (see its log)")
            try:
                self.transition(fqn, steps[state], max(1.0, deadline - time.monotonic()))
            except GraphError:
                # A refused transition is final unless the state moved on meanwhile.
                if self.state(fqn, timeout_s) == state:
                    raise


    def activate_all(self, fqns, timeout_s: float = 30.0) -> None:
        """Take several managed nodes to *active* at once (each step sent to all, then awaited).

        Falls back to :meth:`activate` one by one if a concurrent step does not complete.
        """
        import rclpy
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        fqns = list(fqns)
        clients = {f: self.node.create_client(ChangeState, f"{f}/change_state") for f in fqns}
        try:
            for f, c in clients.items():
                if not c.wait_for_service(timeout_sec=timeout_s):
                    raise GraphError(f"{f}/change_state not available after {timeout_s:.0f} s")
            for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                futures = {}
                for f, c in clients.items():
                    req = ChangeState.Request()
                    req.transition = Transition(id=tid)
                    futures[f] = c.call_async(req)
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline and not all(x.done() for x in futures.values()):
                    if self.executor is not None:
                        self.executor.spin_once(timeout_sec=0.02)
                    else:
                        rclpy.spin_once(self.node, timeout_sec=0.02)
                if not all(x.done() and x.result().success for x in futures.values()):
                    break
            else:
                return
        finally:
            for c in clients.values():
                self.node.destroy_client(c)
        for f in fqns:  # slow path: state by state, with retries (also reports a refused configure)
            self.activate(f, timeout_s)


def run_graph(specs: list[NodeSpec], namespace: str, params_files, env: dict | None = None) -> int:
    """Run a graph in the foreground until Ctrl-C or until a node dies; the exit status says which."""
    import rclpy

    procs = GraphProcesses(specs, namespace, params_files, env=env)
    interrupted = False

    def on_sigint(*_):
        nonlocal interrupted
        interrupted = True

    rclpy.init(args=None, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("piezo_launcher", namespace=namespace)
    old = signal.signal(signal.SIGINT, on_sigint)
    old_term = signal.signal(signal.SIGTERM, on_sigint)  # a SIGTERM stops the graph the same way
    status = 0
    try:
        procs.start(LifecycleClient(node).activate)
        print(f"[launcher] {len(procs.procs)} nodes running in {namespace}; Ctrl-C stops them", flush=True)
        while not interrupted:
            dead = procs.dead()
            if dead:
                print(f"[launcher] node exited: {dead}; stopping the graph", file=sys.stderr, flush=True)
                status = 1
                break
            time.sleep(0.2)
    except GraphError as exc:
        print(f"[launcher] {exc}", file=sys.stderr, flush=True)
        status = 1
    finally:
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)
        procs.stop()
        node.destroy_node()
        rclpy.shutdown()
    return status


def parse_overrides(items) -> dict:
    """``node.param:=value`` strings to ``{node: {param: value}}`` (values parsed as YAML)."""
    import yaml

    out: dict = {}
    for item in items or []:
        key, sep, value = item.partition(":=")
        node, dot, param = key.partition(".")
        if not sep or not dot:
            raise SystemExit(f"bad override {item!r}: expected node.param:=value")
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="launcher", description=__doc__.split("\n\n")[0])
    parser.add_argument("--namespace", default=DEFAULT_NAMESPACE)
    parser.add_argument("--params-file", default=str(default_params_file()))
    parser.add_argument("--drive-mode", choices=DRIVE_MODES, default="voltage")
    parser.add_argument("--feedforward-mode", choices=FEEDFORWARD_MODES, default="dc_gain")
    parser.add_argument("-p", "--param", action="append", metavar="NODE.PARAM:=VALUE", help="override a parameter")
    args = parser.parse_args(argv)
    specs = positioning_graph(args.drive_mode, args.feedforward_mode, parse_overrides(args.param))
    return run_graph(specs, args.namespace, [args.params_file])


if __name__ == "__main__":
    sys.exit(main())
