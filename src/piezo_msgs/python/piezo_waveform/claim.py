"""One node per name on this machine: a lock file per (ROS domain, namespace, node name). Pure Python.

DDS discovery tells a new node who else runs, but only after a while: on a busy machine a running
graph's nodes appeared to a fresh participant after 0.02 to 2.6 s, so a one-second look misses a
duplicate about one time in two. A second ``/piezo/trajectory_generator`` started next to a running
graph interleaves its blocks with the first one's. On one machine the kernel answers at once:
every node holds an exclusive ``flock`` on its claim file for as long as its process lives (a
SIGKILLed process releases it too), and a second claim of the same name fails immediately, naming
the holder. Nodes on other hosts are still found by the DDS check (``ros_main.find_running``).
"""

from __future__ import annotations

import fcntl
import os
import tempfile
import time
from pathlib import Path

__all__ = ["DomainLease", "NodeClaim", "claim_dir", "held_claims", "lease_domain_id"]


def claim_dir() -> Path:
    """Where the claim files live (per user, shared by every process of this machine)."""
    return Path(tempfile.gettempdir()) / f"piezo_nodes_{os.getuid()}"


def _file(domain_id: int, fqn: str) -> Path:
    return claim_dir() / f"domain{int(domain_id)}{fqn.replace('/', '%')}.lock"


class NodeClaim:
    """An exclusive claim on a fully qualified node name in one ROS domain, on this machine.

    Parameters
    ----------
    domain_id : int
        ``ROS_DOMAIN_ID`` (graphs in different domains never see each other).
    fqn : str
        Fully qualified node name, ``/piezo/tube_sim``.

    """

    def __init__(self, domain_id: int, fqn: str):
        self.domain_id = int(domain_id)
        self.fqn = fqn
        self.path = _file(self.domain_id, fqn)
        self._fd: int | None = None

    def acquire(self) -> int | None:
        """Take the claim; None on success, else the holder's process id (0 if unknown)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        for attempt in range(5):
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                # A probe (held_claims) may hold a shared lock for a few microseconds; a node
                # that runs holds its lock for good.
                if attempt == 4:
                    holder = _read_pid(fd)
                    os.close(fd)
                    return holder
                time.sleep(0.02)
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)   # closing releases the flock
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
        return False


def _read_pid(fd: int) -> int:
    try:
        return int(os.pread(fd, 32, 0).decode().strip() or 0)
    except (OSError, ValueError):
        return 0


def held_claims(domain_id: int, fqns) -> dict[str, int]:
    """``{fqn: pid}`` of the names another live process holds on this machine (a probe, not a claim)."""
    out = {}
    for fqn in fqns:
        path = _file(domain_id, fqn)
        if not path.exists():
            continue
        fd = os.open(path, os.O_RDONLY)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                out[fqn] = _read_pid(fd)
            else:
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
    return out


class DomainLease:
    """A ROS domain id held for this process's lifetime, so concurrent sessions never share one.

    Two test sessions (or experiments) on one machine that picked the same domain id would see each
    other's graphs and refuse each other as a second graph. A lease is an exclusive ``flock`` on
    ``domain_lease<N>.lock`` next to the node claims; the kernel drops it when the process dies.
    """

    def __init__(self, domain_id: int, fd: int):
        self.domain_id = int(domain_id)
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def lease_domain_id(low: int = 1, high: int = 100, start: int | None = None) -> DomainLease:
    """Lease the first free domain id in ``[low, high]``, searching from ``start`` (default: by pid).

    Raises
    ------
    RuntimeError
        Every id of the range is leased by a live process.

    """
    if not 0 <= low <= high <= 232:
        raise ValueError(f"domain id range [{low}, {high}] is not within ROS 2's 0..232")
    span = high - low + 1
    first = (os.getpid() if start is None else int(start)) % span
    claim_dir().mkdir(parents=True, exist_ok=True)
    for k in range(span):
        domain_id = low + (first + k) % span
        fd = os.open(claim_dir() / f"domain_lease{domain_id}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        return DomainLease(domain_id, fd)
    raise RuntimeError(f"every ROS domain id in [{low}, {high}] is leased by a running process")
