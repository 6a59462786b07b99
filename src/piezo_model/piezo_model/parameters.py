"""Every node's parameters as data: name, default, range or choices, whether it may change at run time.

The nodes declare their parameters from these tables (``piezo_waveform.ros_glue.declare_parameters``),
and so do the tools that need them without ROS: the parameter reference in the README, the graph
description that validates a launch's overrides, the offline chain and the benchmarks. A value is
checked in one place, :func:`validate`, whoever sets it.

Parameter files follow ROS 2's rules, reproduced by :func:`resolve`: the ``/**`` sections of every
file apply first (later files win), then the sections that name the node (``/**/name`` or
``/namespace/name``), so a node-specific value beats a wildcard one whatever the file order, and a
``-p name:=value`` on the command line counts as a wildcard.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import yaml

from piezo_model.defaults import AMPLITUDE_UM, BLOCK_SIZE, RANGE_UM, SAMPLE_RATE_HZ, TRIANGLE_HARMONICS
from piezo_model.drives import DRIVE_MODES
from piezo_model.inverse import MODES as FIR_MODES

__all__ = [
    "DAQ_DRIVER", "LIVE_VIEW", "NODE_PARAMETERS", "ParameterSpec", "TERMINAL_CONFIGS", "TRAJECTORY_KINDS", "defaults",
    "node_table", "parse_overrides", "resolve",
    "spec", "validate", "validate_all",
]

UINT62 = 2**62
TRAJECTORY_KINDS = ("triangle", "sine", "multisine", "chirp", "file", "ramp", "staircase", "raster_fast", "raster_slow")
FEEDFORWARD_MODES = FIR_MODES + ("iterative",)


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter.

    Attributes
    ----------
    name : str
        Parameter name; the unit is in the name (``_hz``, ``_um``, ``_v``, ``_s``) or the description.
    default : bool, int, float, str or list of str
        Default value; its type is the parameter's type.
    description : str
        What it is, with its unit in brackets.
    range : tuple, optional
        Inclusive (low, high) for numbers; rclpy refuses values outside it with the range as reason.
    choices : tuple of str, optional
        Allowed values of a string.
    dynamic : bool
        May change while the node runs (applied at the next block boundary); otherwise a change is
        refused with the reason. Managed nodes take any change while unconfigured.

    """

    name: str
    default: object
    description: str
    range: tuple | None = None
    choices: tuple | None = None
    dynamic: bool = False

    @property
    def type_name(self) -> str:
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "integer"
        if isinstance(d, float):
            return "double"
        if isinstance(d, list):
            return "string array"
        return "string"


def _p(name, default, description, range=None, choices=None, dynamic=False) -> ParameterSpec:  # noqa: A002
    return ParameterSpec(name, default, description, range, choices, dynamic)


_RATE = (1.0e3, 1.0e7)
_BLOCK = (16, 1 << 20)

