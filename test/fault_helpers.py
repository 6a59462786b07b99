"""Helpers for the fault tests: process-tree scanning over /proc, diagnostics and stream checks."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
from piezo_waveform.ros_glue import samples_of

__all__ = ["alive", "children", "descendants", "drive_of", "firsts_of", "gap_details", "statuses"]

# 0.1 A into 15 nF at 63 kS/s: the amplifier's per-sample slew limit (params.yaml defaults).
SLEW_V_PER_SAMPLE = 0.1 / 15e-9 / 63000.0


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, ppid) of a process from /proc/<pid>/stat, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def children(pid: int) -> list[int]:
    """Direct children of ``pid`` (psutil-free /proc scan)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[1] == pid:
                out.append(int(entry))
    return out


def descendants(pid: int) -> list[int]:
    todo, seen = [pid], []
    while todo:
        for c in children(todo.pop()):
            seen.append(c)
            todo.append(c)
    return seen


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except (FileNotFoundError, ProcessLookupError):
        return ""


def statuses(diag_arrays: list, name_part: str) -> list:
    """Every DiagnosticStatus in the collected arrays whose name contains ``name_part``."""
    return [s for arr in diag_arrays for s in arr.status if name_part in s.name]


_GAP_RE = re.compile(r"samples (\d+)\.\.(\d+) never arrived \((\d+) samples\)")


def gap_details(status_list: list) -> list[tuple[int, int]]:
    """(first missing sample, number missing) of every gap reported (message or ``last_gap`` value)."""
    out = []
    for s in status_list:
        texts = [s.message[len("gap:"):]] if s.message.startswith("gap:") else []
        texts += [kv.value for kv in s.values if kv.key == "last_gap"]
        for text in texts:
            m = _GAP_RE.search(text)
            if m:
                out.append((int(m.group(1)), int(m.group(3))))
    return sorted(set(out))


def firsts_of(blocks: list) -> list[int]:
    return [int(b.first_sample) for b in blocks]


def drive_of(blocks: list) -> np.ndarray:
    """All samples of a block list in first_sample order (blocks must not overlap)."""
    ordered = sorted(blocks, key=lambda b: b.first_sample)
    return np.concatenate([samples_of(b) for b in ordered]) if ordered else np.zeros(0)
