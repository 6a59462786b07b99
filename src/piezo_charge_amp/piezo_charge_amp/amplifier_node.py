"""``amplifier``: the piezo amplifier emulation, a managed (lifecycle) node like a driver.

Subscribes ``amplifier_input`` [V] (the DAQ's output voltage), publishes ``drive``: the voltage
across the piezo [V] (``drive_mode: voltage``) or the charge into it [C] (``charge``,
``charge_dc_accurate``), one block per input block with the same ``first_sample``; and, latched,
``drive_limits`` (piezo_msgs/DriveLimits), what it can put out, for the feedforward's
saturation check. The work is :class:`piezo_charge_amp.core.AmplifierCore`; this node does ROS.

Lifecycle: ``configure`` builds the amplifier from the parameters (refusing bad ones with the
reason) and publishes ``drive_limits``; ``activate`` subscribes the input; ``deactivate`` ramps the
output to zero within the slew limit and unsubscribes; ``cleanup``/``shutdown`` release everything.
Parameters change only while unconfigured, as on real hardware. SIGINT/SIGTERM deactivate first.
"""

from __future__ import annotations

from piezo_model.parameters import AMPLIFIER, validate_all
from piezo_waveform.ros_glue import (
    DiagnosticsReporter,
    ManagedWaveformNode,
    ParameterHandler,
    drive_limits_msg,
    latched_qos,
    run_node,
    samples_of,
    waveform_msg,
)
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from piezo_charge_amp.core import AmplifierCore
from piezo_msgs.msg import DriveLimits, Waveform


class Amplifier(ManagedWaveformNode):
    """Voltage / charge amplifier emulation with enforced voltage, current and slew limits."""

    parameters_fixed_because = "as on real hardware"

    def __init__(self):
        super().__init__("amplifier")
        self.params = ParameterHandler(self, AMPLIFIER, self._validate)
        self.diag = DiagnosticsReporter(self, "amplifier")
        self._totals_shown: dict = {}
        self.diag.provide(self._diag_values)
        self.core: AmplifierCore | None = None
        self.limits_pub = self.create_publisher(DriveLimits, "drive_limits", latched_qos())

    # ------------------------------------------------------------------ parameters
    def _validate(self, changes: dict) -> str | None:
        return self.refuse_unless_unconfigured(validate_all(AMPLIFIER, changes))

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.core = AmplifierCore(self.params.values, self.diag.event)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"configure refused: {exc}")
            self.diag.event("configure_refused", str(exc))
            return TransitionCallbackReturn.FAILURE
        self.open_output("drive", self.params.values["wait_for_subscribers"])
        self.limits_pub.publish(self._limits_msg())
        v = self.params.values
        self.get_logger().info(f"configured: {v['drive_mode']} from {self.core.model_name}, limits "
                               f"{v['output_voltage_limit_v']} V / {v['output_current_limit_a']} A into "
                               f"{v['load_capacitance_f']:.3g} F")
        self.diag.condition(message="")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.subscribe_input("amplifier_input", self._on_input)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # The ramp leaves while the lifecycle publisher is still enabled.
        for first, ramp in self.core.ramp_to_zero():
            self.pub.publish(self._msg(first, ramp))
        self.unsubscribe_input()
        self.get_logger().info(f"deactivated: output at {self.core.last_output + 0.0:g} {self.core.output_unit}")
        return super().on_deactivate(state)

    def release(self) -> None:
        super().release()
        self.core = None

    # ------------------------------------------------------------------ stream
    def _limits_msg(self) -> DriveLimits:
        return drive_limits_msg(self.core.drive_limits, self.get_clock().now().to_msg())

    def _msg(self, first_sample: int, out) -> Waveform:
        return waveform_msg(first_sample, out, self.core.sample_rate_hz, self.core.output_quantity,
                            self.core.output_unit, stamp=self.get_clock().now().to_msg())

    def _on_input(self, msg: Waveform) -> None:
        if self.core is None:
            return
        result = self.core.process(msg.first_sample, samples_of(msg), msg.sample_rate, msg.quantity, msg.unit)
        if result is not None:
            self.pub.publish(self._msg(*result))
        if self.core.totals:
            # As of this block (a status that an event sent during it showed the totals before it).
            self._totals_shown = dict(self.core.totals)
        self.diag.publish()

    def _diag_values(self) -> dict:
        """The limiter's running totals, formatted only when a status goes out."""
        return {f"total_{key}": value for key, value in self._totals_shown.items()}


def main(args=None) -> int:
    return run_node(Amplifier, "amplifier", args)


if __name__ == "__main__":
    raise SystemExit(main())
