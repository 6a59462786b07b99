"""Raster images as Gwyddion ``.gwy`` files (the ``gwyfile`` package), and reading them back.

Gwyddion, the tool SPM users analyse images with, stores a container of numbered channels:
``/N/data`` a GwyDataField (heights in SI units, physical size ``xreal`` x ``yreal`` and the
offset ``xoff``, ``yoff`` of its first pixel's corner), ``/N/data/title`` its name, ``/N/mask`` an
optional mask field, ``/N/meta`` a container of strings shown as metadata. Here every image is one
channel: heights and sizes converted from um to metres (``si_unit_xy`` and ``si_unit_z`` 'm'),
row j = line j, the first row the first scan line (Gwyddion draws it at the top, its y axis
pointing down). Gwyddion's statistics do not skip NaN, so NaN pixels (no data) are written as the
mean of the others and masked (mask 1 there).
"""

from __future__ import annotations

from pathlib import Path

import gwyfile
import numpy as np
from gwyfile.objects import GwyContainer, GwyDataField

__all__ = ["UM_TO_M", "read_gwy", "write_gwy"]

UM_TO_M = 1e-6


def _field(values_m: np.ndarray, image) -> GwyDataField:
    (w, h), (x0, y0) = image.size_um, image.corner_um
    return GwyDataField(np.ascontiguousarray(values_m, dtype=np.float64), xreal=w * UM_TO_M, yreal=h * UM_TO_M,
                        xoff=x0 * UM_TO_M, yoff=y0 * UM_TO_M, si_unit_xy="m", si_unit_z="m")


def write_gwy(path, images, metadata: dict | None = None) -> Path:
    """Write ``[(title, Image), ...]`` as the channels 0, 1, ... of one ``.gwy`` file; returns the path.

    ``metadata`` (str -> str-able) is attached to every channel.
    """
    path = Path(path)
    if path.suffix != ".gwy":
        raise ValueError(f"Gwyddion files end in .gwy, got {str(path)!r}")
    container = GwyContainer()
    for ch, (title, image) in enumerate(images):
        h = np.asarray(image.height_um, dtype=float)
        missing = ~np.isfinite(h)
        fill = float(np.mean(h[~missing])) if np.any(~missing) else 0.0
        container[f"/{ch}/data"] = _field(np.where(missing, fill, h) * UM_TO_M, image)
        container[f"/{ch}/data/title"] = str(title)
        if np.any(missing):
            container[f"/{ch}/mask"] = _field(missing.astype(np.float64), image)
        meta = {"direction": image.direction, "image": image.kind, **(metadata or {})}
        container[f"/{ch}/meta"] = GwyContainer({str(k): str(v) for k, v in meta.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    container.tofile(str(path))
    return path


def read_gwy(path) -> list[dict]:
    """The channels of a ``.gwy`` file, in channel order.

    Each is ``{channel, title, data_m, xreal_m, yreal_m, xoff_m, yoff_m, unit_xy, unit_z, mask}``
    (mask None if the channel has none).
    """
    container = gwyfile.load(str(path))
    channels = sorted(int(k.split("/")[1]) for k in container if k.endswith("/data") and k.count("/") == 2)
    out = []
    for ch in channels:
        field = container[f"/{ch}/data"]
        mask = container.get(f"/{ch}/mask")
        out.append({"channel": ch, "title": container.get(f"/{ch}/data/title", ""), "data_m": np.array(field.data),
                    "xreal_m": field["xreal"], "yreal_m": field["yreal"], "xoff_m": field.get("xoff", 0.0),
                    "yoff_m": field.get("yoff", 0.0), "unit_xy": field["si_unit_xy"]["unitstr"],
                    "unit_z": field["si_unit_z"]["unitstr"],
                    "mask": None if mask is None else np.array(mask.data) > 0.5})
    return out
