"""Start, supervise and stop the node processes of one graph (no launch_ros needed).

Each node runs as its own process, resolved as ``ros2 run`` resolves it: the package's prefix
from the ament index (``AMENT_PREFIX_PATH``), then ``<prefix>/lib/<pkg>/<exe>``. Each process
gets its own process group, so Ctrl-C (SIGINT) reaches it through the launcher, and a process
that ignores SIGINT is killed after a timeout. Managed (lifecycle) nodes are taken to *active*
over their lifecycle services once, at start, as nav2's lifecycle manager does
(:class:`~piezo_bringup.lifecycle_client.LifecycleClient`).

Stopping is safe, whatever stops the graph (Ctrl-C once or twice, SIGTERM, a node that died):
the generator stops first, the managed nodes are deactivated (the amplifier ramps its output to
zero within the slew limit), then every node gets SIGINT.
"""

from __future__ import annotations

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

from piezo_bringup.errors import GraphError
from piezo_bringup.graph import DEFAULT_NAMESPACE, NodeSpec, write_params_file
from piezo_bringup.hosts import command_prefix, graph_environment, interrupt_when_parent_dies, pid_alive
from piezo_bringup.lifecycle_client import LifecycleClient

__all__ = ["TMP_PREFIX", "GraphProcesses", "localhost_environment", "remove_stale_temp_dirs", "resolve_executable"]

TMP_PREFIX = "piezo_graph_"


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
