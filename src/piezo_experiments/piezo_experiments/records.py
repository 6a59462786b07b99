"""What makes a recorded result reusable, and progress lines for long sweeps."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

from piezo_bringup.graph import default_params_file
from tqdm import tqdm

__all__ = ["Progress", "code_version", "config_fingerprint", "load_json", "save_json"]


def config_fingerprint(params_files: list, periods: int | None, settle_s: float) -> dict:
    """What a reusable run must match: parameter files' content and the measurement window."""
    h = hashlib.sha256()
    names = []
    for p in [default_params_file()] + [Path(p) for p in params_files]:
        names.append(str(p))
        h.update(Path(p).read_bytes())
    return {"params_files": names, "params_sha256": h.hexdigest()[:16], "periods": int(periods) if periods else "auto",
            "settle_s": float(settle_s)}


def code_version() -> dict:
    """Informational: the git commit and whether the work tree had local changes (not part of --resume's check)."""
    root = Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return {"git": rev or None, "modified_files": len(dirty.splitlines()) if dirty else 0}
    except (OSError, subprocess.SubprocessError):
        return {"git": None}


def load_json(path: Path) -> dict:
    path = Path(path)
    if path.exists():
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            print(f"warning: {path} is not valid JSON; ignoring it", file=sys.stderr)
    return {}


def save_json(path: Path, data: dict) -> None:
    """Write atomically (a crash leaves the old file, never half of a new one)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)


class Progress:
    """tqdm bar on a terminal, plain flushed lines otherwise (CI logs)."""

    def __init__(self, total: int, desc: str, enabled_tty: bool | None = None):
        self.total, self.n = total, 0
        tty = sys.stdout.isatty() if enabled_tty is None else enabled_tty
        self.bar = tqdm(total=total, desc=desc, unit="run", dynamic_ncols=True) if tty else None

    def set(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)

    def blocks(self, key: str):
        """run_experiment's progress callback (blocks measured) for the bar; None without a bar."""
        if self.bar is None:
            return None
        last = {"n": -1}

        def cb(n, total):
            if n != last["n"]:
                last["n"] = n
                self.bar.set_postfix_str(f"{key}: {n}/{total} blocks", refresh=True)
        return cb

    def done(self, line: str) -> None:
        self.n += 1
        if self.bar is not None:
            self.bar.write(line)
            self.bar.update(1)
        else:
            print(f"[{self.n}/{self.total}] {line}", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
