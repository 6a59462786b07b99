"""The ``main()`` of every node: start, refuse a duplicate of a running node, spin, stop safely."""

from __future__ import annotations

import gc
import os
import signal
import sys
import time
import traceback

import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from piezo_waveform.claim import NodeClaim
from piezo_waveform.intake import ERROR

__all__ = ["NAMESPACE_CHECKED_ENV", "DuplicateNodeError", "find_running", "run_node"]

EXIT_INVALID_PARAMETERS = 2
EXIT_DUPLICATE = 3


class DuplicateNodeError(RuntimeError):
    """A node of the same fully qualified name already runs in this domain."""


def find_running(context, names, namespace: str, wait_s: float = 1.0) -> list[str]:
    """Fully qualified names of ``names`` in ``namespace`` that a live node already holds.

    Waits ``wait_s`` for discovery, then asks each candidate's parameter service: a node that was
    SIGKILLed stays in the DDS graph until its lease expires, but it no longer answers.
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    probe = rclpy.create_node(f"_piezo_probe_{os.getpid()}", context=context, start_parameter_services=False,
                              enable_rosout=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    try:
        wanted = set(names)
        deadline = time.monotonic() + wait_s
        found: set = set()
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            found = {(n_ns.rstrip("/") or "", n) for n, n_ns in probe.get_node_names_and_namespaces()}
            found = {n for s, n in found if s == ns and n in wanted}
        alive = []
        for name in sorted(found):
            client = probe.create_client(GetParameters, f"{ns}/{name}/get_parameters")
            try:
                if client.wait_for_service(timeout_sec=1.0):
                    future = client.call_async(GetParameters.Request(names=["use_sim_time"]))
                    end = time.monotonic() + 1.5
                    while not future.done() and time.monotonic() < end:
                        executor.spin_once(timeout_sec=0.05)
                    if future.done():
                        alive.append(f"{ns}/{name}")
            finally:
                probe.destroy_client(client)
        return alive
    finally:
        executor.shutdown()
        probe.destroy_node()


#: Set (to 1) by a launcher that has just checked the namespace for a running graph itself; its
#: nodes then skip their own check, which costs each node a second of discovery at start-up.
NAMESPACE_CHECKED_ENV = "PIEZO_NAMESPACE_CHECKED"


def run_node(make_node, name: str, args=None, duplicate_check_s: float = 1.0, executor_factory=None) -> int:
    """The ``main()`` of every node: init, refuse a duplicate, build, spin until SIGINT/SIGTERM, stop safely.

    - Refused parameters (ValueError/OSError/ParameterException while the node is built) print the
      reason and return 2.
    - A live node of the same name in the same namespace (a second graph) prints the reason and
      returns 3; nothing of the running one is touched. (Skipped when the launcher that started
      this node has checked the namespace itself: ``PIEZO_NAMESPACE_CHECKED`` in the environment.)
    - SIGINT (Ctrl-C, ``ros2 launch``) and SIGTERM only set a flag that the spin loop checks
      between callbacks: a KeyboardInterrupt raised inside rclpy's message conversion surfaces as a
      RuntimeError and a non-zero exit (seen at about 1 stop in 10), so the signal never interrupts
      a callback. A second signal while stopping is ignored: the stop (a ramp to zero) completes.
    - An exception escaping a callback is logged with its traceback and reported on
      ``/diagnostics`` (``callback_error``), and the node keeps running: every callback fails closed.
    - Before exit, ``node.prepare_stop()`` runs if the node has one (managed nodes deactivate,
      ramping their output to zero).
    - ``executor_factory`` makes the executor (default: ``SingleThreadedExecutor``).
    """
    stop: list = []
    previous = {sig: signal.signal(sig, lambda signum, _frame: stop.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    claim = None
    try:
        context = rclpy.get_default_context()
        node_name, namespace = _planned_name(name, args)
        fqn = "/".join(["", *namespace.strip("/").split("/"), node_name]).replace("//", "/")
        # On this machine the claim answers at once (a lock the process holds while it lives);
        # nodes of the same name on other hosts are found by DDS discovery, below.
        claim = NodeClaim(context.get_domain_id(), fqn)
        holder = claim.acquire()
        running = [fqn] if holder is not None else []
        if not running and duplicate_check_s > 0 and not os.environ.get(NAMESPACE_CHECKED_ENV):
            running = find_running(context, [node_name], namespace, duplicate_check_s)
        if running:
            where = f" (process {holder} on this machine)" if holder else ""
            print(f"{name}: refused to start: {running[0]} is already running in this ROS domain "
                  f"(ROS_DOMAIN_ID={_domain()}){where}. Change it with `ros2 param set {running[0]} ...`, or start "
                  "this one in another namespace (--ros-args -r __ns:=/other).", file=sys.stderr, flush=True)
            return EXIT_DUPLICATE
        try:
            node = make_node()
        except (ValueError, OSError, ParameterException) as exc:
            print(f"{name}: invalid parameters: {exc}", file=sys.stderr, flush=True)
            return EXIT_INVALID_PARAMETERS
        # Everything built so far (numpy, scipy, the node) lives until exit: freezing it keeps the
        # collector's full passes, which otherwise walk it all, from stalling a block by tens of
        # milliseconds at run time.
        gc.freeze()
        executor = (executor_factory or SingleThreadedExecutor)()
        executor.add_node(node)
        try:
            _spin(executor, node, lambda: bool(stop))
            if hasattr(node, "prepare_stop") and rclpy.ok():
                node.prepare_stop()
                # Deliver what the stop published (the ramp, a last status).
                end = time.monotonic() + 0.2
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.02)
        except ExternalShutdownException:
            pass
        finally:
            executor.shutdown()
    finally:
        if node is not None:
            node.destroy_node()
        if claim is not None:
            claim.release()
        rclpy.try_shutdown()
        # Not the previous handlers: a Ctrl-C now (a second one, or a launcher's late SIGINT) would
        # raise KeyboardInterrupt in a process that is exiting anyway and print a traceback.
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)
    return 0


def _spin(executor, node, stopped) -> None:
    while not stopped() and rclpy.ok():
        try:
            executor.spin_once(timeout_sec=0.2)   # a signal is seen within 0.2 s
        except (ExternalShutdownException, KeyboardInterrupt):
            raise
        except Exception as exc:  # noqa: BLE001 - fail closed: report, keep the node alive
            text = "".join(traceback.format_exception(exc)).rstrip()
            node.get_logger().error(f"callback raised {type(exc).__name__}: {exc}\n{text}")
            diag = getattr(node, "diag", None)
            if diag is not None:
                diag.event("callback_error", f"{type(exc).__name__}: {exc}", ERROR)


def _planned_name(default_name: str, args) -> tuple[str, str]:
    """(node name, namespace) the node will get from ``__node:=`` / ``__ns:=`` remaps on the command line."""
    argv = list(sys.argv if args is None else args)
    name, namespace = default_name, "/"
    for i, a in enumerate(argv):
        if a in ("-r", "--remap") and i + 1 < len(argv):
            key, _, value = argv[i + 1].partition(":=")
            if key in ("__node", "__name"):
                name = value
            elif key == "__ns":
                namespace = value
    return name, namespace


def _domain() -> str:
    return os.environ.get("ROS_DOMAIN_ID", "0")
