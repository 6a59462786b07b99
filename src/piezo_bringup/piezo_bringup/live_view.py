"""The live view as a stream (pure): the graph's blocks in, decimated series for a browser out.

:class:`LiveViewCore` is what the ``live_view`` node runs. It takes the blocks of
``desired_position``, ``drive`` and ``measured_position`` and the latched ``drive_limits``, aligns
them by ``first_sample`` (never by arrival time), and gives one message (a JSON-ready dict) per
block and series:

- ``desired``, ``measured`` [um] and ``error`` = measured - desired [um] (where both exist);
- ``drive`` [V, or C in the charge modes] and ``current`` [A]: i = C_L dV/dt for a voltage drive
  (C_L from ``drive_limits``), dQ/dt for a charge drive, the derivative a first difference times fs;
- ``hysteresis``: drive against measured position at the same samples (the loop of the paper's
  Fig. 4), taken at the samples the measured series keeps.

Every series is decimated by :class:`MinMaxDecimator`: bins of B = ceil(2 fs / max_points_per_s)
samples on the absolute sample grid (bin k holds samples k B .. k B + B - 1), each bin giving its
minimum and its maximum sample, in time order. So at most ``max_points_per_s`` points per second
of signal, no peak lost, and each point keeps its own sample index n and time n / fs exactly. A
bin split over two blocks is completed by the next one (streaming equals one long array); a gap
in the stream closes the open bin.

:class:`DropOldestQueue` is the bounded queue between the ROS callbacks and the thread that
encodes and sends: when it is full the oldest entry goes, and it is counted.

:func:`page_file_for` and :func:`content_type_for` are the page's HTTP server without the server:
which file of the built bundle a request path names (only those files, never a path outside the
bundle's folder, no listing), and the Content-Type it is sent with.
"""

from __future__ import annotations

import collections
import ipaddress
import math
import threading
import urllib.parse

import numpy as np

__all__ = ["DropOldestQueue", "LiveViewCore", "MinMaxDecimator", "SampleHistory", "bin_samples_for",
           "content_type_for", "decimate_min_max", "is_loopback", "merge_contiguous", "page_file_for",
           "parse_waveform_cdr", "series_message"]

#: The series the view carries, with the unit of their values (drive's unit follows the drive).
SERIES = ("desired", "measured", "error", "drive", "current")


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server on this machine (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:     # a host name: whatever it resolves to, say so
        return False


#: The file the page asks for to learn where the WebSocket server is (made by the node, not a file).
PAGE_CONFIG = "config.json"
#: The page itself, served for ``/``.
PAGE_INDEX = "index.html"
_CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                  ".css": "text/css; charset=utf-8", ".json": "application/json", ".png": "image/png",
                  ".svg": "image/svg+xml", ".ico": "image/x-icon", ".map": "application/json"}


def page_file_for(request_path: str, file_names) -> str | None:
    """The name of the bundle's file that an HTTP request path names, or None (then 404).

    Only a name in ``file_names`` (the bundle's folder, flat) is ever returned: ``/`` is
    ``index.html``, a query or fragment is ignored, and anything with a folder in it (``../``,
    ``%2e%2e/``, ``a/b``, a backslash), a hidden name or a NUL gives None, so no request reaches
    a file outside the bundle and there is no listing.
    """
    path = urllib.parse.urlsplit(request_path).path
    name = urllib.parse.unquote(path)
    if name in ("", "/"):
        name = PAGE_INDEX
    elif name.startswith("/"):
        name = name[1:]
    else:
        return None          # not a path (``*``)
    if not name or "/" in name or "\\" in name or "\0" in name or name.startswith("."):
        return None
    return name if name in set(file_names) else None


def content_type_for(file_name: str) -> str:
    """Content-Type of a bundle file, by its extension (bytes for anything unknown)."""
    dot = file_name.rfind(".")
    return _CONTENT_TYPES.get(file_name[dot:].lower() if dot >= 0 else "", "application/octet-stream")


def bin_samples_for(sample_rate_hz: float, max_points_per_s: float) -> int:
    """Samples per bin so that two points per bin stay within ``max_points_per_s``: ceil(2 fs / max)."""
    if not (sample_rate_hz > 0 and max_points_per_s > 0):
        raise ValueError(f"sample rate and points per second must be positive, got {sample_rate_hz}, "
                         f"{max_points_per_s}")
    return max(1, math.ceil(2.0 * float(sample_rate_hz) / float(max_points_per_s)))


