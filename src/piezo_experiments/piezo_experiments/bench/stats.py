"""The pure parts of the benchmarks: statistics, the rate search, latencies from header stamps."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RateSearch", "count_lost", "cumulative_at", "format_table", "hop_latencies", "nice_rate", "percentiles",
           "relay_latencies", "summarise", "TOPICS"]

TOPICS = ("desired_position", "amplifier_input", "drive", "measured_position")

def percentiles(values, qs=(50, 99)) -> dict:
    """``{'p50': .., 'p99': .., 'n': ..}`` of ``values`` (NaN when empty); same units as the input."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    out = {f"p{q:g}": (float(np.percentile(arr, q)) if len(arr) else float("nan")) for q in qs}
    out["max"] = float(arr.max()) if len(arr) else float("nan")
    out["n"] = int(len(arr))
    return out


def nice_rate(rate: float, step: float = 1000.0) -> float:
    """Round a sample rate to a multiple of ``step`` (at least one step)."""
    return float(max(step, round(rate / step) * step))


def count_lost(first_samples, block: int) -> int:
    """Blocks missing between the lowest and highest ``first_sample`` seen (duplicates ignored)."""
    firsts = sorted(set(int(f) for f in first_samples))
    if len(firsts) < 2:
        return 0
    expected = (firsts[-1] - firsts[0]) // block + 1
    return int(expected - len(firsts))


def cumulative_at(events, t: float) -> int:
    """Largest cumulative count among ``(time, count)`` events at or before ``t`` (0 if none)."""
    best = 0
    for te, c in events:
        if te <= t and c > best:
            best = c
    return best


class RateSearch:
    """Highest passing rate: geometric steps from ``start`` until pass and fail bracket it, then bisection.

    ``next_rate()`` gives the rate to try (``None`` when done), ``report(rate, ok)`` the verdict.
    Done when ``hi / lo <= 1 + tolerance`` or after ``max_trials`` trials; ``best`` is the highest
    passing rate (``None`` if none passed, e.g. when even ``min_rate`` fails).
    """

    def __init__(self, start: float, factor: float = 2.0, tolerance: float = 0.1, max_trials: int = 7,
                 min_rate: float = 1000.0, max_rate: float = 1.0e7, step: float = 1000.0):
        if factor <= 1.0:
            raise ValueError("factor must be > 1")
        self.start, self.factor, self.tolerance = float(start), float(factor), float(tolerance)
        self.max_trials, self.min_rate, self.max_rate, self.step = int(max_trials), min_rate, max_rate, step
        self.lo: float | None = None  # highest pass
        self.hi: float | None = None  # lowest fail
        self.trials: list[tuple[float, bool]] = []

    @property
    def best(self) -> float | None:
        return self.lo

    @property
    def done(self) -> bool:
        return self.next_rate() is None

    def next_rate(self) -> float | None:
        if len(self.trials) >= self.max_trials:
            return None
        lo, hi = self.lo, self.hi
        if lo is None and hi is None:
            return nice_rate(min(max(self.start, self.min_rate), self.max_rate), self.step)
        if lo is None:  # only failures: step down
            if hi <= self.min_rate:
                return None
            return nice_rate(max(self.min_rate, hi / self.factor), self.step)
        if hi is None:  # only passes: step up
            if lo >= self.max_rate:
                return None
            return nice_rate(min(self.max_rate, lo * self.factor), self.step)
        if hi / lo <= 1.0 + self.tolerance:
            return None
        r = nice_rate(math.sqrt(lo * hi), self.step)
        if r <= lo or r >= hi:
            return None
        return r

    def report(self, rate: float, ok: bool) -> None:
        self.trials.append((float(rate), bool(ok)))
        if ok and (self.lo is None or rate > self.lo):
            self.lo = float(rate)
        if not ok and (self.hi is None or rate < self.hi):
            self.hi = float(rate)
        if self.lo is not None and self.hi is not None and self.hi <= self.lo:
            # An inconsistent (noisy) verdict: trust the newest one.
            if ok:
                self.hi = None
            else:
                self.lo = None


def hop_latencies(stamps: dict, block: int, preview: int, fs: float, window: set | None = None) -> dict:
    """Per-hop and end-to-end latencies [s] from header stamps.

    ``stamps[topic][first_sample] = (stamp_s, receive_s)`` for the four waveform topics.
    Returns lists keyed ``feedforward``, ``amplifier``, ``tube_sim`` (from max(arrival, due)),
    ``transport_measured`` (publish -> bench), ``e2e`` (excluding preview) and
    ``e2e_processing`` (also excluding the DAQ's FIFO residence), plus ``daq_fifo``.
    """
    dp, ai, dr, me = (stamps.get(t, {}) for t in TOPICS)
    keys = sorted(k for k in me if window is None or k in window)
    out = {k: [] for k in ("feedforward", "amplifier", "tube_sim", "transport_measured", "e2e", "e2e_processing",
                           "daq_fifo")}
    if not keys or not dp:
        return out
    first0 = min(dp)
    # DAQ clock origin: due(n) = t0 + (n - n_ref) / fs, t0 the earliest publish relative to the sample clock.
    n_ref = keys[0]
    t0 = min(me[n][0] - (n - n_ref) / fs for n in keys)
    for n in keys:
        trig_idx = n + block - 1 + preview
        trig = first0 + ((trig_idx - first0) // block) * block
        t_me = me[n][0]
        out["transport_measured"].append(me[n][1] - t_me)
        ff_lat = None
        if n in ai and trig in dp:
            ff_lat = ai[n][0] - dp[trig][0]
            out["feedforward"].append(ff_lat)
            out["e2e"].append(t_me - dp[trig][0])
        amp_lat = None
        if n in dr and n in ai:
            amp_lat = dr[n][0] - ai[n][0]
            out["amplifier"].append(amp_lat)
        if n in dr:
            due = t0 + (n - n_ref) / fs
            start = max(dr[n][0], due)
            daq = t_me - start
            out["tube_sim"].append(daq)
            out["daq_fifo"].append(start - dr[n][0])
            if ff_lat is not None and amp_lat is not None:
                out["e2e_processing"].append(ff_lat + amp_lat + daq)
    return out


def relay_latencies(stamps: dict, window: set | None = None) -> dict:
    """Per-hop latencies [s] of the relay chain, keyed like :func:`hop_latencies` (the relay in each place).

    A relay passes block n on as block n, so hop = stamp(out n) - stamp(in n): transport,
    executor wait and a republish, the floor under each hop of the graph.
    """
    dp, ai, dr, me = (stamps.get(t, {}) for t in TOPICS)
    keys = sorted(k for k in me if window is None or k in window)
    pairs = {"feedforward": (dp, ai), "amplifier": (ai, dr), "tube_sim": (dr, me)}
    out = {k: [b[n][0] - a[n][0] for n in keys if n in a and n in b] for k, (a, b) in pairs.items()}
    out["transport_measured"] = [me[n][1] - me[n][0] for n in keys]
    out["e2e"] = [me[n][0] - dp[n][0] for n in keys if n in dp]
    return out


def summarise(latencies: dict) -> dict:
    """Percentiles in ms of each list of :func:`hop_latencies`."""
    res = {}
    for k, v in latencies.items():
        p = percentiles([1e3 * x for x in v])
        res[k] = {"p50_ms": p["p50"], "p99_ms": p["p99"], "max_ms": p["max"], "n": p["n"]}
    return res


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def format_table(rows, header) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(c) for c in r) + " |")
    return "\n".join(lines)
