"""Helpers for graph-level tests: real node executables as processes, a test node on the topics.

Executables are resolved the way ``ros2 run`` resolves them (ament index ->
``<prefix>/lib/<pkg>/<exe>``), each runs as its own process (own process group), and the
test talks to them only over topics and services.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rclpy
from piezo_bringup.graph import default_params_file, positioning_graph
from piezo_bringup.launcher import GraphProcesses, LifecycleClient, resolve_executable
from piezo_waveform.ros_glue import waveform_msg, waveform_qos
from rclpy.executors import SingleThreadedExecutor

__all__ = ["TestNode", "graph", "run_executable", "run_spinning", "start_executable", "stop_process", "waveform"]


class TestNode:
    """An rclpy node in its own context, with helpers to collect messages and wait."""

    def __init__(self, name: str = "graph_test", namespace: str = "/piezo"):
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=int(os.environ["ROS_DOMAIN_ID"]),
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def collect(self, msg_type, topic: str, qos=None) -> list:
        """Subscribe and return the list the messages are appended to."""

        box: list = []
        self.node.create_subscription(msg_type, topic, box.append, qos if qos is not None else waveform_qos())
        return box

    def spin_until(self, predicate, timeout_s: float, procs: GraphProcesses | None = None) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if procs is not None:
                procs.check_alive()
            if predicate():
                return True
        return bool(predicate())

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def lifecycle(self) -> LifecycleClient:
        return LifecycleClient(self.node, self.executor)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@contextmanager
def graph(test_node: TestNode, drive_mode="voltage", feedforward_mode="dc_gain", overrides=None,
          namespace="/piezo", log_dir=None, params_files=None, extra_subscribers=None, with_monitor=True,
          with_recorder=False, recorder_parameters=None, hardware="sim", realtime=False, with_view=False):
    """Start the positioning graph (all nodes active) and stop it afterwards (safely: ramps first)."""
    specs = positioning_graph(drive_mode, feedforward_mode, overrides, with_monitor=with_monitor,
                              with_recorder=with_recorder, recorder_parameters=recorder_parameters,
                              extra_subscribers=extra_subscribers, hardware=hardware, realtime=realtime,
                              with_view=with_view)
    files = [default_params_file()] + list(params_files or [])
    procs = GraphProcesses(specs, namespace, files, env=dict(os.environ), log_dir=log_dir)
    try:
        procs.start(test_node.lifecycle())
        yield procs
    finally:
        procs.stop()


def start_executable(package: str, executable: str, *ros_args: str, namespace: str = "/piezo",
                     log_path: Path | None = None) -> subprocess.Popen:
    """Start one node executable (as ``ros2 run`` would) in its own process group."""
    exe = resolve_executable(package, executable)
    cmd = [str(exe), "--ros-args", "-r", f"__ns:={namespace}", *ros_args]
    out = open(log_path, "wb") if log_path else subprocess.PIPE  # noqa: SIM115
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, env=dict(os.environ))


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> int:
    """SIGINT to the process group, SIGKILL after ``timeout_s``."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


def run_executable(package: str, executable: str, *ros_args: str, timeout_s: float = 30.0) -> tuple[int, str]:
    """Run a node executable to completion; return (exit code, combined output)."""
    proc = start_executable(package, executable, *ros_args)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        stop_process(proc)
        out, _ = proc.communicate()
    return proc.returncode, out.decode(errors="replace")


def run_spinning(test_node: TestNode, cmd: list[str], timeout_s: float = 120.0, **popen) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, capture_output=True, text=True)`` while ``test_node`` keeps taking its messages.

    A test node that blocks in ``subprocess.run`` takes nothing for as long: its readers' histories
    fill, and the streams it watches lose blocks that the graph did publish.
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    out: dict[str, str] = {}
    readers = [threading.Thread(target=lambda k=k, f=f: out.__setitem__(k, f.read()), daemon=True)
               for k, f in (("stdout", proc.stdout), ("stderr", proc.stderr))]
    for r in readers:
        r.start()
    if not test_node.spin_until(lambda: proc.poll() is not None, timeout_s):
        proc.kill()
        proc.wait()
        raise subprocess.TimeoutExpired(cmd, timeout_s)
    for r in readers:
        r.join(10.0)
    return subprocess.CompletedProcess(cmd, proc.returncode, out.get("stdout", ""), out.get("stderr", ""))


def waveform(first_sample: int, samples, sample_rate=63000.0, quantity="position", unit="um"):

    return waveform_msg(first_sample, np.asarray(samples, float), sample_rate, quantity, unit)
