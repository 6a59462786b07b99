"""Start the emulator for tests, benchmarks and experiments: in this process, or as ``daq_emulator`` in its own.

:class:`EmulatorProcess` runs the installed ``daq_emulator`` executable (found as ``ros2 run`` finds
it: the ament index, then ``<prefix>/lib/piezo_daq/daq_emulator``; ``python -m
piezo_daq.emulator.cli`` when the package is not installed as a ROS package) in its own process
group, waits for its ``PORT <n>`` line and talks to its control service for fault injection.
:func:`start_emulator` builds and starts one in this process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from piezo_daq.emulator.cli import build_emulator
from piezo_daq.emulator.control_service import control
from piezo_daq.emulator.server import DaqmxEmulator

__all__ = ["EmulatorProcess", "emulator_command", "start_emulator"]


def emulator_command(environ: dict | None = None) -> list[str]:
    """The command that starts ``daq_emulator``, resolved as ``ros2 run piezo_daq daq_emulator`` would."""
    env = os.environ if environ is None else environ
    for prefix in (p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p):
        marker = Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / "piezo_daq"
        exe = Path(prefix) / "lib" / "piezo_daq" / "daq_emulator"
        if marker.is_file() and exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    return [sys.executable, "-m", "piezo_daq.emulator.cli"]


def start_emulator(*args, **kwargs) -> DaqmxEmulator:
    """Build (:func:`piezo_daq.emulator.cli.build_emulator`'s arguments) and start an emulator in this process."""
    emu = build_emulator(*args, **kwargs)
    emu.start()
    return emu


class EmulatorProcess:
    """``daq_emulator`` in its own process group, on 127.0.0.1 (a free port unless ``--port`` is given).

    Parameters
    ----------
    *cli_args : str
        Arguments of ``daq_emulator`` (``--params-file``, ``--clock``, ``--drive-mode`` ...).
    env : dict, optional
        Its environment (default: this one).
    startup_timeout_s : float
        How long to wait for ``PORT <n>``.
    log_path : path, optional
        Where its stderr goes (default: discarded).
    command_prefix : sequence of str
        Put before the command (``ip netns exec <host>``: the emulator on another host of a rig; it
        then listens on that host's loopback, and :meth:`control` works from that host only).

    """

    def __init__(self, *cli_args: str, env: dict | None = None, startup_timeout_s: float = 60.0, log_path=None,
                 command_prefix=()):
        args = list(cli_args)
        if "--port" not in args:
            args += ["--port", "0"]
        self.env = dict(os.environ if env is None else env)
        self._log = open(log_path, "ab") if log_path else subprocess.DEVNULL  # noqa: SIM115 - closed in stop()
        cmd = list(command_prefix) + emulator_command(self.env) + args
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log,
                                     stdin=subprocess.DEVNULL, env=self.env, start_new_session=True)
        line = self._first_line(startup_timeout_s)
        if not line.startswith("PORT "):
            self.kill()
            raise RuntimeError(f"daq_emulator did not start (exit code {self.proc.returncode}): {line!r}")
        self.port = int(line.split()[1])
        self.address = f"127.0.0.1:{self.port}"

    def _first_line(self, timeout_s: float) -> str:
        box: list = []
        reader = threading.Thread(target=lambda: box.append(self.proc.stdout.readline().decode(errors="replace")),
                                  daemon=True)
        reader.start()
        reader.join(timeout_s)
        return box[0].strip() if box else ""

    # ------------------------------------------------------------------ control
    def control(self, command: str, **args):
        """A fault-injection command (:attr:`DaqmxEmulator.COMMANDS`): ``force_underflow``, ``stall`` ..."""
        return control(self.address, command, **args)

    def state(self) -> dict:
        return self.control("state")

    def freeze(self) -> None:
        """SIGSTOP: the connection stays up but nothing answers (a hung host)."""
        os.killpg(self.proc.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.killpg(self.proc.pid, signal.SIGCONT)

    def cpu_seconds(self) -> float:
        """User + system CPU time the emulator process has used."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    # ------------------------------------------------------------------ stop
    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL (a lost server: no goodbye)."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> int:
        """SIGINT to the group (SIGCONT first, in case it was frozen), SIGKILL after ``timeout_s``."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGCONT)
                os.killpg(self.proc.pid, signal.SIGINT)
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
            except ProcessLookupError:
                pass
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        if self._log is not subprocess.DEVNULL:
            self._log.close()
        return self.proc.returncode

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