def decimate_min_max(first_sample: int, values: np.ndarray, bin_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of each bin of the absolute grid that ``values`` (from ``first_sample``) covers.

    Partial bins at either end count as bins of their own (the streaming decimator never passes
    one in the middle of a stream). NaN samples are skipped; a bin of NaN only gives nothing.

    Returns
    -------
    indices : ndarray of int64
        Sample index of each point, increasing (a bin's minimum and maximum in time order; one
        point where they are the same sample).
    points : ndarray of float64
        The samples at those indices.

    """
    values = np.asarray(values, dtype=np.float64)
    n = len(values)
    if n == 0:
        return np.empty(0, np.int64), np.empty(0, np.float64)
    b = int(bin_samples)
    first = int(first_sample)
    # Pad the head and the tail to whole bins of the grid with NaN (skipped below).
    head = first % b
    total = -(-(head + n) // b) * b
    grid = np.full(total, np.nan)
    grid[head:head + n] = values
    bins = grid.reshape(-1, b)
    finite = np.isfinite(bins)
    some = finite.any(axis=1)
    lo = np.argmin(np.where(finite, bins, np.inf), axis=1)
    hi = np.argmax(np.where(finite, bins, -np.inf), axis=1)
    rows = np.flatnonzero(some)
    lo, hi = lo[rows], hi[rows]
    a, c = np.minimum(lo, hi), np.maximum(lo, hi)
    offsets = np.stack([a, c], axis=1)
    keep = np.ones_like(offsets, dtype=bool)
    keep[:, 1] = c != a
    pos = (rows[:, None] * b + offsets)[keep]            # positions in the padded grid
    return (first - head + pos).astype(np.int64), grid[pos]


class MinMaxDecimator:
    """Streaming min/max decimation of one series on the absolute sample grid (module notes).

    Parameters
    ----------
    sample_rate_hz : float
        fs of the stream (a block of another rate restarts the decimator at that rate).
    max_points_per_s : float
        At most this many points per second of signal (2 per bin).

    """

    def __init__(self, sample_rate_hz: float, max_points_per_s: float = 2000.0):
        self.max_points_per_s = float(max_points_per_s)
        self._set_rate(sample_rate_hz)

    def _set_rate(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = float(sample_rate_hz)
        self.bin_samples = bin_samples_for(self.sample_rate_hz, self.max_points_per_s)
        self.next_sample: int | None = None
        self._open_first = 0
        self._open = np.empty(0)          # the samples of the bin not yet complete

    def add(self, first_sample: int, samples, sample_rate_hz: float | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """One block -> the points of the bins it completes (and of an open bin a gap closed)."""
        out_i, out_v = [], []
        if sample_rate_hz is not None and float(sample_rate_hz) != self.sample_rate_hz:
            i, v = self.flush()
            out_i, out_v = [i], [v]
            self._set_rate(sample_rate_hz)
        samples = np.asarray(samples, dtype=np.float64)
        first = int(first_sample)
        if self.next_sample is not None and first != self.next_sample:
            i, v = self.flush()
            out_i.append(i)
            out_v.append(v)
        if len(self._open):
            data = np.concatenate([self._open, samples])
            start = self._open_first
        else:
            data, start = samples, first
        end = start + len(data)
        whole_end = end - end % self.bin_samples      # bins up to here are complete
        n_done = max(0, whole_end - start)
        if n_done:
            i, v = decimate_min_max(start, data[:n_done], self.bin_samples)
            out_i.append(i)
            out_v.append(v)
        self._open_first = start + n_done
        self._open = data[n_done:].copy()
        self.next_sample = end
        if not out_i:
            return np.empty(0, np.int64), np.empty(0, np.float64)
        return np.concatenate(out_i), np.concatenate(out_v)

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """The points of the open bin (the stream ended or jumped)."""
        i, v = decimate_min_max(self._open_first, self._open, self.bin_samples)
        self._open = np.empty(0)
        self.next_sample = None
        return i, v


class SampleHistory:
    """The last ``capacity_samples`` of a stream, looked up by sample index (NaN where absent)."""

    def __init__(self, capacity_samples: int = 1 << 18):
        self.capacity = int(capacity_samples)
        self.blocks: collections.deque = collections.deque()
        self.samples = 0

    def add(self, first_sample: int, samples) -> None:
        samples = np.asarray(samples, dtype=np.float64)
        self.blocks.append((int(first_sample), samples))
        self.samples += len(samples)
        while self.samples - len(self.blocks[0][1]) >= self.capacity:
            self.samples -= len(self.blocks.popleft()[1])

    @property
    def end(self) -> int | None:
        """The sample after the newest block (None before any)."""
        if not self.blocks:
            return None
        f, s = self.blocks[-1]
        return f + len(s)

    def take(self, first_sample: int, n: int) -> np.ndarray:
        """Samples first_sample .. first_sample + n - 1 (NaN where this history has none)."""
        out = np.full(int(n), np.nan)
        lo, hi = int(first_sample), int(first_sample) + int(n)
        # Newest first: the samples asked for are recent; stop at the first block wholly before them
        # (older ones are older still, unless the stream restarted: then they are stale anyway).
        for f, s in reversed(self.blocks):
            if f + len(s) <= lo:
                break
            a, b = max(lo, f), min(hi, f + len(s))
            if a < b:
                out[a - lo:b - lo] = s[a - f:b - f]
        return out

    def at(self, indices: np.ndarray) -> np.ndarray:
        """Samples at the given (sorted) indices, NaN where absent."""
        indices = np.asarray(indices, dtype=np.int64)
        if not len(indices):
            return np.empty(0)
        span = self.take(int(indices[0]), int(indices[-1] - indices[0]) + 1)
        return span[indices - indices[0]]


def series_message(series: str, quantity: str, unit: str, sample_rate_hz: float, bin_samples: int,
                   indices: np.ndarray, values: np.ndarray, first_sample: int, block_samples: int) -> dict:
    """The JSON message of one block of a decimated series (schema: ``SERIES_SCHEMA`` of the node).

    ``first_sample`` and ``block_samples`` are the block's: a client sees where its stream jumped.
    """
    return {"series": series, "quantity": quantity, "unit": unit, "sample_rate_hz": float(sample_rate_hz),
            "bin_samples": int(bin_samples), "first_sample": int(first_sample), "block_samples": int(block_samples),
            "sample_index": np.asarray(indices, dtype=np.int64).tolist(),
            # t = n / fs: the point's own sample time on the graph's clock [s]
            "t_s": (np.asarray(indices, dtype=np.int64) / float(sample_rate_hz)).tolist(),
            "value": _json_numbers(values)}


def _json_numbers(values) -> list:
    """Floats for JSON, None (null) where a value is not finite (JSON has no NaN)."""
    values = np.asarray(values, dtype=np.float64)
    out = values.tolist()
    if not np.isfinite(values).all():
        out = [v if math.isfinite(v) else None for v in out]
    return out


class LiveViewCore:
    """Blocks of the graph in, decimated messages out (see the module notes).

    Parameters
    ----------
    max_points_per_s : float
        Per series, at most this many points per second of signal.
    history_samples : int
        How far back desired and drive are kept to meet measured (which comes last).

    """

    def __init__(self, max_points_per_s: float = 2000.0, history_samples: int = 1 << 18):
        self.max_points_per_s = float(max_points_per_s)
        self.decimators: dict[str, MinMaxDecimator] = {}
        self.desired = SampleHistory(history_samples)
        self.drive = SampleHistory(history_samples)
        self.drive_quantity, self.drive_unit = "voltage", "V"
        self.load_capacitance_f: float | None = None
        self._last_drive: tuple[int, float] | None = None    # (index, value) of the previous drive sample
        self.blocks = {s: 0 for s in ("desired", "drive", "measured")}
        #: Samples each stream skipped (a block that starts beyond the previous one's end): what the
        #: view lost on the way (the middleware's history, or its own queue dropping the oldest).
        self.gap_samples = {s: 0 for s in self.blocks}
        self._next = {s: None for s in self.blocks}

    def _decimate(self, series: str, first: int, samples, fs: float):
        dec = self.decimators.get(series)
        if dec is None:
            dec = self.decimators[series] = MinMaxDecimator(fs, self.max_points_per_s)
        i, v = dec.add(first, samples, fs)
        return dec, i, v

    def set_drive_limits(self, drive_quantity: str, drive_unit: str, load_capacitance_f: float) -> None:
        """The latched ``drive_limits``: C_L for the current of a voltage drive."""
        self.drive_quantity, self.drive_unit = drive_quantity or "voltage", drive_unit or "V"
        self.load_capacitance_f = float(load_capacitance_f) if load_capacitance_f > 0 else None

    def add(self, stream: str, first_sample: int, samples, sample_rate_hz: float, quantity: str = "",
            unit: str = "") -> list[tuple[str, dict]]:
        """One block of ``desired``, ``drive`` or ``measured`` -> ``[(series, message), ...]``."""
        samples = np.asarray(samples, dtype=np.float64)
        first, fs = int(first_sample), float(sample_rate_hz)
        if stream not in self.blocks:
            raise ValueError(f"unknown stream {stream!r}")
        self.blocks[stream] += 1
        if self._next[stream] is not None and first > self._next[stream]:
            self.gap_samples[stream] += first - self._next[stream]
        self._next[stream] = first + len(samples)
        out = []

        def message(series, quantity_, unit_, dec, i, v):
            return series, series_message(series, quantity_, unit_, fs, dec.bin_samples, i, v, first, len(samples))

        if stream == "desired":
            self.desired.add(first, samples)
            dec, i, v = self._decimate("desired", first, samples, fs)
            out.append(message("desired", "position", "um", dec, i, v))
        elif stream == "drive":
            self.drive.add(first, samples)
            q, u = quantity or self.drive_quantity, unit or self.drive_unit
            dec, i, v = self._decimate("drive", first, samples, fs)
            out.append(message("drive", q, u, dec, i, v))
            current = self._current(first, samples, fs, q)
            if current is not None:
                dec, i, v = self._decimate("current", first, current, fs)
                out.append(message("current", "current", "A", dec, i, v))
        elif stream == "measured":
            dec, i, v = self._decimate("measured", first, samples, fs)
            out.append(message("measured", "position", "um", dec, i, v))
            error = samples - self.desired.take(first, len(samples))
            if np.isfinite(error).any():
                edec, ei, ev = self._decimate("error", first, error, fs)
                out.append(message("error", "position", "um", edec, ei, ev))
            drive_at = self.drive.at(i)
            both = np.isfinite(drive_at) & np.isfinite(v)
            if both.any():
                out.append(("hysteresis", {
                    "sample_index": i[both].tolist(), "t_s": (i[both] / fs).tolist(),
                    "drive": drive_at[both].tolist(), "drive_unit": self.drive_unit,
                    "measured_um": v[both].tolist()}))
        else:
            raise ValueError(f"unknown stream {stream!r}")
        return out

    def _current(self, first: int, samples: np.ndarray, fs: float, quantity: str) -> np.ndarray | None:
        """i[n] = C_L (V[n] - V[n-1]) fs (voltage) or (Q[n] - Q[n-1]) fs (charge); NaN at a stream's start."""
        if quantity == "charge":
            scale = fs
        elif self.load_capacitance_f is not None:
            scale = self.load_capacitance_f * fs
        else:
            self._last_drive = (first + len(samples) - 1, float(samples[-1])) if len(samples) else None
            return None
        prev = self._last_drive[1] if self._last_drive and self._last_drive[0] == first - 1 else np.nan
        diff = np.diff(samples, prepend=prev)
        if len(samples):
            self._last_drive = (first + len(samples) - 1, float(samples[-1]))
        return diff * scale


def _aligned(pos: int, size: int) -> int:
    return -(-pos // size) * size


def parse_waveform_cdr(raw: bytes) -> tuple[int, float, str, str, np.ndarray]:
    """``(first_sample, sample_rate, quantity, unit, samples)`` of a serialized ``piezo_msgs/Waveform``.

    The message as the middleware hands it over (CDR, a 4-byte encapsulation header, then each field
    aligned to its size from there): taking the raw bytes and reading the five fields here costs the
    view a quarter less CPU per message than rclpy's conversion to a message object. ``samples`` is
    a read-only view of ``raw``. Raises ValueError for bytes that are not such a message.
    """
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise ValueError("not a CDR message (encapsulation header)")
    order = "<" if raw[1] == 1 else ">"
    data, base = memoryview(raw), 4

    def u32(pos: int) -> tuple[int, int]:
        pos = _aligned(pos, 4)
        return int(np.frombuffer(data, f"{order}u4", 1, base + pos)[0]), pos + 4

    def text(pos: int) -> tuple[str, int]:
        n, pos = u32(pos)
        return bytes(data[base + pos:base + pos + max(0, n - 1)]).decode("utf-8"), pos + n

    try:
        _, pos = text(8)                                      # header: stamp (8 bytes), frame_id
        pos = _aligned(pos, 8)
        first = int(np.frombuffer(data, f"{order}u8", 1, base + pos)[0])
        rate = float(np.frombuffer(data, f"{order}f8", 1, base + pos + 8)[0])
        quantity, pos = text(pos + 16)
        unit, pos = text(pos)
        count, pos = u32(pos)
        pos = _aligned(pos, 8)
        samples = np.frombuffer(data, f"{order}f8", count, base + pos)
    except (ValueError, IndexError, UnicodeDecodeError) as exc:
        raise ValueError(f"not a Waveform message: {exc}") from None
    return first, rate, quantity, unit, samples


def merge_contiguous(items: list) -> list:
    """Blocks of one stream that follow on from each other, joined: fewer, longer blocks, in the same order.

    ``items`` are the sender's: ``("block", stream, first, samples, fs, quantity, unit)``,
    ``("height", first, samples, fs)`` and anything else (passed through where it stands). A block
    joins the open run of its stream (same rate and unit) if it starts where that run ends; the run
    keeps the place of its first block, so a stream's samples are sent no later than before and the
    streams' order (desired before measured) holds. The decimation's result is the same (streaming
    equals one long array); the view then sends one message per run instead of one per block.
    """
    out: list = []
    runs: dict = {}          # key -> index in out of the run still open
    for item in items:
        kind = item[0]
        if kind == "block":
            key, first, samples = ("block", item[1], item[4], item[5], item[6]), item[2], item[3]
        elif kind == "height":
            key, first, samples = ("height", item[3]), item[1], item[2]
        else:
            out.append(item)
            continue
        k = runs.get(key)
        if k is not None:
            run = out[k]
            run_first, run_parts = (run[2], run[3]) if kind == "block" else (run[1], run[2])
            if run_first + sum(len(p) for p in run_parts) == first:
                run_parts.append(samples)
                continue
        parts = [samples]
        out.append((*item[:2], first, parts, *item[4:]) if kind == "block" else ("height", first, parts, item[3]))
        runs[key] = len(out) - 1
    # Join each run's parts into one array.
    joined = []
    for item in out:
        if item[0] == "block" and isinstance(item[3], list):
            joined.append((*item[:3], np.concatenate(item[3]) if len(item[3]) > 1 else item[3][0], *item[4:]))
        elif item[0] == "height" and isinstance(item[2], list):
            joined.append(("height", item[1], np.concatenate(item[2]) if len(item[2]) > 1 else item[2][0], item[3]))
        else:
            joined.append(item)
    return joined


class DropOldestQueue:
    """A bounded FIFO shared by threads: ``put`` never blocks; when full, the oldest entry is dropped and counted.

    Beside it, one slot per key for a state whose latest value is all that matters (drive limits,
    the diagnostics summary, the tracking report): :meth:`put_latest` replaces the slot's value, and
    :meth:`get` serves the slots first. A flood of blocks then cannot push them out; a slot replaced
    before it was sent is no loss (its newer value is the one to show).
    """

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self._items: collections.deque = collections.deque()
        self._latest: dict = {}
        self._cond = threading.Condition()
        self.dropped = 0
        self.put_count = 0

    def put_latest(self, key, item) -> None:
        """Keep ``item`` as the slot ``key``'s value (replacing one not yet taken)."""
        with self._cond:
            self._latest.pop(key, None)      # re-inserted last: slots are served oldest change first
            self._latest[key] = item
            self._cond.notify()

    def put(self, item) -> int:
        """Append ``item``; return how many entries were dropped to make room (0 or 1)."""
        with self._cond:
            dropped = 0
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.dropped += 1
                dropped = 1
            self._items.append(item)
            self.put_count += 1
            self._cond.notify()
            return dropped

    def get(self, timeout_s: float | None = None):
        """A slot's value if one is set (oldest change first), else the oldest entry; None after ``timeout_s``."""
        with self._cond:
            if not self._items and not self._latest:
                self._cond.wait(timeout_s)
            if self._latest:
                return self._latest.pop(next(iter(self._latest)))
            return self._items.popleft() if self._items else None

    def get_all(self, timeout_s: float | None = None) -> list:
        """Every slot's value (oldest change first), then every entry, all taken at once; [] after ``timeout_s``."""
        with self._cond:
            if not self._items and not self._latest:
                self._cond.wait(timeout_s)
            out = list(self._latest.values()) + list(self._items)
            self._latest.clear()
            self._items.clear()
            return out

    def pending(self) -> int:
        """Entries queued in the FIFO and slots set."""
        with self._cond:
            return len(self._items) + len(self._latest)

    def __len__(self) -> int:
        """Entries queued in the FIFO (the slots not counted)."""
        with self._cond:
            return len(self._items)
