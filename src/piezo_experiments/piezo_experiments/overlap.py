"""Graph runs overlapped: while one run streams, stops and is imaged, the next one boots.

Most of a short run's wall time is its node processes starting (each imports numpy, scipy and
rclpy: about 2 s of CPU), a CPU-bound phase, while streaming a batch run, stopping it safely and
imaging its bag leave a core idle. :func:`overlapped` runs jobs on a few sessions (each its own ROS
domain, so the runs' graphs cannot see each other) with a bounded number of boots at a time: a job
holds a slot of the :class:`BootGate` from its first process started until its last node is active. Results come back
in the jobs' order. Batch runs do not depend on the load, so the results are those of the same
runs one after another.

If a job fails, or the caller is interrupted (Ctrl-C), the others are cancelled: each running graph
is stopped safely (its output ramped to zero) before the error goes on.

BLAS runs on one thread meanwhile (threadpoolctl): OpenBLAS's own thread pool is not safe for calls
from two threads at once. Seen here: imaging one run (scipy's LinearNDInterpolator, many tiny
LU solves) while the next was planned, the main thread spun in OpenBLAS's ``exec_blas_async_wait``
for 10 minutes.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

from threadpoolctl import threadpool_limits

__all__ = ["BootGate", "Cancelled", "overlapped"]


class Cancelled(RuntimeError):
    """A job that did not start: another failed first, or the caller stopped."""


class BootGate:
    """``slots`` boots at a time: :meth:`booting` holds a slot until ``started`` is called (or the block ends)."""

    def __init__(self, slots: int = 1):
        self._lock = threading.BoundedSemaphore(slots)

    @contextlib.contextmanager
    def booting(self) -> Iterator[Callable[..., None]]:
        """Wait for the gate; yield the callback that opens it (idempotent), opened at the latest on exit."""
        self._lock.acquire()
        held = [True]

        def started(*_args) -> None:
            if held[0]:
                held[0] = False
                self._lock.release()

        try:
            yield started
        finally:
            started()


def overlapped(jobs: Iterable, sessions: list, work: Callable, cancel: threading.Event | None = None,
               boot_slots: int = 1) -> Iterator:
    """Yield ``work(job, session, gate, cancel)`` for every job, in order, running ``len(sessions)`` at once.

    Parameters
    ----------
    jobs : iterable
        What to run, in the order the results are wanted.
    sessions : list
        One per job in flight; a job gets a free one, used by one job at a time.
    work : callable
        ``work(job, session, gate, cancel)``: the job's runs, each booted inside ``gate.booting()``,
        stopping early once ``cancel`` is set.
    cancel : threading.Event, optional
        Set here when a job fails or the consumer stops early (also by KeyboardInterrupt).
    boot_slots : int
        Boots at a time.

    """
    cancel = cancel or threading.Event()
    gate = BootGate(boot_slots)
    free: queue.Queue = queue.Queue()
    first_failure: list[BaseException] = []   # what cancelled the others, reported instead of their cancellation
    for s in sessions:
        free.put(s)

    def task(job):
        if cancel.is_set():
            raise Cancelled(f"{job}: not started (another run failed, or the caller stopped)")
        session = free.get()
        try:
            return work(job, session, gate, cancel)
        except BaseException as exc:
            if not cancel.is_set():
                first_failure.append(exc)
            cancel.set()      # at once: the next job this worker takes must not start
            raise
        finally:
            free.put(session)

    with threadpool_limits(limits=1, user_api="blas"):
        pool = ThreadPoolExecutor(max_workers=max(1, len(sessions)), thread_name_prefix="graph-run")
        futures = [pool.submit(task, job) for job in jobs]
        try:
            for f in futures:
                yield f.result()
        except Exception as exc:
            cancel.set()
            if first_failure and first_failure[0] is not exc:
                raise first_failure[0] from exc
            raise
        finally:
            if not all(f.done() for f in futures):
                cancel.set()          # the consumer left early (or Ctrl-C): no new graph, the running ones stopped
            for f in futures:
                f.cancel()
            pool.shutdown(wait=True)