GENERATOR = (
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Sample rate of the shared sample clock [Hz]", _RATE),
    _p("block_size", BLOCK_SIZE, "Samples per published block", _BLOCK),
    _p("trajectory", "triangle", "Waveform: triangle (filtered, first `harmonics` odd harmonics), sine, multisine, "
       "chirp, file, ramp (saw with a smooth flyback), staircase (`steps` levels), or one axis of a raster scan "
       "(`raster_*`): raster_fast (x: a triangle line scan, trace and retrace) or raster_slow (y: one step or a "
       "ramp per line); two generators with the same `raster_*` and `start_sample` play the same raster",
       choices=TRAJECTORY_KINDS, dynamic=True),
    _p("frequency_hz", 10.0, "Fundamental frequency of triangle, sine, ramp and staircase [Hz]", (1.0e-3, 1.0e6),
       dynamic=True),
    _p("amplitude_um", AMPLITUDE_UM, "Peak amplitude about the offset [um]", (0.0, 1.0e3), dynamic=True),
    _p("offset_um", 0.0, "Offset of the waveform [um]", (-1.0e3, 1.0e3), dynamic=True),
    _p("harmonics", TRIANGLE_HARMONICS, "Odd harmonics kept in the filtered triangle (paper: 3), also of "
       "raster_fast_shape smoothed", (1, 1000), dynamic=True),
    _p("f_min_hz", 10.0, "Lowest line of the multisine / start of the chirp [Hz]", (1.0e-3, 1.0e6), dynamic=True),
    _p("f_max_hz", 5000.0, "Highest line of the multisine / end of the chirp [Hz]", (1.0e-3, 1.0e6), dynamic=True),
    _p("n_lines", 200, "Number of multisine lines", (1, 100000), dynamic=True),
    _p("period_s", 0.5, "Period of the multisine / duration of one chirp sweep [s]", (1.0e-4, 1.0e4), dynamic=True),
    _p("steps", 64, "staircase: levels per period (raster lines per frame)", (2, 100000), dynamic=True),
    _p("flyback_fraction", 0.1, "ramp: fraction of the period spent returning (raised cosine); staircase: "
       "fraction of each step spent moving to the next level", (0.01, 0.9), dynamic=True),
    _p("seed", 0, "Seed of the multisine phases", (0, 2**31 - 1), dynamic=True),
    # One raster for both axes: the x generator (raster_fast) and the y generator (raster_slow) take the same values,
    # but for the scan size and offset, each its own axis's. The frame, (lines + flyback) line periods, is the period.
    _p("raster_lines", 128, "raster: image lines per frame", (2, 100000), dynamic=True),
    _p("raster_pixels_per_line", 128, "raster: pixels per line; refused if the fast axis would move more than a "
       "pixel per sample", (2, 100000), dynamic=True),
    _p("raster_line_rate_hz", 10.0, "raster: lines per second, one trace and one retrace each; sample_rate_hz / "
       "line rate must be a whole even number of samples (a multiple of 4 for smoothed) [Hz]", (1.0e-3, 1.0e6),
       dynamic=True),
    _p("raster_scan_size_um", 4.0, "raster: scan size along this generator's axis [um]", (1.0e-6, 2.0e3),
       dynamic=True),
    _p("raster_offset_um", 0.0, "raster: centre of the scan along this generator's axis [um]", (-1.0e3, 1.0e3),
       dynamic=True),
    _p("raster_fast_shape", "triangle", "raster: fast axis as a triangle (linear ramps) or smoothed (the paper's "
       "filtered triangle, `harmonics` odd harmonics)", choices=("triangle", "smoothed"), dynamic=True),
    _p("raster_slow_shape", "staircase", "raster: slow axis as a staircase (one level per line, raised-cosine "
       "steps at the line's start) or a ramp (constant speed)", choices=("staircase", "ramp"), dynamic=True),
    _p("raster_step_fraction", 0.05, "raster: duration of a staircase step, in lines", (0.01, 0.99), dynamic=True),
    _p("raster_flyback_lines", 8, "raster: line periods of the slow axis' return to the first line, after the "
       "image lines", (1, 100000), dynamic=True),
    _p("waveform_file", "", "CSV or .npy file played periodically (trajectory: file); checked when set", dynamic=True),
    _p("duration_s", 0.0, "Stop after this much signal [s], rounded up to whole blocks; 0 streams for ever",
       (0.0, 1.0e7)),
    _p("start_sample", 0, "Sample index of the first block; -1 derives it from the wall clock", (-1, UINT62)),
    _p("realtime", False, "Pace blocks by the wall clock (true) or run as fast as the graph allows (false)"),
    _p("lead_s", 0.25, "Real-time mode: how far ahead of the wall clock blocks are published [s]", (0.0, 60.0)),
    _p("max_lag_s", 0.5, "Real-time mode: a generator that falls this far behind its schedule (a stall) skips "
       "ahead to now + lead_s instead of sending the past; the skip is reported [s]", (0.01, 3600.0)),
    _p("max_blocks_ahead", 512, "Batch mode: blocks in flight ahead of the last measured_position block, "
       "preview included (0: no flow control); half the QoS depth (1000) leaves a slow reader room", (0, 1 << 20),
       dynamic=True),
    _p("wait_for_subscribers", 1, "Do not start before desired_position has this many subscribers", (0, 100)),
    _p("wait_for_topics", ["amplifier_input"], "Do not start before each of these topics has a subscriber, or N "
       "with 'topic:N' (the chain downstream is up; a DAQ driver subscribes amplifier_input)", dynamic=True),
    _p("transition_s", 0.01, "Cross-fade time when the trajectory is changed at run time [s]", (0.0, 10.0),
       dynamic=True),
    _p("frame_id", "", "Axis name put in each header's frame_id (letters, digits, _ / -)", dynamic=True),
)

