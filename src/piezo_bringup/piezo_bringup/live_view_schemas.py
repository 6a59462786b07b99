"""The live view's channels and their JSON schemas (pure): what a client of ``live_view`` decodes.

Every channel is JSON with a JSON schema: our own ``piezo.view.*`` for the sampled series, the
hysteresis loop, the drive limits, the tracking report and the diagnostics summary (Foxglove has
no schema of its own for a sampled series), and Foxglove's own ``foxglove.RawImage`` (in its JSON
form, bytes in base64) for the raster image, which the Foxglove app's Image panel shows.
"""

from __future__ import annotations

import math

from piezo_bringup.live_image import DIRECTIONS

__all__ = ["CHANNELS", "DIAGNOSTICS_SCHEMA", "DRIVE_LIMITS_SCHEMA", "HYSTERESIS_SCHEMA", "RAW_IMAGE_SCHEMA",
           "SERIES_SCHEMA", "TRACKING_FIELDS", "TRACKING_SCHEMA", "finite_or_none"]

_NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}
_INTEGERS = {"type": "array", "items": {"type": "integer"}}


def _schema(title: str, properties: dict) -> dict:
    return {"title": title, "type": "object", "properties": properties, "required": sorted(properties)}


SERIES_SCHEMA = _schema("piezo.view.Series", {
    "series": {"type": "string"}, "quantity": {"type": "string"}, "unit": {"type": "string"},
    "sample_rate_hz": {"type": "number"}, "bin_samples": {"type": "integer"}, "first_sample": {"type": "integer"},
    "block_samples": {"type": "integer"},
    "sample_index": _INTEGERS, "t_s": _NUMBERS, "value": _NUMBERS})
HYSTERESIS_SCHEMA = _schema("piezo.view.Hysteresis", {
    "sample_index": _INTEGERS, "t_s": _NUMBERS, "drive": _NUMBERS, "drive_unit": {"type": "string"},
    "measured_um": _NUMBERS})
DRIVE_LIMITS_SCHEMA = _schema("piezo.view.DriveLimits", {
    "drive_quantity": {"type": "string"}, "drive_unit": {"type": "string"}, "gain": {"type": "number"},
    "output_voltage_limit_v": {"type": "number"}, "output_current_limit_a": {"type": "number"},
    "load_capacitance_f": {"type": "number"}, "input_range_v": {"type": "number"}})
TRACKING_FIELDS = ("first_sample", "samples_compared", "samples_missing", "periods", "sample_rate", "range_um",
                   "rms_error_percent", "max_error_percent", "rms_error_um", "max_error_um",
                   "hysteresis_width_percent", "hysteresis_width_um")
TRACKING_SCHEMA = _schema("piezo.view.TrackingReport", {
    f: {"type": "integer" if f in ("first_sample", "samples_compared", "samples_missing", "periods")
        else ["number", "null"]}     # null: not finite (a window with no sample compared gives NaN)
    for f in TRACKING_FIELDS})
DIAGNOSTICS_SCHEMA = _schema("piezo.view.Diagnostics", {
    "worst_level": {"type": "integer"},
    "statuses": {"type": "array", "items": _schema("piezo.view.DiagnosticStatus", {
        "name": {"type": "string"}, "level": {"type": "integer"}, "message": {"type": "string"},
        "values": {"type": "object"}})}})

#: Foxglove's ``foxglove.RawImage`` in its JSON form (bytes as base64), and the image's own fields.
RAW_IMAGE_SCHEMA = _schema("foxglove.RawImage", {
    "timestamp": _schema("time", {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}),
    "frame_id": {"type": "string"}, "width": {"type": "integer"}, "height": {"type": "integer"},
    "encoding": {"type": "string"}, "step": {"type": "integer"},
    "data": {"type": "string", "contentEncoding": "base64"},
    "direction": {"type": "string"}, "height_min_um": {"type": "number"}, "height_max_um": {"type": "number"},
    "x_low_um": {"type": "number"}, "x_high_um": {"type": "number"}, "last_sample": {"type": "integer"},
    "pixels_filled": {"type": "integer"}, "placed_samples": {"type": "integer"},
    "unplaced_samples": {"type": "integer"}})

#: Channel (under ``<namespace>/view/``) -> its JSON schema.
CHANNELS = {**{s: SERIES_SCHEMA for s in ("desired", "measured", "error", "drive", "current")},
            "hysteresis": HYSTERESIS_SCHEMA, "drive_limits": DRIVE_LIMITS_SCHEMA, "tracking": TRACKING_SCHEMA,
            "diagnostics": DIAGNOSTICS_SCHEMA, **{f"image_{d}": RAW_IMAGE_SCHEMA for d in DIRECTIONS}}


def finite_or_none(value):
    """``value``, or None where it is a float that is not finite."""
    return None if isinstance(value, float) and not math.isfinite(value) else value
