"""Wave-table files: one period of the learned input [V] as a 1-D float64 ``.npy``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["load_wave_table", "save_wave_table"]


def save_wave_table(path, u) -> Path:
    """Save one period of the learned input [V] as a 1-D float64 ``.npy`` (sample 0 = index 0 mod P)."""
    path = Path(path).expanduser()
    if path.suffix != ".npy":
        raise ValueError(f"wave table files are .npy, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npy")
    np.save(tmp, np.asarray(u, dtype=np.float64).ravel())
    tmp.replace(path)
    return path


def load_wave_table(path, period_samples: int | None = None) -> np.ndarray:
    """Load a wave table saved by :func:`save_wave_table`; check its length against the period."""
    u = np.load(Path(path).expanduser(), allow_pickle=False)
    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or not np.all(np.isfinite(u)):
        raise ValueError(f"wave table {path}: expected a finite 1-D array, got shape {u.shape}")
    if period_samples is not None and len(u) != int(period_samples):
        raise ValueError(f"wave table {path} holds {len(u)} samples, the trajectory's period is {period_samples}")
    return u