FEEDFORWARD = (
    _p("mode", "optimal_inverse", "dc_gain | exact_inverse (eq. 6) | optimal_inverse (eq. 8) | iterative (ILC)",
       choices=FEEDFORWARD_MODES, dynamic=True),
    _p("model_file", "table1_voltage", "Model of G: a shipped name (table1_voltage, table2_charge) or a YAML path",
       dynamic=True),
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Sample rate of desired_position [Hz]", _RATE),
    _p("block_size", BLOCK_SIZE, "Samples per internal FFT segment (match the generator's block size)", _BLOCK),
    _p("error_weight_q", 1.0, "Q of eq. 7: weight on the tracking error", (0.0, 1.0e12), dynamic=True),
    _p("input_weight_r", 0.0, "R of eq. 7: weight on the input [(um/V)^2 relative to Q]", (0.0, 1.0e12),
       dynamic=True),
    _p("r_corner_hz", 0.0, "R grows as (1 + (f/r_corner)^(2 r_order)) above this [Hz]; 0 = flat", (0.0, 1.0e7),
       dynamic=True),
    _p("r_order", 2, "Order of R's growth above r_corner_hz", (1, 8), dynamic=True),
    _p("preview_samples", -1, "Anticausal FIR length (look-ahead); -1 = automatic", (-1, 1 << 22), dynamic=True),
    _p("tail_samples", -1, "Causal FIR length; -1 = automatic", (-1, 1 << 22), dynamic=True),
    _p("crossfade_samples", 630, "Cross-fade length when mode, Q or R change at run time [samples]", (1, 1 << 22),
       dynamic=True),
    _p("position_limit_um", 1000.0, "desired_position samples beyond +-this are clamped before the filter (and "
       "counted): a plausible range that keeps one absurd block from poisoning the filter state [um]",
       (1.0e-3, 1.0e6), dynamic=True),
    _p("limit_check_samples", 65536, "Output checked against the hardware side's drive_limits in stretches of "
       "this many samples", (1024, 1 << 24), dynamic=True),
    _p("max_block_samples", 1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    _p("wait_for_subscribers", 1, "Hold the first blocks until amplifier_input has this many subscriptions",
       (0, 100)),
    # ---- iterative mode (piezo_feedforward.learning); the period comes from the trajectory topic
    _p("wave_table_file", "", "iterative: .npy wave table (one period of u [V], sample 0 = index 0 mod P): loaded "
       "at start if it exists, and the learned table is saved to it when learning stops", dynamic=True),
    _p("ilc_learning_enabled", True, "iterative: learn (true) or only replay the table (false)", dynamic=True),
    _p("ilc_learning_gain", 0.7, "iterative: learning gain rho; convergence needs |1 - a| + a d < 1 per harmonic",
       (0.01, 1.99)),
    _p("ilc_max_frequency_hz", 2500.0, "iterative: Q-filter cutoff, no harmonic above is learned [Hz]",
       (0.0, 1.0e6)),
    _p("ilc_resonance_uncertainty", 0.03, "iterative: stated relative uncertainty of the model's resonance and "
       "zero frequencies", (0.0, 0.5)),
    _p("ilc_damping_uncertainty", 1.6, "iterative: stated uncertainty factor (>= 1) of their damping ratios",
       (1.0, 100.0)),
    _p("ilc_gain_uncertainty", 0.1, "iterative: stated relative uncertainty of the DC gain", (0.0, 10.0)),
    _p("ilc_max_uncertainty", 0.8, "iterative: harmonics whose model error bound d reaches this are not learned "
       "from the model (< 1)", (0.0, 0.99)),
    _p("ilc_measured_response", True, "iterative: learn the trajectory's own harmonics the model cannot from the "
       "measured response Y/U"),
    _p("ilc_input_weight_r", 0.0, "iterative: R of the learning operator rho G*/(|G|^2 + R) [(um/V)^2]",
       (0.0, 1.0e12)),
    _p("ilc_r_corner_hz", 0.0, "iterative: that R grows as (1 + (f/corner)^(2 r_order)) above this [Hz]; 0 = flat",
       (0.0, 1.0e7)),
    _p("ilc_periods_per_iteration", 0, "iterative: measured periods averaged per update; 0 = max(2, ceil(0.03 s "
       "x f))", (0, 1 << 20)),
    _p("ilc_settle_s", 0.05, "iterative: measured signal discarded after a new table takes effect [s]",
       (0.0, 60.0)),
    _p("ilc_max_iterations", 30, "iterative: updates before learning stops", (0, 100000)),
    _p("ilc_patience", 3, "iterative: stop after this many updates without improvement", (1, 1000)),
    _p("ilc_min_improvement", 0.03, "iterative: relative error decrease that counts as an improvement", (0.0, 1.0)),
    _p("ilc_limit_margin", 0.9, "iterative: fraction of the drive limits (drive_limits topic) the learned input "
       "may use", (0.05, 1.0)),
    _p("range_um", RANGE_UM, "iterative: operating range for the error statistics [um]", (1.0e-6, 1.0e6),
       dynamic=True),
)

AMPLIFIER = (
    _p("drive_mode", "voltage", "voltage | charge (classic, Fig. 1(a)) | charge_dc_accurate (Fig. 1(b))",
       choices=DRIVE_MODES),
    _p("model_file", "", "Model file whose `amplifier` section gives gain and bandwidth poles; '' picks Table 1 "
       "(voltage) or Table 2 (charge modes)"),
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Expected sample rate of amplifier_input [Hz]", _RATE),
    _p("output_voltage_limit_v", 300.0, "V_lim: largest voltage the amplifier puts across the piezo [V]",
       (1.0, 5000.0)),
    _p("output_current_limit_a", 0.1, "I_lim: largest current into the piezo [A] (slew limit = I_lim / C_L)",
       (1.0e-6, 100.0)),
    _p("load_capacitance_f", 15e-9, "C_L: capacitance of the piezo [F]", (1.0e-12, 1.0e-3)),
    _p("load_resistance_ohm", 10.0e6, "R_L: leakage resistance of eq. 2 [ohm] (charge modes)", (1.0, 1.0e15)),
    _p("time_constant_mismatch", 0.0, "DC-accurate amplifier: C_s R_s / (C_L R_L) - 1 (eq. 4; 0 gives eq. 5)",
       (-0.99, 100.0)),
    _p("input_limit_v", 100.0, "amplifier_input samples beyond +-this are clamped before the amplifier's "
       "dynamics (and counted): ten times a DAQ's +-10 V, a plausible range [V]", (1.0, 1.0e6)),
    _p("max_block_samples", 1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    _p("wait_for_subscribers", 1, "Hold the first blocks until drive has this many subscriptions", (0, 100)),
    _p("stop_ramp_s", 0.05, "Every stop (deactivate, SIGINT/SIGTERM, a dead upstream node; the DAQ driver's faults "
       "too) takes the output from its last value to 0 along a raised cosine this long: about ten periods of the "
       "tube's 212 Hz resonance; longer where the slew limit I_lim / C_L needs it [s]", (0.0, 10.0)),
)

TUBE_SIM = (
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Expected sample rate of drive [Hz]", _RATE),
    _p("truth_model", "", "Model file of the simulated truth; '' uses Table 1 for voltage drive and Table 2 for "
       "charge drive"),
    _p("truth_resonance_shift", 0.0, "Relative shift of the truth's lightly damped mode and zero frequencies",
       (-0.5, 1.0)),
    _p("truth_damping_scale", 1.0, "Factor on the truth's modal damping ratios", (0.01, 100.0)),
    _p("truth_gain_error", 0.0, "Relative error of the truth's DC gain", (-0.9, 10.0)),
    _p("hysteresis_enabled", True, "Simulate the rate-independent hysteresis (false: linear studies)"),
    _p("hysteresis_file", "", "Prandtl-Ishlinskii parameters (YAML); '' uses the shipped calibration"),
    _p("charge_crossover_hz", 0.0, "Charge drive: below this the amplifier sets the piezo's voltage, not its "
       "charge, and the voltage-drive hysteresis returns, low-passed here (1/(2 pi R_L C_L), Fig. 1(b)); the graph "
       "sets it from the amplifier with drive_mode charge_dc_accurate; 0 = charge at every frequency [Hz]",
       (0.0, 1.0e3)),
    _p("sensor_noise_rms", 0.02, "Sensor noise, rms over the full sample-rate bandwidth [um]", (0.0, 10.0)),
    _p("sensor_bandwidth_hz", 0.0, "Extra first-order sensor roll-off [Hz]; 0 = none (Tables 1-2 already include "
       "the sensor)", (0.0, 1.0e7)),
    _p("adc_bits", 16, "ADC resolution [bits]; 0 = no quantisation", (0, 32)),
    _p("adc_full_scale_um", 10.0, "ADC input range is +-this [um]", (1.0e-3, 1.0e6)),
    _p("seed", 1, "Seed of the sensor noise (runs are reproducible)", (0, 2**31 - 1)),
    _p("drive_limit_v", 1000.0, "Voltage drive samples beyond +-this are clamped before the tube model (and "
       "counted): a plausible range [V]", (1.0, 1.0e6)),
    _p("drive_limit_c", 15.0e-6, "Charge drive samples beyond +-this are clamped before the tube model (and "
       "counted): a plausible range [C]", (1.0e-9, 1.0)),
    _p("realtime", False, "Behave like a DAQ with an output FIFO paced by the wall clock"),
    _p("prefill_blocks", 4, "Real-time mode: blocks queued before output starts", (1, 1 << 16)),
    _p("block_size", BLOCK_SIZE, "Real-time mode: samples put out per tick (the DAQ's transfer size)", _BLOCK),
    _p("fifo_blocks", 4096, "Real-time mode: FIFO capacity in blocks of block_size (overflow drops the newest, "
       "reported)", (1, 1 << 20)),
    _p("max_block_samples", 1 << 20, "Larger drive blocks are refused", (1, 1 << 26)),
    _p("wait_for_subscribers", 1, "Hold the first blocks until measured_position has this many subscriptions",
       (0, 100)),
    _p("publish_true_position", False, "Also publish true_position [um]: the simulated tip position before the "
       "sensor's noise, low-pass and ADC, with measured_position's first_sample (the ground truth probe_sim reads "
       "the height at; simulation only, a DAQ driver has no such topic); held like measured_position until "
       "wait_for_subscribers readers are matched"),
)

#: The simulated z signal of a scanning probe (piezo_plant_sim's probe_sim): the height at the tip's true x, y.
PROBE_SIM = (
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Expected sample rate of both true_position streams [Hz]", _RATE),
    _p("x_topic", "/piezo_x/true_position", "True position of the fast (x) axis, a tube_sim's true_position"),
    _p("y_topic", "/piezo_y/true_position", "True position of the slow (y) axis, a tube_sim's true_position"),
    _p("sample", "grating", "grating (square pits or pillars of pitch_um, duty_cycle, depth_nm), steps (terraces "
       "along x: pitch_um wide, depth_nm high) or file (height_map_file)", choices=("grating", "steps", "file")),
    _p("pitch_um", 1.0, "Grating pitch on both axes / terrace width of steps [um]", (1.0e-3, 1.0e4)),
    _p("duty_cycle", 0.5, "Grating: feature side / pitch", (0.01, 0.99)),
    _p("depth_nm", 100.0, "Grating: depth of the pits (height of the pillars); steps: height of each step [nm]",
       (1.0e-3, 1.0e6)),
    _p("feature", "pits", "Grating: pits (below the surface) or pillars (above)", choices=("pits", "pillars")),
    _p("height_map_file", "", "sample file: a .gwy (size and offset from the file) or .npy height map [um]; "
       "checked with sample: file"),
    _p("height_map_size_um", 0.0, "sample file: side of the (square) map [um]; 0 takes the .gwy file's size "
       "(a .npy needs it)", (0.0, 1.0e4)),
    _p("z_noise_rms_nm", 0.0, "White noise of the z sensor, added after the z loop [nm rms]", (0.0, 1.0e5)),
    _p("z_loop_bandwidth_hz", 0.0, "-3 dB bandwidth of the first-order z loop [Hz]; 0 = ideal (off); below "
       "Nyquist", (0.0, 5.0e6)),
    _p("seed", 2, "Seed of the z noise (runs are reproducible)", (0, 2**31 - 1)),
    _p("coupling_x_to_y", 0.0, "Cross-coupling: the tip's y displacement per unit of x displacement (the sample "
       "plane's, which the axes' sensors do not see); 0 = none", (-0.5, 0.5)),
    _p("coupling_y_to_x", 0.0, "Cross-coupling: the tip's x displacement per unit of y displacement; 0 = none",
       (-0.5, 0.5)),
    _p("max_unpaired_samples", 1 << 20, "Samples one axis may hold while it waits for the other; beyond this "
       "the oldest are dropped and reported (their partner never came)", (1, 1 << 26)),
    _p("max_block_samples", 1 << 20, "Larger true_position blocks are refused", (1, 1 << 26)),
    _p("wait_for_subscribers", 1, "Hold the first blocks until topography has this many subscriptions", (0, 100)),
)

MONITOR = (
    _p("range_um", RANGE_UM, "Operating range the percentages refer to (4 um for +-2 um) [um]", (1.0e-6, 1.0e4),
       dynamic=True),
    _p("offset_um", 0.0, "Desired position at which the hysteresis width is measured [um]", (-1.0e3, 1.0e3),
       dynamic=True),
    _p("window_periods", 0, "Periods per report; 0 picks about 0.2 s worth", (0, 100000), dynamic=True),
    _p("window_samples", int(SAMPLE_RATE_HZ), "Window length of an aperiodic trajectory (one second at the "
       "default rate) [samples]", (16, 1 << 30), dynamic=True),
    _p("discard_periods", 2, "Whole periods skipped after the trajectory starts or changes (transient)",
       (0, 100000), dynamic=True),
)

RECORDER = (
    _p("topics", ["desired_position", "amplifier_input", "drive", "measured_position", "tracking"],
       "Topics to record (relative names resolve in the node's namespace)"),
    _p("output", "", "Bag directory to create; '' makes piezo_<date>_<time> in the working directory"),
    _p("storage", "mcap", "Storage plug-in: mcap or sqlite3", choices=("mcap", "sqlite3")),
    _p("chunk_s", 1.0, "Longest time a message waits before it is on disk (MCAP chunk / sqlite3 commit) [s]",
       (0.01, 60.0)),
)

RELAY = (
    _p("wait_for_subscribers", 1, "Hold the first messages until output has this many subscriptions", (0, 100)),
    _p("stamp_output", False, "Put the publish time in each output header, as the graph's nodes do (per-hop "
       "latency)"),
)

#: The live view (piezo_bringup's live_view): the running graph over the Foxglove WebSocket protocol.
LIVE_VIEW = (
    _p("view_host", "127.0.0.1", "Address the WebSocket server binds; anything but loopback (127.0.0.0/8, ::1, "
       "localhost) is logged as a warning: the view has no authentication"),
    _p("view_port", 8765, "TCP port of the WebSocket server (0: any free port, logged and on /diagnostics)",
       (0, 65535)),
    _p("view_http_port", 8080, "TCP port of the HTTP server of the view's own page on view_host "
       "(http://127.0.0.1:8080: live plots of the view's channels, no app needed); 0: no page", (0, 65535)),
    _p("view_allow_control", False, "Let clients get and set the run-time (dynamic) parameters of the nodes of "
       "the view's namespace, named <namespace>/<node>.<parameter> (/piezo/trajectory_generator.amplitude_um), "
       "over the protocol's parameters; each change goes to the node's own set_parameters, which checks it; "
       "refusals are counted on /diagnostics. false: no capability at all. Clients can never publish or call "
       "services"),
    _p("view_control_timeout_s", 5.0, "view_allow_control: how long a client's parameter request waits for a "
       "node's answer (and as long for the values read back); a node silent that long leaves the values as they "
       "were, reported on /diagnostics [s]", (0.1, 60.0)),
    _p("max_points_per_s", 2000.0, "Points per second of signal per series at most (min and max of each bin "
       "of ceil(2 fs / this) samples) [1/s]", (10.0, 1.0e6)),
    _p("queue_blocks", 1024, "Blocks waiting to be encoded and sent at most; when full the oldest is dropped and "
       "counted (dropped_blocks on /diagnostics)", (1, 100000)),
    _p("client_backlog_messages", 256, "Messages queued per client at most; a client that does not read loses "
       "its oldest (the server says when a client's outbox is full: client_outbox_full on /diagnostics)",
       (1, 100000)),
    _p("history_samples", 1 << 18, "Samples of desired_position and drive kept to meet measured_position "
       "(error, hysteresis loop) and the raster's height (image) [samples]", (1024, 1 << 26)),
    _p("image_topic", "/piezo_z/topography", "Height waveform of a raster scan (probe_sim's, or the DAQ driver's) "
       "that the view images, with this namespace's desired_position as the fast axis (run the view in the "
       "fast axis' namespace, /piezo_x); empty: no image. The image appears once the namespace's trajectory "
       "is a raster_fast one"),
    _p("image_lines", 128, "Lines of the raster image: the fast axis generator's raster_lines (the trajectory "
       "message does not carry it; its frame holds these and the flyback lines) [lines]", (2, 4096)),
    _p("image_pixels_per_line", 128, "Pixels per line of the raster image: the generator's "
       "raster_pixels_per_line [pixels]", (2, 4096)),
)

TERMINAL_CONFIGS = ("DEFAULT", "RSE", "NRSE", "DIFF", "PSEUDO_DIFF")
_AMP = {s.name: s for s in AMPLIFIER}

#: The NI-DAQmx driver of piezo_daq (it stands where the amplifier is: its gain and limits repeat the amplifier's).
DAQ_DRIVER = (
    _p("device", "Dev1", "NI-DAQmx device name (NI MAX, or `nidaqmx.system.System.local().devices`)"),
    _p("ao_channel", "ao0", "AO channel(s) to the amplifier's input, one per axis in axis order: 'ao0', 'ao0:1', "
       "'ao0, ao1' (relative to `device`) or full names ('Dev1/ao0')"),
    _p("ai_channel", "ai0", "AI channel(s) from the position sensor, one per axis, in the same notation"),
    _p("ao_range_v", 10.0, "AO range +-this [V]; no sample outside it is ever written (clipped and counted); "
       "published as drive_limits.input_range_v", (0.01, 100.0)),
    _p("ai_range_v", 10.0, "AI range +-this [V] (the card takes its smallest range that holds it)", (0.01, 100.0)),
    _p("ai_terminal_config", "DIFF", "AI terminal configuration of the sensor input", choices=TERMINAL_CONFIGS),
    _p("sample_rate_hz", SAMPLE_RATE_HZ, "Sample rate of the AO/AI clock and of the streams [Hz] (the card makes "
       "its timebase over an integer divisor: the rate it runs is logged and on /diagnostics; see card_rate)",
       (1.0e3, 1.0e7)),
    _p("card_rate", "refuse", "When the card cannot make sample_rate_hz exactly (63000 Hz on a 100 MHz timebase "
       "runs 63011.97 Hz): refuse (configure fails, naming both rates and the nearest exact ones) or follow (the "
       "driver runs at the card's rate and its streams carry it; piezo-launch, the launch file and piezo-experiment "
       "ask the card first and give every node that rate)", choices=("refuse", "follow")),
    _p("block_size", BLOCK_SIZE, "Samples per channel per write and per read (the transfer size)", (16, 1 << 20)),
    _p("prefill_blocks", 4, "Blocks written before the AO task starts; the output FIFO then keeps this many ahead "
       "of the clock", (1, 1024)),
    _p("sensor_gain_um_per_v", 1.0, "Sensor scaling: position = gain * AI volts + offset [um/V] (non-zero)",
       (-1.0e6, 1.0e6)),
    _p("sensor_offset_um", 0.0, "Sensor scaling: position at 0 V [um]", (-1.0e6, 1.0e6)),
    _p("grpc_address", "", "host:port of an NI gRPC Device Server (or a daq_emulator); '' uses the local NI-DAQmx "
       "driver"),
    _p("rpc_timeout_s", 5.0, "gRPC only: deadline of every call that does not wait on the device; calls that wait "
       "(read, write) get their DAQmx timeout plus this [s]", (0.1, 600.0)),
    _p("realtime", True, "true: the card's clock runs on wall time; a block not there when its turn comes is not "
       "written in the past (the output holds one block, counted; a late backlog is dropped). false: "
       "wait for every block; only for a clock paced by the data (daq_emulator --clock paced): a card would "
       "underflow"),
    _p("axis_timeout_s", 1.0, "realtime false: how long a block waits for the other axes before the missing ones "
       "hold their last value (reported) [s]", (1.0e-3, 3600.0)),
    _AMP["drive_mode"],
    _AMP["model_file"],
    _p("amplifier_gain", 0.0, "Static gain of the real amplifier from its input to the drive [V/V, or C/V in charge "
       "modes]; 0 takes the model file's amplifier gain", (0.0, 1.0e6)),
    _AMP["output_voltage_limit_v"],
    _AMP["output_current_limit_a"],
    _AMP["load_capacitance_f"],
    _AMP["stop_ramp_s"],
    _p("max_block_samples", 1 << 20, "Larger input blocks are refused", (1, 1 << 26)),
    _p("wait_for_subscribers", 1, "Hold the first measured blocks until measured_position has this many "
       "subscriptions (each axis)", (0, 100)),
    _p("axes", [], "Namespaces of the axes, in channel order ([/piezo_x, /piezo_y]): one AO and one AI channel "
       "each, in one AO and one AI task; [] = the node's own namespace"),
    _p("height_channel", "", "AI channel of the height (an AFM's z signal), e.g. 'ai2' or 'Dev1/ai2': one more "
       "channel of the AI task, on the same clock and ticks as the sensors, published on height_topic; '' = none"),
    _p("height_gain_um_per_v", 1.0, "Height scaling: height = gain * AI volts + offset [um/V] (non-zero)",
       (-1.0e6, 1.0e6)),
    _p("height_offset_um", 0.0, "Height scaling: height at 0 V [um]", (-1.0e6, 1.0e6)),
    _p("height_range_v", 10.0, "AI range of the height channel +-this [V]; a reading at or beyond it (the "
       "converter at its rail) is reported as height_out_of_range and limited to it", (0.01, 100.0)),
    _p("height_terminal_config", "DIFF", "AI terminal configuration of the height input", choices=TERMINAL_CONFIGS),
    _p("height_topic", "/piezo_z/topography", "Where the height goes (quantity height, um, measured_position's "
       "first_sample): probe_sim's topic, so its readers need no change"),
    _p("height_wait_for_subscribers", 1, "Hold the first height blocks until height_topic has this many "
       "subscriptions", (0, 100)),
)


NODE_PARAMETERS: dict[str, tuple[ParameterSpec, ...]] = {
    "trajectory_generator": GENERATOR,
    "feedforward": FEEDFORWARD,
    "amplifier": AMPLIFIER,
    "tube_sim": TUBE_SIM,
    "probe_sim": PROBE_SIM,
    "tracking_monitor": MONITOR,
    "recorder": RECORDER,
    "relay": RELAY,
    "daq_driver": DAQ_DRIVER,
    "live_view": LIVE_VIEW,
}


def register(node_name: str, table: Iterable[ParameterSpec]) -> None:
    """Add a node's table (packages above this one, such as a DAQ driver, bring their own)."""
    NODE_PARAMETERS[node_name] = tuple(table)


def node_table(node_name: str) -> tuple[ParameterSpec, ...]:
    try:
        return NODE_PARAMETERS[node_name]
    except KeyError:
        raise ValueError(f"no parameter table for node {node_name!r} (known: {sorted(NODE_PARAMETERS)})") from None


def spec(node_name: str, name: str) -> ParameterSpec:
    for s in node_table(node_name):
        if s.name == name:
            return s
    raise ValueError(f"{node_name} has no parameter {name!r}")


def defaults(node_name: str) -> dict:
    """``{name: default}`` of one node (lists copied)."""
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default) for s in node_table(node_name)}


