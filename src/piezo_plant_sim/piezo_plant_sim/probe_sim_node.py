"""``probe_sim``: the simulated z signal of a scanning probe microscope, a managed node.

Subscribes the true tip position of the x and of the y axis (``x_topic``, ``y_topic``: two
``tube_sim`` nodes started with ``publish_true_position: true``) and publishes ``topography`` [um], the
sample's height read where the tip really is, through the optional z loop and z noise, with the
inputs' indices: ``topography[n]`` belongs to ``measured_position[n]`` of both axes. Run it in its
own namespace (``/piezo_z``, so ``/piezo_z/topography``); with real hardware a DAQ driver publishes
the height from an AI channel on the same topic and this node is not started.

The work is :class:`piezo_plant_sim.probe.ProbeSimCore`; this node does ROS. Bad input (README,
"Bad input"): each axis has its own intake (``x_gap``, ``y_bad_rate``, ``x_nonfinite``, ... on
``/diagnostics``), samples one axis has and the other never sends are dropped and reported with
their range (``x_unpaired`` / ``y_unpaired``), and what one axis holds while it waits for the other
is on ``/diagnostics`` (``x_pending_samples``, ``y_pending_samples``). Nothing is fatal.
"""

from __future__ import annotations

from piezo_model.parameters import PROBE_SIM, validate_all
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ManagedWaveformNode,
    ParameterHandler,
    run_node,
    samples_of,
    subscribe_waveform,
    waveform_msg,
)
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from piezo_msgs.msg import Waveform
from piezo_plant_sim.probe import AXES, ProbeSimCore, parameter_problems


class ProbeSim(ManagedWaveformNode):
    """Height at the true x, y position -> ``topography``."""

    def __init__(self):
        super().__init__("probe_sim")
        self.params = ParameterHandler(self, PROBE_SIM, self._validate)
        problems = parameter_problems(self.params.values)
        if problems:
            # Start-up values are checked one by one as they are declared; these need all of them.
            raise ValueError("; ".join(problems))
        self.diag = DiagnosticsReporter(self, "probe_sim")
        self.core: ProbeSimCore | None = None
        self.subs: list = []
        self.blocks_published = 0
        self.diag.provide(self._diag_values)

    def _validate(self, changes: dict) -> str | None:
        reasons = validate_all(PROBE_SIM, changes)
        if not reasons:
            reasons = parameter_problems({**self.params.values, **changes})
        return self.refuse_unless_unconfigured(reasons)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.params.values
        try:
            self.core = ProbeSimCore(v, self.diag.event)
        except (ValueError, OSError, KeyError) as exc:
            self.get_logger().error(f"configure refused: {exc}")
            self.diag.event("configure_refused", str(exc))
            return TransitionCallbackReturn.FAILURE
        self.open_output("topography", v["wait_for_subscribers"])
        self.get_logger().info(
            f"configured: sample {v['sample']}, z loop "
            f"{str(v['z_loop_bandwidth_hz']) + ' Hz' if v['z_loop_bandwidth_hz'] > 0 else 'off'}, z noise "
            f"{v['z_noise_rms_nm']} nm rms; x from {v['x_topic']}, y from {v['y_topic']}"
            + (f"; cross-coupling x->y {v['coupling_x_to_y']:g}, y->x {v['coupling_y_to_x']:g}"
               if v["coupling_x_to_y"] or v["coupling_y_to_x"] else ""))
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.params.values
        self.core.reset()
        self.subs = [subscribe_waveform(self, v[f"{axis}_topic"], lambda msg, axis=axis: self._on_position(axis, msg),
                                        self.diag) for axis in AXES]
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._unsubscribe()
        return super().on_deactivate(state)

    def release(self) -> None:
        self._unsubscribe()
        super().release()
        self.core = None

    def _unsubscribe(self) -> None:
        for sub in self.subs:
            self.destroy_subscription(sub)
        self.subs = []

    # ------------------------------------------------------------------ stream
    def _on_position(self, axis: str, msg: Waveform) -> None:
        if self.core is None:
            return
        blocks = self.core.accept(axis, msg.first_sample, samples_of(msg), msg.sample_rate, msg.quantity, msg.unit)
        for first, height in blocks:
            self.pub.publish(waveform_msg(first, height, self.core.sample_rate_hz, "height", "um",
                                          stamp=self.get_clock().now().to_msg()))
            self.blocks_published += 1
        self.diag.publish()

    def _diag_values(self) -> dict:
        values = {"blocks_published": self.blocks_published} if self.blocks_published else {}
        if self.core is not None:
            for axis, n in self.core.pending_samples.items():
                values[f"{axis}_pending_samples"] = n
        return values


def main(args=None) -> int:
    return run_node(ProbeSim, "probe_sim", args)


if __name__ == "__main__":
    raise SystemExit(main())
