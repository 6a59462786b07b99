"""The graph at the DAQ card's own rate (``daq_driver`` ``card_rate: follow``): ask the card, give every node its rate.

A card makes its sample clock as its timebase over a whole divisor, so it may not make the
``sample_rate_hz`` asked (63000 Hz runs 63011.97 Hz on a PCIe-6361). By default the driver refuses
such a rate at configure. With ``card_rate: follow`` the run layers (``piezo-launch``, the launch
file, ``piezo-experiment --hardware daq``) call :func:`follow_card_rate` before any node starts: it
asks the card (:func:`piezo_daq.rate_probe.probe_card_rate_of`, the driver's device and channels)
and returns overrides that give every node the card's rate. The generator, the feedforward's design,
the monitor and the analysis (both read the streams' rate) then all run at it, and the driver finds
its own rate and starts.
"""

from __future__ import annotations

from collections.abc import Callable

from piezo_bringup.errors import GraphError
from piezo_bringup.graph import sample_rate_overrides

__all__ = ["follow_card_rate"]


def follow_card_rate(driver_values: dict, probe: Callable | None = None, check_refused: bool = False
                     ) -> tuple[dict, str]:
    """Overrides putting the whole graph on the card's rate, when the driver follows it and the card differs.

    Parameters
    ----------
    driver_values : dict
        ``daq_driver``'s parameters as it will have them (files and overrides resolved).
    probe : callable, optional
        ``probe(values) -> CardRate``; default asks the card (:func:`piezo_daq.rate_probe.probe_card_rate_of`).
    check_refused : bool
        With ``card_rate: refuse`` ask the card too, and raise what the driver's configure would say
        (where its log is not in front of the user: an experiment's).

    Returns
    -------
    (dict, str)
        ``{node: {'sample_rate_hz': rate}}`` and a sentence saying what changed; ``({}, '')`` with
        ``card_rate: refuse`` (the driver refuses a mismatch itself) or when the card makes the rate.

    Raises
    ------
    GraphError
        The card cannot be asked (not reachable, no such device or channel): the driver's reason; with
        ``check_refused``, the driver's refusal of a rate the card does not make.

    """
    follow = driver_values.get("card_rate", "refuse") == "follow"
    if not (follow or check_refused):
        return {}, ""
    if probe is None:
        from piezo_daq.rate_probe import probe_card_rate_of as probe
    try:
        clock = probe(driver_values)
    except ValueError as exc:  # ConfigureError, or driver parameters that do not hold together
        raise GraphError(f"cannot ask the card which rate it makes (card_rate): {exc}") from None
    if clock.matches:
        return {}, ""
    if not follow:
        raise GraphError(f"daq_driver would refuse its configure: {clock.refusal()}")
    return sample_rate_overrides(clock.made_hz), (f"card_rate follow: {clock.describe()}; every node of the graph "
                                                  f"runs {clock.made_hz:.9g} Hz")