_FRAME_ID = re.compile(r"^[A-Za-z0-9_/\-.]{0,256}$")


def validate(table: Iterable[ParameterSpec] | str, name: str, value) -> str | None:
    """Why ``value`` is not acceptable for parameter ``name``, or None if it is.

    Checks the type (an integer is accepted for a double, as rclpy does), the range, the choices
    and a few values that need a look (file names, frame ids).
    """
    table = node_table(table) if isinstance(table, str) else table
    s = next((p for p in table if p.name == name), None)
    if s is None:
        return f"no parameter {name!r}"
    d = s.default
    if isinstance(d, bool):
        if not isinstance(value, bool):
            return f"{name} must be true or false, got {value!r}"
    elif isinstance(d, int):
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{name} must be an integer, got {value!r}"
    elif isinstance(d, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{name} must be a number, got {value!r}"
        if not math.isfinite(float(value)):
            return f"{name} must be finite, got {value!r}"
    elif isinstance(d, list):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            return f"{name} must be a list of strings, got {value!r}"
    elif not isinstance(value, str):
        return f"{name} must be a string, got {value!r}"
    if s.range is not None and not isinstance(value, (bool, str, list, tuple)):
        lo, hi = s.range
        if not lo <= value <= hi:
            return f"{name} = {value!r} is outside {lo:g} .. {hi:g}"
    if s.choices is not None and value not in s.choices:
        return f"{name} must be one of {list(s.choices)}, got {value!r}"
    if name == "frame_id" and not _FRAME_ID.match(value):
        return f"frame_id {value!r}: use at most 256 letters, digits and _ / - ."
    if name == "waveform_file" and value:
        path = Path(value).expanduser()
        if not path.is_file():
            return f"waveform_file {value!r} does not exist (or is not a file)"
        if path.suffix not in (".npy", ".csv", ".txt"):
            return f"waveform_file {value!r}: expected a .npy or .csv file"
    if name == "wave_table_file" and value:
        path = Path(value).expanduser()
        if path.suffix != ".npy":
            return f"wave_table_file {value!r}: expected a .npy file"
        if not path.parent.is_dir():
            return f"wave_table_file {value!r}: directory {str(path.parent)!r} does not exist"
    return None


def validate_all(table: Iterable[ParameterSpec] | str, values: Mapping) -> list[str]:
    """Reasons against every value of ``values`` (empty if all are acceptable)."""
    reasons = []
    for name, value in values.items():
        why = validate(table, name, value)
        if why:
            reasons.append(why)
    return reasons


def parse_overrides(items: Iterable[str] | None, nodes: Iterable[str] | None = None) -> dict:
    """``node.param:=value`` strings (a command line's ``-p``) to ``{node: {param: value}}``.

    Values are parsed as YAML, as ``ros2 param`` does (``1.0e-4`` a double, ``[a, b]`` a list).

    Parameters
    ----------
    items : iterable of str, optional
        The ``-p`` arguments, in order (a later one wins).
    nodes : iterable of str, optional
        The only node names accepted (a tool that configures only some nodes).

    Raises
    ------
    ValueError
        An item without ``node.param:=``, or of a node outside ``nodes``.

    """
    allowed = None if nodes is None else tuple(nodes)
    expected = ("NODE.PARAM:=VALUE" if allowed is None
                else " or ".join(f"{n}.PARAM:=VALUE" for n in allowed))
    out: dict = {}
    for item in items or ():
        key, sep, value = item.partition(":=")
        node, dot, name = key.partition(".")
        if not sep or not dot or not node or not name or (allowed is not None and node not in allowed):
            raise ValueError(f"bad override {item!r}: expected {expected}")
        out.setdefault(node, {})[name] = yaml.safe_load(value)
    return out


# ------------------------------------------------------------------------ parameter files
def _section_matches(key: str, node_fqn: str) -> str | None:
    """'wildcard', 'node' or None: how a params-file section key applies to a node."""
    key = key if key.startswith("/") else "/" + key
    if key in ("/**", "/*"):
        return "wildcard"
    pattern = "^" + re.escape(key).replace(r"/\*\*", "(/[^/]+)*").replace(r"\*", "[^/]+") + "$"
    return "node" if re.match(pattern, node_fqn) else None


def resolve(node_name: str, namespace: str = "/", params_files: Iterable = (), overrides: Mapping | None = None,
            cli: Mapping | None = None) -> dict:
    """The parameters a node gets, as rclpy resolves them: table defaults, then the files.

    Parameters
    ----------
    node_name, namespace : str
        Name and namespace of the node (``tube_sim``, ``/piezo``).
    params_files : iterable of path
        ROS 2 parameter files in command-line order.
    overrides : mapping, optional
        Values applied last, like a node-qualified file given after the others (what the launcher
        and the launch file pass for each node).
    cli : mapping, optional
        ``-p name:=value`` values: a wildcard, after the files' wildcards.

    Keys a node does not declare are ignored, as the node ignores them.

    """
    table = node_table(node_name)
    names = {s.name for s in table}
    fqn = (namespace.rstrip("/") + "/" + node_name) if namespace.strip("/") else "/" + node_name
    wildcard: dict = {}
    specific: dict = {}
    for path in params_files:
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"parameter file {path}: expected a mapping of node sections")
        for key, section in data.items():
            how = _section_matches(str(key), fqn)
            if how is None:
                continue
            body = (section or {}).get("ros__parameters", {}) or {}
            (wildcard if how == "wildcard" else specific).update(body)
    wildcard.update(cli or {})
    values = defaults(node_name)
    for source in (wildcard, specific, overrides or {}):
        values.update({k: v for k, v in source.items() if k in names})
    return values
