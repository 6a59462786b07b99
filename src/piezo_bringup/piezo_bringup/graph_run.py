"""Running a graph to completion from Python: start it, wait until done or time out, stop it safely.

:class:`GraphSession` is an rclpy context of its own with a probe node (for lifecycle calls and for
watching topics); :func:`run_until` is the one "start, spin until done, time out, stop" loop the
experiments, the iterative learning runs and the benchmarks share.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from piezo_waveform.claim import lease_domain_id
from piezo_waveform.ros_glue import NAMESPACE_CHECKED_ENV
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from piezo_bringup.errors import GraphError
from piezo_bringup.graph import NodeSpec
from piezo_bringup.hosts import PROFILE_ENVS
from piezo_bringup.launcher import check_not_running
from piezo_bringup.lifecycle_client import LifecycleClient
from piezo_bringup.processes import GraphProcesses, localhost_environment

__all__ = ["GraphSession", "experiment_domain_id", "run_until"]


_LEASES: list = []


def experiment_domain_id() -> int:
    """The user's ROS_DOMAIN_ID if set, else a free one (1..100) leased for this process's life."""
    if os.environ.get("ROS_DOMAIN_ID"):
        return int(os.environ["ROS_DOMAIN_ID"])
    if not _LEASES:
        _LEASES.append(lease_domain_id(1, 100))
    return _LEASES[0].domain_id


class GraphSession:
    """An rclpy context and a probe node, for starting graphs and watching them.

    DDS stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless
    ``PIEZO_KEEP_DISCOVERY`` is set, in which case the caller's range is kept (a multi-host rig), or
    the session runs on a two-host rig (:mod:`piezo_bringup.hosts`: discovery on its link). The
    probe's own participant gets the same settings as the nodes (range, peers, Fast DDS profile).
    """

    def __init__(self, domain_id: int | None = None, namespace: str = "/piezo", node_name: str = "piezo_experiment"):
        self.domain_id = experiment_domain_id() if domain_id is None else domain_id
        self.env = localhost_environment(self.domain_id)
        if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") and os.environ.get("PIEZO_KEEP_DISCOVERY"):
            self.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
            if os.environ.get("ROS_STATIC_PEERS"):
                self.env["ROS_STATIC_PEERS"] = os.environ["ROS_STATIC_PEERS"]
        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", *PROFILE_ENVS):
            if key in self.env:
                os.environ[key] = self.env[key]
            else:
                os.environ.pop(key, None)
        os.environ["ROS_DOMAIN_ID"] = str(self.domain_id)
        self.namespace = namespace
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        # One name per session of a process: rosout keeps one publisher per logger name.
        self.node = rclpy.create_node(node_name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._checked = False

    def lifecycle(self) -> LifecycleClient:
        return LifecycleClient(self.node, self.executor)

    def check_not_running(self, names, namespace: str | None = None) -> None:
        """Refuse (GraphRunning) if a node of ``names`` runs in the namespace already.

        The first check waits for discovery; later ones read this session's graph view, which is
        current by then.
        """
        check_not_running(self.context, namespace or self.namespace, list(names),
                          wait_s=0.05 if self._checked else 1.5)
        self._checked = True

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def run_until(session: GraphSession, specs: list[NodeSpec], params_files, done: Callable[[], bool],
              timeout_s: float, namespace: str = "/piezo", log_dir=None, subscriptions=(),
              progress: Callable[[], str] | None = None, after_start: Callable[[GraphProcesses], None] | None = None,
              grace_s: float = 0.2, procs_factory=GraphProcesses) -> float:
    """Start the graph, spin until ``done()`` or ``timeout_s``, stop it (safely); return the wall time [s].

    Parameters
    ----------
    session : GraphSession
        The probe's context and node (it takes the managed nodes to active).
    specs : list of NodeSpec
        The graph (:func:`piezo_bringup.graph.positioning_graph`).
    params_files : list of path
        ROS 2 parameter files given to every node, in order.
    done : callable
        Returns True once the run has what it needs.
    timeout_s : float
        Wall time after which the run fails (GraphError).
    namespace : str
        Namespace of the graph.
    log_dir : path, optional
        Where each node's output goes (``<name>.log``).
    subscriptions : iterable of (msg_type, topic, callback, qos)
        The probe's subscriptions while the graph runs (destroyed afterwards).
    progress : callable, optional
        Text for the timeout message (what was measured so far).
    after_start : callable, optional
        Called with the processes once every node is up (fault injection in benchmarks).
    grace_s : float
        Spinning after ``done()``, so that the recorder takes the same blocks off the wire.
    procs_factory : callable
        Builds the processes (:class:`~piezo_bringup.processes.GraphProcesses`; benchmarks wrap it).

    Raises
    ------
    GraphRunning
        Another graph runs in the namespace (it is not touched).
    GraphError
        A node died or the run timed out; the graph is stopped either way.

    """
    session.check_not_running([s.name for s in specs], namespace)
    subs = [session.node.create_subscription(t, topic, cb, qos) for t, topic, cb, qos in subscriptions]
    t0 = time.monotonic()
    # Checked just now: the nodes need not each spend a second on the same check.
    env = dict(session.env, **{NAMESPACE_CHECKED_ENV: "1"})
    procs = procs_factory(specs, namespace, [Path(p) for p in params_files], env=env, log_dir=log_dir)
    try:
        procs.start(session.lifecycle())
        if after_start is not None:
            after_start(procs)
        while not done():
            session.spin(0.05)
            procs.check_alive()
            if time.monotonic() - t0 > timeout_s:
                raise GraphError(f"run timed out after {timeout_s:.0f} s" + (f" ({progress()})" if progress else ""))
        end = time.monotonic() + grace_s
        while time.monotonic() < end:
            session.spin(0.02)
    finally:
        procs.stop()
        for s in subs:
            session.node.destroy_subscription(s)
    return time.monotonic() - t0
