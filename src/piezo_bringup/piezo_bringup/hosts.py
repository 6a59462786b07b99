"""Two hosts on one machine: the graph split across two network namespaces joined by a veth pair.

Real rigs often split the graph: a real-time computer next to the scanner runs the hardware side
(``amplifier`` + ``tube_sim``, or ``daq_driver``), a workstation the rest (generator, feedforward,
monitor, recorder). :class:`TwoHostRig` makes two such "hosts" here, each a network namespace with only
``lo`` and its end of a veth pair (``10.77.0.1`` on host A, ``10.77.0.2`` on host B, nothing else
routed), so that the middleware really crosses a link: UDP, fragmentation, socket buffers, the
reliable protocol's resends, and link faults (``ip link set ... down``).

A process started inside host A with :data:`RIG_ENV` set (what :func:`run_split` does) finds the rig
from its environment: :func:`command_prefix` puts the hardware side's processes on host B
(``ip netns exec``), and :func:`graph_environment` gives every process the two-host DDS settings:
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and the peers' addresses in ``ROS_STATIC_PEERS``; every
graph, split or not, gets the shipped Fast DDS profile (:func:`fastdds_profile`). The launcher, the
experiments and the benchmark build their processes' command lines and environments through these
two functions, so all of them run split without knowing it.

The rig removes its namespaces (and so the veth pair) and every process in them when it is closed,
on Ctrl-C and SIGTERM, and at exit; a rig whose owner was SIGKILLed is removed by the next one.
Needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN) and ``ip`` (iproute2).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from piezo_bringup.graph import default_params_file

__all__ = ["HARDWARE_NODES", "RIG_ENV", "TwoHostRig", "command_prefix", "fastdds_profile", "graph_environment",
           "PROFILE_ENVS", "interrupt_when_parent_dies", "pid_alive", "remove_stale_rigs", "run_split", "with_profile"]

#: Nodes that stand where the hardware is: on host B.
HARDWARE_NODES = ("amplifier", "tube_sim", "daq_driver", "daq_emulator")
#: Set in the environment of processes that run on a rig: "<netns of A>,<netns of B>,<address of A>,<address of B>".
RIG_ENV = "PIEZO_TWO_HOSTS"
#: Where Fast DDS looks for its XML profile: FASTRTPS_... in Fast DDS 2.x (Jazzy's 2.14 reads only this
#: one, checked here), FASTDDS_... from Fast DDS 3. Both are set; a value you set in either wins.
PROFILE_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
_NAME = re.compile(r"^pz(\d+)([ab])$")
SUBNET = "10.77.0"


def fastdds_profile() -> Path:
    """The shipped Fast DDS profile, ``config/fastdds_hosts.xml`` (found as ``default_params_file`` finds its file)."""
    return default_params_file().with_name("fastdds_hosts.xml")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def interrupt_when_parent_dies() -> None:
    """In the child before exec: SIGINT it when the starting thread dies (Linux PR_SET_PDEATHSIG).

    The nodes run in sessions of their own (a Ctrl-C in the terminal reaches the launcher, which
    stops them in order); this keeps a launcher, benchmark or test that is itself killed (SIGKILL,
    a CI timeout) from leaving a graph running on the machine. SIGINT, not SIGKILL: a managed node
    then still ramps its output to zero before it exits. ``ip netns exec`` execs the command (no
    fork), so the guard holds on a rig's host too.
    """
    with contextlib.suppress(OSError, AttributeError):   # not Linux: no such guard
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGINT)   # 1 = PR_SET_PDEATHSIG


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _netns_names() -> list[str]:
    out = _ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _kill_netns_processes(name: str, timeout_s: float = 3.0) -> None:
    """SIGINT every process in network namespace ``name`` (a safe stop), SIGKILL what is left after ``timeout_s``."""
    for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 1.0)):
        pids = [int(p) for p in _ip("netns", "pids", name, check=False).stdout.split() if p.isdigit()]
        pids = [p for p in pids if p != os.getpid()]
        if not pids:
            return
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        end = time.monotonic() + wait_s
        while time.monotonic() < end and any(pid_alive(p) for p in pids):
            time.sleep(0.05)


def remove_stale_rigs() -> list[str]:
    """Remove the namespaces of rigs whose owner process is gone (SIGKILLed); returns their names."""
    removed = []
    for name in _netns_names():
        m = _NAME.match(name)
        if m and not pid_alive(int(m.group(1))):
            _kill_netns_processes(name, 1.0)
            _ip("netns", "del", name, check=False)
            removed.append(name)
    return removed


class TwoHostRig:
    """Hosts A and B: network namespaces ``pz<pid>a`` / ``pz<pid>b``, veth ``pz<pid>va`` <-> ``pz<pid>vb``.

    Use as a context manager (or :meth:`open` / :meth:`close`). ``mtu`` is the link's MTU (1500, as
    on Ethernet: 8 kB blocks are fragmented into 6 IP fragments, 32 kB ones into 23).
    """

    def __init__(self, owner_pid: int | None = None, mtu: int = 1500):
        pid = os.getpid() if owner_pid is None else owner_pid
        self.netns = {"A": f"pz{pid}a", "B": f"pz{pid}b"}
        self.veth = {"A": f"pz{pid}va", "B": f"pz{pid}vb"}
        self.address = {"A": f"{SUBNET}.1", "B": f"{SUBNET}.2"}
        self.mtu = int(mtu)
        self.is_open = False

    # ------------------------------------------------------------------ life
    def open(self) -> TwoHostRig:
        if os.geteuid() != 0:
            raise PermissionError("the two-host rig needs root (ip netns add, ip link add)")
        remove_stale_rigs()
        for host in "AB":
            if self.netns[host] in _netns_names():
                _kill_netns_processes(self.netns[host], 1.0)
                _ip("netns", "del", self.netns[host], check=False)
        try:
            for host in "AB":
                _ip("netns", "add", self.netns[host])
            self.is_open = True
            _ip("link", "add", self.veth["A"], "type", "veth", "peer", "name", self.veth["B"])
            for host in "AB":
                ns, dev = self.netns[host], self.veth[host]
                _ip("link", "set", dev, "netns", ns)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", dev, "mtu", str(self.mtu))
                _ip("-n", ns, "addr", "add", f"{self.address[host]}/24", "dev", dev)
                _ip("-n", ns, "link", "set", dev, "up")
                # SPDP multicast goes out on the link only (there is no default route in a namespace).
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        except subprocess.CalledProcessError as exc:
            self.close()
            raise RuntimeError(f"could not build the two-host rig: {' '.join(exc.cmd)}: {exc.stderr.strip()}") from exc
        return self

    def close(self) -> None:
        """Stop every process on both hosts (SIGINT first: the hardware side ramps to zero), remove both."""
        if not self.is_open:
            return
        for host in "BA":
            _kill_netns_processes(self.netns[host])
        for host in "AB":
            _ip("netns", "del", self.netns[host], check=False)
        self.is_open = False

    def __enter__(self) -> TwoHostRig:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ use
    def exec_prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.netns[host]]

    def environment(self, base: dict | None = None) -> dict:
        """The environment of a process on this rig (:data:`RIG_ENV` set: see :func:`graph_environment`)."""
        env = dict(os.environ if base is None else base)
        env[RIG_ENV] = ",".join([self.netns["A"], self.netns["B"], self.address["A"], self.address["B"]])
        return env

    def set_link(self, up: bool) -> None:
        """Take the link down or up (host A's end: both ends see carrier loss, as with a pulled cable)."""
        _ip("-n", self.netns["A"], "link", "set", self.veth["A"], "up" if up else "down")

    def pids(self, host: str) -> list[int]:
        return [int(p) for p in _ip("netns", "pids", self.netns[host], check=False).stdout.split() if p.isdigit()]

    def exists(self) -> dict:
        """What of the rig exists now (for the cleanup test): namespaces and veth ends."""
        names = _netns_names()
        links = _ip("link", "show", check=False).stdout
        return {"netns": [n for n in self.netns.values() if n in names],
                "veth": [v for v in self.veth.values() if v in links]}


def _rig_from(env: dict) -> dict | None:
    value = env.get(RIG_ENV, "")
    if not value:
        return None
    a, b, addr_a, addr_b = value.split(",")
    return {"netns": {"A": a, "B": b}, "address": {"A": addr_a, "B": addr_b}}


def command_prefix(node_name: str, env: dict | None = None) -> list[str]:
    """``ip netns exec <host B>`` for a hardware-side node when running on a rig, else nothing."""
    rig = _rig_from(os.environ if env is None else env)
    if rig is None or node_name not in HARDWARE_NODES:
        return []
    return ["ip", "netns", "exec", rig["netns"]["B"]]


def with_profile(env: dict) -> dict:
    """``env`` with the shipped Fast DDS profile, unless it names a profile already (``""``: Fast DDS's defaults)."""
    out = dict(env)
    given = next((out[k] for k in PROFILE_ENVS if k in out), None)
    if given is None:
        for k in PROFILE_ENVS:
            out[k] = str(fastdds_profile())
    elif not given:
        for k in PROFILE_ENVS:
            out.pop(k, None)
    else:
        for k in PROFILE_ENVS:
            out[k] = given
    return out


def graph_environment(env: dict, domain_id: int | None = None) -> dict:
    """DDS settings of graph processes started by tests, benchmarks and experiments.

    Off a rig: loopback only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: these machines may send
    nothing else). On a rig: ``SUBNET`` (discovery on the link) and the other host's address in
    ``ROS_STATIC_PEERS`` (unicast discovery too, as between hosts whose switch drops multicast).
    Either way the shipped Fast DDS profile (:func:`with_profile`).
    """
    out = with_profile(env)
    rig = _rig_from(out)
    if rig is None:
        out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        out.pop("ROS_STATIC_PEERS", None)
    else:
        out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        out["ROS_STATIC_PEERS"] = ";".join(rig["address"].values())
    if domain_id is not None:
        out["ROS_DOMAIN_ID"] = str(int(domain_id))
    return out


def run_split(argv: list[str], env: dict | None = None) -> int:
    """Run ``argv`` (a command) on host A of a fresh rig, with the hardware side on host B; remove the rig after.

    Ctrl-C and SIGTERM reach the command (its own safe stop runs), then the rig goes; the command's
    exit status is returned.
    """
    rig = TwoHostRig()
    interrupted: list[int] = []
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    proc = None

    def forward(signum, _frame):
        interrupted.append(signum)
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signum)

    for sig in previous:
        signal.signal(sig, forward)
    try:
        rig.open()
        # Its own session: a Ctrl-C reaches it once, forwarded, as the terminal would send it.
        proc = subprocess.Popen(rig.exec_prefix("A") + argv, env=rig.environment(env), start_new_session=True,
                                preexec_fn=interrupt_when_parent_dies)
        code = proc.wait()   # SIGINT/SIGTERM meanwhile go to `forward`, not to this wait
        if interrupted and code < 0:
            code = 130
        return code
    except (RuntimeError, PermissionError) as exc:
        print(f"--hosts split: {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        rig.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
