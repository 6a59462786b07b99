"""Metrics of raster images of a grating (pure): where its edges are, and how far from where they belong.

**Edges.** A feature's edge is where a profile of the image crosses half the grating's depth (the
mean of its two levels, ``piezo_model.sample.Grating.levels_um``): the z noise is zero-mean and the
z loop has unit DC gain, so an image's levels are the grating's. Along a profile (a row for x, a
column for y) the crossing between two pixel centres c_k, c_k+1 with values v_k, v_k+1 is placed by
linear interpolation, ``c_k + (c_k+1 - c_k) (t - v_k) / (v_k+1 - v_k)``, t the threshold: a
sub-pixel position, good to about 0.1 pixel for a sharp edge (the pixel holding the edge averages
the two levels by the share of its samples on each side; linear interpolation reads that share
exactly only for an edge at the pixel's centre or boundary). NaN pixels break a profile (no
crossing is interpolated across them).

Only profiles that run through a whole row of features are used, judged by the share of their
pixels on the features' side of half depth (in the pits, or on the pillars): at least 0.8 of the
largest share among the image's profiles (relative, so that an image whose scale is off keeps
its rows). A profile along a band's border, which the tip enters and leaves as the slow axis
rings or creeps, has features missing or cut and would add crossings that are no edges: it is
mostly left out, and the median over the profiles discards the rest.

Each crossing is matched to an edge of the same polarity (rising or falling) of the *true sample
rendered on the same grid* (:func:`~piezo_experiments.raster.images.truth_image`), the nearest
within half a pitch; an edge found in fewer than half the profiles is dropped. Its position is the
median over the profiles (robust to a profile with a stray crossing). The reference positions are
the truth image's own crossings, found the same way, so a perfect scan has zero error; an edge that
moved sits elsewhere in its pixel, so differences are good to about 0.1 pixel. An image distorted
by more than half a pitch (or folded: the tip moving backwards within a line, as when the 213 Hz
mode rings) loses edges (``edges_*`` says how many were found): its linearity error is then a
lower bound. A folded image also has more crossings per profile than the truth (``folded_*``):
a crossing matched within half a pitch may then belong to another pass over the edge, and the
linearity error is no more than an indication.

**Per image and axis** (x fast, y slow): fit the image's edge positions m_k against the truth's
e_k with a straight line, m = a + b e (least squares):

- pitch error [%] = 100 (b - 1): the image's scale against the truth's;
- linearity error [% of the scan size] = 100 max_k |m_k - (a + b e_k)| / scan size;
- rms height error [nm]: rms of image - truth over the pixels where both have data.

**Per pair** (trace, retrace): trace-retrace offset [nm] = mean over the x edges of m_trace - m_retrace.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["EdgeSet", "axis_edges", "crossings", "image_metrics", "line_fit", "pair_metrics",
           "rms_height_error_nm", "trace_retrace_offset_nm"]

FULL_ROW_SHARE = 0.8      # a profile through a whole row of features: its feature share this much of the largest
MIN_FOUND_FRACTION = 0.5  # of the profiles: an edge found less often is dropped


@dataclasses.dataclass(frozen=True)
class EdgeSet:
    """Edges of one image along one axis.

    Positions [um] (NaN where not found), polarity, profiles used, and the median number of
    crossings per profile (more than the truth's: the image is folded).
    """

    positions_um: np.ndarray
    polarity: np.ndarray
    profiles: int
    crossings: int = 0

    @property
    def found(self) -> int:
        return int(np.count_nonzero(np.isfinite(self.positions_um)))


def crossings(values, coords, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel crossings of ``threshold`` along one profile: (positions, polarity +1 rising / -1 falling)."""
    v = np.asarray(values, dtype=float) - float(threshold)
    c = np.asarray(coords, dtype=float)
    above = v >= 0
    pair_ok = np.isfinite(v[:-1]) & np.isfinite(v[1:])
    k = np.flatnonzero(pair_ok & (above[:-1] != above[1:]))
    t = v[k] / (v[k] - v[k + 1])
    return c[k] + (c[k + 1] - c[k]) * t, np.where(above[k + 1], 1.0, -1.0)


def _profiles(image, axis: str) -> tuple[np.ndarray, np.ndarray]:
    if axis == "x":
        return image.height_um, image.x_centres_um
    if axis == "y":
        return image.height_um.T, image.y_centres_um
    raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")


def _feature_fraction(profiles: np.ndarray, threshold: float, pits: bool) -> np.ndarray:
    """Share of each profile's finite pixels on the features' side of the threshold (0 if none is finite)."""
    finite = np.isfinite(profiles)
    with np.errstate(invalid="ignore"):
        side = (profiles < threshold) if pits else (profiles > threshold)
    return np.count_nonzero(side & finite, axis=1) / np.maximum(np.count_nonzero(finite, axis=1), 1)


def _match(found_pos, found_pol, ref_pos, ref_pol, tolerance: float) -> np.ndarray:
    """For each reference edge, the nearest found crossing of its polarity within ``tolerance`` (NaN if none)."""
    out = np.full(len(ref_pos), np.nan)
    for i, (p, s) in enumerate(zip(ref_pos, ref_pol)):
        cand = found_pos[(found_pol == s) & (np.abs(found_pos - p) <= tolerance)]
        if len(cand):
            out[i] = cand[np.argmin(np.abs(cand - p))]
    return out


def axis_edges(image, grating, axis: str, reference: EdgeSet | None = None) -> EdgeSet:
    """The grating's edges along ``axis`` in ``image`` (see the module notes).

    Without ``reference`` the crossings are matched to the grating's nominal edges (use this for
    the truth image); with it, to the reference's positions (the truth image's edges).
    """
    profiles, coords = _profiles(image, axis)
    a = 0 if axis == "x" else 1
    lo_level, hi_level = grating.levels_um
    threshold = 0.5 * (lo_level + hi_level)
    if reference is None:
        ref_pos, ref_pol = grating.edges_um(axis, float(coords[0]), float(coords[-1]))
    else:
        ref_pos, ref_pol = reference.positions_um, reference.polarity
    tolerance = grating.pitch_um[a] / 2
    fraction = _feature_fraction(profiles, threshold, grating.kind == "pits")
    full = float(np.max(fraction)) if len(fraction) else 0.0
    used = np.flatnonzero((fraction > 0) & (fraction >= FULL_ROW_SHARE * full))
    found = np.full((len(used), len(ref_pos)), np.nan)
    counts = np.zeros(len(used), dtype=np.int64)
    for row, j in enumerate(used):
        pos, pol = crossings(profiles[j], coords, threshold)
        found[row] = _match(pos, pol, ref_pos, ref_pol, tolerance)
        counts[row] = len(pos)
    if not len(used):
        return EdgeSet(np.full(len(ref_pos), np.nan), np.asarray(ref_pol, dtype=float), 0)
    hits = np.count_nonzero(np.isfinite(found), axis=0)
    enough = hits >= max(1, MIN_FOUND_FRACTION * len(used))
    median = np.full(len(ref_pos), np.nan)
    if np.any(enough):
        median[enough] = np.nanmedian(found[:, enough], axis=0)
    return EdgeSet(median, np.asarray(ref_pol, dtype=float), len(used), int(np.median(counts)))


def line_fit(reference_um, measured_um, scan_size_um: float) -> tuple[float, float]:
    """(pitch error [%], linearity error [% of scan]) of measured = a + b reference; NaN with fewer than 3 edges."""
    ref, mea = np.asarray(reference_um, dtype=float), np.asarray(measured_um, dtype=float)
    ok = np.isfinite(ref) & np.isfinite(mea)
    if np.count_nonzero(ok) < 3:
        return math.nan, math.nan
    b, a = np.polyfit(ref[ok], mea[ok], 1)
    residual = mea[ok] - (a + b * ref[ok])
    return float(100.0 * (b - 1.0)), float(100.0 * np.max(np.abs(residual)) / scan_size_um)


def rms_height_error_nm(image, truth) -> float:
    """Root mean square of image - truth over the pixels where both have data [nm] (NaN if none)."""
    d = image.height_um - truth.height_um
    d = d[np.isfinite(d)]
    return float(1e3 * np.sqrt(np.mean(d**2))) if len(d) else math.nan


def trace_retrace_offset_nm(trace_x: EdgeSet, retrace_x: EdgeSet) -> float:
    """Mean of trace - retrace over the x edges found in both [nm] (NaN if none)."""
    d = trace_x.positions_um - retrace_x.positions_um
    d = d[np.isfinite(d)]
    return float(1e3 * np.mean(d)) if len(d) else math.nan


def image_metrics(image, truth, grating) -> tuple[dict, dict]:
    """Metrics of one image against the truth, and its edges: ``(metrics, {axis: EdgeSet})``.

    Metrics: pitch and linearity error per axis, rms height error, edges found, valid pixels.
    """
    out = {}
    edges = {}
    for axis, size in zip(("x", "y"), truth.size_um):
        ref = axis_edges(truth, grating, axis)
        got = axis_edges(image, grating, axis, reference=ref)
        pitch, linearity = line_fit(ref.positions_um, got.positions_um, size)
        out[f"pitch_error_{axis}_percent"] = pitch
        out[f"linearity_{axis}_percent"] = linearity
        out[f"edges_{axis}"] = got.found
        out[f"edges_{axis}_truth"] = ref.found
        out[f"folded_{axis}"] = bool(got.crossings > ref.crossings)
        edges[axis] = got
    out["rms_height_error_nm"] = rms_height_error_nm(image, truth)
    out["valid_pixel_fraction"] = float(np.mean(np.isfinite(image.height_um)))
    return out, edges


def pair_metrics(trace, retrace, truth_trace, truth_retrace, grating) -> dict:
    """Metrics of a trace / retrace pair: ``{'trace': {...}, 'retrace': {...}, 'trace_retrace_offset_nm': ...}``."""
    m_trace, e_trace = image_metrics(trace, truth_trace, grating)
    m_retrace, e_retrace = image_metrics(retrace, truth_retrace, grating)
    return {"trace": m_trace, "retrace": m_retrace,
            "trace_retrace_offset_nm": trace_retrace_offset_nm(e_trace["x"], e_retrace["x"])}
