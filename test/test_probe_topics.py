"""The height at the tip's true x, y over topics: two tube_sim processes (x, y) and probe_sim.

Real executables, resolved as ``ros2 run`` resolves them; the test publishes each axis's ``drive``
and reads ``true_position``, ``measured_position``, ``/piezo_z/topography`` and ``/diagnostics``.
The simulators run in batch mode (each drive block simulated when it arrives), without hysteresis
and sensor noise, so every number is exact and nothing depends on the machine's load.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from graph_helpers import run_executable, start_executable, stop_process, waveform
from piezo_model.parameters import defaults
from piezo_model.sample import Grating
from piezo_plant_sim.core import TubeSimCore
from piezo_waveform.ros_glue import samples_of, waveform_qos
from rcl_interfaces.msg import Parameter
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter as RclpyParameter

from piezo_msgs.msg import Waveform

FS = 63000.0
EXACT_TUBE = ("hysteresis_enabled:=false", "sensor_noise_rms:=0.0", "adc_bits:=0")
TIMEOUT_S = 60.0


def ros_params(*items: str) -> list[str]:
    out = []
    for item in items:
        out += ["-p", item]
    return out


def by_index(msgs) -> dict[int, float]:
    """Waveform messages -> {sample index: value}; asserts no index comes twice."""
    values: dict[int, float] = {}
    for m in msgs:
        for k, v in enumerate(samples_of(m)):
            assert m.first_sample + k not in values, m.first_sample + k
            values[m.first_sample + k] = float(v)
    return values


def covered(msgs) -> int:
    return sum(len(m.samples) for m in msgs)


class Processes:
    def __init__(self):
        self.procs = []

    def start(self, package, executable, namespace, params, log_path):
        self.procs.append(start_executable(package, executable, *ros_params(*params), namespace=namespace,
                                           log_path=log_path))

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def stop(self) -> None:
        for p in self.procs:
            stop_process(p)


def test_topography_is_the_grating_at_the_true_position_of_both_axes_sample_for_sample(test_node, tmp_path):
    t = test_node
    procs = Processes()
    try:
        for axis in ("x", "y"):
            procs.start("piezo_plant_sim", "tube_sim", f"/piezo_{axis}",
                        ["publish_true_position:=true", "wait_for_subscribers:=1", *EXACT_TUBE],
                        tmp_path / f"tube_sim_{axis}.log")
        procs.start("piezo_plant_sim", "probe_sim", "/piezo_z", ["wait_for_subscribers:=1"], tmp_path / "probe.log")
        true = {a: t.collect(Waveform, f"/piezo_{a}/true_position") for a in ("x", "y")}
        measured = {a: t.collect(Waveform, f"/piezo_{a}/measured_position") for a in ("x", "y")}
        topo = t.collect(Waveform, "/piezo_z/topography")
        drive = {a: t.node.create_publisher(Waveform, f"/piezo_{a}/drive", waveform_qos()) for a in ("x", "y")}
        for fqn in ("/piezo_x/tube_sim", "/piezo_y/tube_sim", "/piezo_z/probe_sim"):
            t.lifecycle().activate(fqn, TIMEOUT_S)
        # Both simulators read drive, both true_position topics have two readers (probe_sim and this test).
        assert t.spin_until(lambda: all(drive[a].get_subscription_count() >= 1 for a in ("x", "y")) and all(
            t.node.count_subscribers(f"/piezo_{a}/true_position") >= 2 for a in ("x", "y")), TIMEOUT_S), \
            "graph not discovered"

        # Warm-up: zero drive, one block per axis at a time, until a height comes out. Then both
        # paths into probe_sim are matched and flowing; from rest, zero drive leaves the tubes at
        # exactly zero, so what follows starts from the state the offline run starts from.
        block = 1000
        start = 0
        streams = [topo, *true.values(), *measured.values()]
        while not all(streams):
            assert start < 60 * block, f"warm-up: blocks seen {[len(s) for s in streams]}"
            for a in ("x", "y"):
                drive[a].publish(waveform(start, np.zeros(block), FS, "voltage", "V"))
            start += block
            t.spin_until(lambda: all(streams) or not procs.alive(), 2.0)
            assert procs.alive(), "a node died (see its log)"
        assert t.spin_until(lambda: covered(topo) >= start - topo[0].first_sample, TIMEOUT_S)
        warm_up_end = start

        # The scan: x a 50 Hz sine (about +-1.5 um, across the pits' edges at +-0.25, +-0.75 um),
        # y a ramp from 0 to 1.5 um (out of the row of pits at y = 0, into the next). The axes cut
        # their blocks at different places (1000 and 1500 samples).
        n = 30000
        k = np.arange(n)
        u = {"x": 100.0 * np.sin(2 * np.pi * 50.0 * k / FS), "y": 100.0 * k / n}
        sizes = {"x": 1000, "y": 1500}
        for lo in range(0, n, 500):
            for a in ("x", "y"):
                if lo % sizes[a] == 0:
                    drive[a].publish(waveform(start + lo, u[a][lo:lo + sizes[a]], FS, "voltage", "V"))
        end = start + n
        assert t.spin_until(lambda: sum(len(m.samples) for m in topo if m.first_sample >= warm_up_end) >= n
                            and all(covered([m for m in true[a] if m.first_sample >= start]) >= n for a in ("x", "y")),
                            TIMEOUT_S), f"topography reached {covered(topo)} samples"
        assert procs.alive()

        # The truth offline: the same simulator core on the same drive, from rest.
        offline = {}
        for a in ("x", "y"):
            core = TubeSimCore({**defaults("tube_sim"), "hysteresis_enabled": False, "sensor_noise_rms": 0.0,
                                "adc_bits": 0})
            core.accept(start, u[a], FS, "voltage", "V")
            offline[a] = core.simulate_with_truth(u[a])[0]
        x_true, y_true = (by_index(true[a]) for a in ("x", "y"))
        z = by_index(topo)
        idx = list(range(start, end))
        assert all(i in z for i in idx), [i for i in idx if i not in z][:5]
        xs = np.array([x_true[i] for i in idx])
        ys = np.array([y_true[i] for i in idx])
        zs = np.array([z[i] for i in idx])
        # true_position is the simulated truth, bit for bit; without noise and ADC it is also what is measured.
        assert np.array_equal(xs, offline["x"]) and np.array_equal(ys, offline["y"])
        for a in ("x", "y"):
            scan_true = [m for m in true[a] if m.first_sample >= start]
            scan_measured = [m for m in measured[a] if m.first_sample >= start]
            assert [m.first_sample for m in scan_true] == [m.first_sample for m in scan_measured] \
                == list(range(start, end, sizes[a]))
            assert np.array_equal(np.concatenate([samples_of(m) for m in scan_true]),
                                  np.concatenate([samples_of(m) for m in scan_measured]))
        assert np.ptp(xs) > 2.5 and ys[-1] > 1.0, (np.ptp(xs), ys[-1])

        grating = Grating()                       # probe_sim's default: 1 um pitch, 50 %, 100 nm pits
        expected = grating.height_um(offline["x"], offline["y"])
        assert np.max(np.abs(zs - expected)) <= 1e-12
        assert np.max(np.abs(zs - grating.height_um(xs, ys))) <= 1e-12
        # Edges: where the expected height changes, the topography changes at that very sample.
        edges = np.flatnonzero(np.diff(expected)) + 1
        assert len(edges) >= 10, len(edges)
        first_edge = int(edges[0])
        # x rises through 0.25 um (leaving the pit centred at 0, 0) at this sample, y still inside the row.
        assert offline["x"][first_edge - 1] < 0.25 <= offline["x"][first_edge], first_edge
        assert zs[first_edge - 1] == -0.1 and zs[first_edge] == 0.0
        assert np.array_equal(np.flatnonzero(np.diff(zs)) + 1, edges)
    finally:
        procs.stop()


def test_a_block_the_y_axis_never_sends_is_reported_with_its_range(test_node, tmp_path):
    t = test_node
    procs = Processes()
    try:
        procs.start("piezo_plant_sim", "probe_sim", "/probe_gap",
                    ["x_topic:=/probe_gap/x", "y_topic:=/probe_gap/y", "wait_for_subscribers:=1"],
                    tmp_path / "probe.log")
        topo = t.collect(Waveform, "/probe_gap/topography")
        diags = t.collect(DiagnosticArray, "/diagnostics", 100)
        pubs = {a: t.node.create_publisher(Waveform, f"/probe_gap/{a}", waveform_qos()) for a in ("x", "y")}
        t.lifecycle().activate("/probe_gap/probe_sim", TIMEOUT_S)
        assert t.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                            and t.node.count_publishers("/probe_gap/topography") >= 1, TIMEOUT_S)
        b = 1000
        x = -1.0 + np.arange(6 * b) / 1024.0
        y = np.zeros(6 * b)
        for k in range(0, 6 * b, b):
            pubs["x"].publish(waveform(k, x[k:k + b]))
            if k != 3 * b:                                   # y's block 3000..3999 is lost
                pubs["y"].publish(waveform(k, y[k:k + b]))

        def values(key):
            return [kv.value for arr in diags for s in arr.status if s.name.endswith("probe_sim")
                    for kv in s.values if kv.key == key]

        assert t.spin_until(lambda: covered(topo) >= 5 * b and values("last_x_unpaired"), TIMEOUT_S), \
            (covered(topo), [s.message for arr in diags for s in arr.status])
        z = by_index(topo)
        assert sorted(z) == list(range(0, 3 * b)) + list(range(4 * b, 6 * b))
        assert [z[i] for i in sorted(z)] == Grating().height_um(np.r_[x[:3 * b], x[4 * b:]], 0.0).tolist()
        assert any("x samples 3000..3999 (1000) dropped unpaired: y never sent them" in v
                   for v in values("last_x_unpaired"))
        assert t.spin_until(lambda: "1000" in values("y_missing_samples"), TIMEOUT_S), values("y_missing_samples")
        assert any("samples 3000..3999 never arrived" in v for v in values("last_y_gap"))
    finally:
        procs.stop()


def test_cross_coupling_reads_the_height_where_the_coupled_tip_is_at_every_index(test_node, tmp_path):
    t = test_node
    procs = Processes()
    try:
        procs.start("piezo_plant_sim", "probe_sim", "/probe_coupled",
                    ["x_topic:=/probe_coupled/x", "y_topic:=/probe_coupled/y", "wait_for_subscribers:=1",
                     "coupling_x_to_y:=0.3", "coupling_y_to_x:=-0.1"], tmp_path / "probe.log")
        topo = t.collect(Waveform, "/probe_coupled/topography")
        pubs = {a: t.node.create_publisher(Waveform, f"/probe_coupled/{a}", waveform_qos()) for a in ("x", "y")}
        t.lifecycle().activate("/probe_coupled/probe_sim", TIMEOUT_S)
        assert t.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                            and t.node.count_publishers("/probe_coupled/topography") >= 1, TIMEOUT_S)
        n, b = 6000, 1000
        k = np.arange(n)
        x = 1.8 * np.sin(2 * np.pi * k / 2000.0)       # three lines across the pits ...
        y = 1.5 * k / n                                # ... while y climbs into the next row
        for lo in range(0, n, b):
            pubs["x"].publish(waveform(lo, x[lo:lo + b]))
            pubs["y"].publish(waveform(lo, y[lo:lo + b]))
        assert t.spin_until(lambda: covered(topo) >= n, TIMEOUT_S), covered(topo)
        z = by_index(topo)
        zs = np.array([z[i] for i in range(n)])
        assert np.array_equal(zs, Grating().height_um(x - 0.1 * y, y + 0.3 * x))
        assert np.count_nonzero(zs != Grating().height_um(x, y)) > 100   # the coupling moved edges
    finally:
        procs.stop()


def _set(test_node, fqn: str, **values):
    """SetParametersAtomically on ``fqn``: the whole set is taken or refused, with the reason."""
    params = [Parameter(name=k, value=RclpyParameter(k, value=v).get_parameter_value()) for k, v in values.items()]
    res = test_node.lifecycle()._call(SetParametersAtomically, f"{fqn}/set_parameters_atomically",
                                      SetParametersAtomically.Request(parameters=params), 30.0)
    return res.result


def test_probe_sim_parameters_are_checked_at_start_up_and_refused_with_a_reason(test_node, tmp_path):
    for arg, words in (("z_loop_bandwidth_hz:=40000.0", ("Nyquist", "31500")),
                       ("sample:=bogus", ("sample", "grating")),
                       ("duty_cycle:=1.5", ("duty_cycle",)),
                       ("sample:=file", ("needs height_map_file",))):
        code, out = run_executable("piezo_plant_sim", "probe_sim", "-p", arg, timeout_s=TIMEOUT_S)
        assert code == 2, (arg, code, out)
        assert all(w in out for w in words), (arg, out)
    np.save(tmp_path / "map.npy", np.zeros((4, 4)))
    proc = start_executable("piezo_plant_sim", "probe_sim", namespace="/probe_params",
                            log_path=tmp_path / "probe.log")
    try:
        fqn = "/probe_params/probe_sim"
        refused = _set(test_node, fqn, sample="file")
        assert not refused.successful and "needs height_map_file" in refused.reason, refused.reason
        refused = _set(test_node, fqn, sample="file", height_map_file=str(tmp_path / "map.npy"))
        assert not refused.successful and "height_map_size_um" in refused.reason, refused.reason
        refused = _set(test_node, fqn, pitch_um=-1.0)
        assert not refused.successful and "pitch_um" in refused.reason, refused.reason
        ok = _set(test_node, fqn, sample="file", height_map_file=str(tmp_path / "map.npy"), height_map_size_um=2.0)
        assert ok.successful, ok.reason
        test_node.lifecycle().activate(fqn, TIMEOUT_S)
        # Active: parameters are fixed, as on the other managed nodes.
        refused = _set(test_node, fqn, depth_nm=50.0)
        assert not refused.successful and "only while unconfigured" in refused.reason, refused.reason
        assert proc.poll() is None
    finally:
        stop_process(proc)
