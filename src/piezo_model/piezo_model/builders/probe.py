"""The sample and z signal of the ``probe_sim`` node's parameters (``piezo_model.parameters.PROBE_SIM``).

``probe_sim`` (the simulated z signal) and the DAQ emulator's height channel build their
:class:`~piezo_model.sample.TopographyProbe` here, so the same parameters give the same sample,
z loop and z noise in both.
"""

from __future__ import annotations

from pathlib import Path

from piezo_model.sample import Grating, HeightMap, Sample, Steps, TopographyProbe

__all__ = ["NM_TO_UM", "probe_from_params", "probe_parameter_problems", "sample_from_params"]

NM_TO_UM = 1e-3


def probe_parameter_problems(values: dict) -> list[str]:
    """Reasons against a full set of probe_sim parameters that one value alone cannot show (empty if none).

    The per-value checks (type, range, choices) are ``piezo_model.parameters.validate``'s; these are
    the height map file and the z loop against the sample rate.
    """
    problems = []
    if values["sample"] == "file":
        name = values["height_map_file"]
        path = Path(name).expanduser()
        if not name:
            problems.append("sample 'file' needs height_map_file")
        elif not path.is_file():
            problems.append(f"height_map_file {name!r} does not exist (or is not a file)")
        elif path.suffix not in (".npy", ".gwy"):
            problems.append(f"height_map_file {name!r}: expected a .npy or .gwy file")
        elif path.suffix == ".npy" and not values["height_map_size_um"] > 0:
            problems.append(f"height_map_file {name!r} is a .npy, which holds no size: set height_map_size_um")
    if values["z_loop_bandwidth_hz"] >= values["sample_rate_hz"] / 2:
        problems.append(f"z_loop_bandwidth_hz ({values['z_loop_bandwidth_hz']:g}) must be below Nyquist "
                        f"({values['sample_rate_hz'] / 2:g} Hz)")
    return problems


def sample_from_params(values: dict) -> Sample:
    """The sample that the probe_sim parameters describe (raises ValueError naming what is wrong)."""
    kind = values["sample"]
    depth_um = values["depth_nm"] * NM_TO_UM
    if kind == "grating":
        return Grating(pitch_um=values["pitch_um"], duty_cycle=values["duty_cycle"], depth_um=depth_um,
                       kind=values["feature"])
    if kind == "steps":
        return Steps(step_height_um=depth_um, terrace_width_um=values["pitch_um"], axis="x")
    if kind == "file":
        side = values["height_map_size_um"]
        return HeightMap.from_file(values["height_map_file"], size_um=(side, side) if side > 0 else None)
    raise ValueError(f"unknown sample {kind!r}")


def probe_from_params(values: dict, sample: Sample | None = None) -> TopographyProbe:
    """The z signal (sample, z loop at ``sample_rate_hz``, z noise with ``seed``) of the probe_sim parameters.

    ``sample`` is built from the parameters unless given (a height map file is then read once).
    Raises ValueError with every :func:`probe_parameter_problems` reason.
    """
    problems = probe_parameter_problems(values)
    if problems:
        raise ValueError("; ".join(problems))
    return TopographyProbe(sample if sample is not None else sample_from_params(values),
                           z_noise_rms_um=values["z_noise_rms_nm"] * NM_TO_UM,
                           z_bandwidth_hz=values["z_loop_bandwidth_hz"],
                           sample_rate_hz=float(values["sample_rate_hz"]), seed=values["seed"],
                           coupling_x_to_y=values["coupling_x_to_y"], coupling_y_to_x=values["coupling_y_to_x"])
