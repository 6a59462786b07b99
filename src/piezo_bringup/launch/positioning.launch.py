"""Launch the positioning graph on a ROS 2 install (``ros2 launch piezo_bringup positioning.launch.py``).

The nodes and their parameters come from :func:`piezo_bringup.graph.positioning_graph`, the same
description ``piezo-launch`` uses where launch_ros is not available. It behaves like a driver stack:

- the managed nodes (amplifier, tube_sim, or a DAQ driver) are configured once at start and
  activated once, after that first configure: a later ``ros2 lifecycle set ... deactivate`` stays;
  a refused configure is logged and the node is left unconfigured;
- if any node exits on its own, the whole launch shuts down (once; Ctrl-C exits 0);
- a second launch in the same namespace refuses to start: it checks the namespace first (this
  machine's node claims, then DDS discovery) and ends with one error line and a non-zero status.

Arguments: ``namespace`` (/piezo), ``params_file`` (your parameters file, given after the shipped
config/params.yaml: its node-specific sections win over it), ``drive_mode`` (voltage | charge | charge_dc_accurate),
``feedforward_mode`` (dc_gain | exact_inverse | optimal_inverse | iterative), ``hardware`` (sim:
our amplifier and tube_sim; external: your DAQ driver, started separately; daq: piezo_daq's
driver, at the shipped config/daq.yaml's 62500 S/s, a rate the card makes exactly; with the
driver's ``card_rate: follow`` the card is asked first and every node runs the rate it makes),
``realtime`` (true: every node paced by the wall clock; false: batch, as fast as the graph goes),
``record`` (true adds the rosbag2 recorder), ``view`` (true adds the live view: the graph over the
Foxglove WebSocket protocol on ws://127.0.0.1:8765, for the Foxglove app or Lichtblick, and our own page
on http://127.0.0.1:8080), ``nodes``
(only these nodes of the graph, comma separated: the others run on another host, launched there
with the same arguments; README "Two machines").

Example::

    ros2 launch piezo_bringup positioning.launch.py drive_mode:=charge_dc_accurate \\
        feedforward_mode:=optimal_inverse \\
        params_file:=$(ros2 pkg prefix piezo_bringup)/share/piezo_bringup/config/paper.yaml
"""

import asyncio
import atexit
import os
import shutil
import tempfile

import launch
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.ros_adapters import get_ros_node
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from piezo_bringup.card_clock import follow_card_rate
from piezo_bringup.graph import (
    DEFAULT_NAMESPACE,
    DRIVE_MODES,
    FEEDFORWARD_MODES,
    HARDWARE,
    hardware_params_files,
    positioning_graph,
    spec_values,
    write_params_file,
)
from piezo_bringup.hosts import PROFILE_ENVS, with_profile
from piezo_bringup.processes import remove_stale_temp_dirs
from piezo_waveform.claim import held_claims
from piezo_waveform.ros_glue import NAMESPACE_CHECKED_ENV, find_running

TRUE = ("1", "true", "yes", "on")
LAUNCH_TMP_PREFIX = "piezo_launch_"
_SHUTDOWN = object()


def _lifecycle_actions(node):
    """The node, then its bring-up: configure once, activate once if that configure succeeded."""
    return [node, OpaqueFunction(function=_start_bring_up, args=[node])]


def _start_bring_up(context, node):
    """Drive configure -> activate from a coroutine on launch's own event loop.

    Not with launch_ros ChangeState events: launch_ros 0.26 serves each of them in a worker thread
    that polls Client.wait_for_service, and a Ctrl-C during start-up destroys that client under the
    thread (launch then exits 1 with 'cannot use Destroyable because destruction was requested').
    Not with an OnStateTransition(goal_state='inactive') handler either: it fires again after a
    user's deactivate and re-activates the node. Here every use of a client happens on the launch
    loop after checking context.is_shutdown, and activation is the second and last step of this one
    coroutine: a later manual deactivate, cleanup or configure is left alone.
    """
    ros_node = get_ros_node(context)
    name = node.node_name  # expanded: the LifecycleNode action has executed already
    get_state = ros_node.create_client(GetState, f"{name}/get_state")
    change_state = ros_node.create_client(ChangeState, f"{name}/change_state")
    logger = launch.logging.get_logger("launch.lifecycle")
    loop = context.asyncio_loop

    async def call(client, request, timeout=None):
        """The response, None on timeout, or _SHUTDOWN; never touches the client after shutdown."""
        while True:
            if context.is_shutdown:
                return _SHUTDOWN
            if client.service_is_ready():
                break
            await asyncio.sleep(0.1)
        future = client.call_async(request)
        deadline = None if timeout is None else loop.time() + timeout
        while not future.done():
            if context.is_shutdown:
                return _SHUTDOWN
            if deadline is not None and loop.time() > deadline:
                client.remove_pending_request(future)
                return None
            await asyncio.sleep(0.05)
        return future.result()

    def own_process_gone() -> bool:
        # Only ever talk to the node this launch started: if its process is gone (it refused to
        # start, or died), a node of the same name elsewhere must not be configured in its place.
        details = getattr(node, "process_details", None)
        pid = details.get("pid") if details else None
        return pid is not None and not _alive(pid)

    async def bring_up():
        # get_state is safe to repeat: retry until the live node answers (the endpoint of a node that
        # died within the DDS lease time looks ready but never replies).
        while True:
            if own_process_gone():
                return
            state = await call(get_state, GetState.Request(), timeout=1.0)
            if state is _SHUTDOWN:
                return
            if state is not None:
                break
        if state.current_state.id != State.PRIMARY_STATE_UNCONFIGURED:
            logger.warning(f"{name} is already '{state.current_state.label}': not configuring it")
            return
        for transition_id, label in ((Transition.TRANSITION_CONFIGURE, "configure"),
                                     (Transition.TRANSITION_ACTIVATE, "activate")):
            if own_process_gone():
                return
            result = await call(change_state, ChangeState.Request(transition=Transition(id=transition_id)))
            if result is _SHUTDOWN:
                return
            if not result.success:
                logger.error(f"{name}: transition '{label}' refused (see the node's log); leaving the node as it is")
                return

    context.add_completion_future(loop.create_task(bring_up()))


def _shutdown_on_first_exit():
    """OnProcessExit callback: the first node that exits on its own shuts the launch down.

    Exits while the launch is already shutting down (Ctrl-C, or the Shutdown this emitted) emit
    nothing: a second Shutdown would make launch_ros shut its ROS adapter down twice ('Cannot
    shutdown a ROS adapter that is not running', exit 1).
    """
    emitted = False

    def on_exit(event, context):
        nonlocal emitted
        if emitted or context.is_shutdown:
            return None
        emitted = True
        return Shutdown(reason=f"{event.process_name} exited with code {event.returncode}")

    return on_exit


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _refuse_if_running(context, namespace: str, names) -> None:
    """Refuse to start over a graph that runs in the namespace (this machine's claims, then DDS)."""
    ns = namespace.rstrip("/")
    ros_context = get_ros_node(context).context
    domain = ros_context.get_domain_id()
    running = sorted(held_claims(domain, [f"{ns}/{n}" for n in names]))
    if not running:
        running = find_running(ros_context, names, namespace, wait_s=1.5)
    if running:
        # An exception is how a launch file ends ros2 launch with a non-zero status and one line.
        raise RuntimeError(f"a positioning graph already runs in {namespace} (ROS_DOMAIN_ID={domain}): "
                           f"{', '.join(running)}. Stop it first, change it with `ros2 param set "
                           f"{running[0]} ...`, or use namespace:=/other")


def _setup(context):
    namespace = "/" + LaunchConfiguration("namespace").perform(context).strip("/")
    user_file = LaunchConfiguration("params_file").perform(context)
    shipped = os.path.join(get_package_share_directory("piezo_bringup"), "config", "params.yaml")
    drive_mode = LaunchConfiguration("drive_mode").perform(context)
    feedforward_mode = LaunchConfiguration("feedforward_mode").perform(context)
    hardware = LaunchConfiguration("hardware").perform(context)
    realtime = LaunchConfiguration("realtime").perform(context).lower() in TRUE
    record = LaunchConfiguration("record").perform(context).lower() in TRUE
    view = LaunchConfiguration("view").perform(context).lower() in TRUE
    # The shipped defaults (with hardware:=daq also config/daq.yaml: a rate the card makes exactly), then
    # the user's file (its node-specific sections win over them).
    defaults = [shipped] + [os.path.join(os.path.dirname(shipped), f.name) for f in hardware_params_files(hardware)]
    files = defaults + ([user_file] if user_file and os.path.abspath(user_file) not in defaults else [])

    def graph(rate_overrides):
        # The counts follow the values these files set (a recorder's topics), and their sections are
        # checked: a misspelled node or parameter ends the launch with the valid names.
        return positioning_graph(drive_mode, feedforward_mode, rate_overrides, with_recorder=record,
                                 hardware=hardware, realtime=realtime, params_files=files, namespace=namespace,
                                 with_view=view)

    specs = graph({})
    only = [n.strip() for n in LaunchConfiguration("nodes").perform(context).split(",") if n.strip()]
    # The waits (readers per topic) stay those of the whole graph: the other host's nodes count.
    unknown = sorted(set(only) - {s.name for s in specs})
    if unknown:
        raise RuntimeError(f"nodes: {unknown} not in this graph (its nodes: {[s.name for s in specs]})")
    only = only or [s.name for s in specs]
    driver = next((s for s in specs if s.executable == "daq_driver" and s.name in only), None)
    if driver is not None:
        # daq_driver card_rate: follow: ask the card which rate it makes, and run every node at it.
        rate_overrides, note = follow_card_rate(spec_values(driver, files, namespace))
        if rate_overrides:
            launch.logging.get_logger("launch").warning(note)
            specs = graph(rate_overrides)
    specs = [s for s in specs if s.name in only]
    _refuse_if_running(context, namespace, [s.name for s in specs])
    # The per-node files go when this launch process exits (after its nodes: a node still starting
    # during a Ctrl-C must find its file); those of a launch that was killed go at the next start.
    remove_stale_temp_dirs(prefix=LAUNCH_TMP_PREFIX)
    own = tempfile.mkdtemp(prefix=f"{LAUNCH_TMP_PREFIX}{os.getpid()}_")
    atexit.register(shutil.rmtree, own, True)
    # The shipped Fast DDS profile (README "Two machines"), unless the environment names one.
    profile = {k: v for k, v in with_profile(dict(os.environ)).items() if k in PROFILE_ENVS}
    actions = []
    for spec in specs:
        node_files = list(files)
        if spec.parameters:
            # Node-qualified, after the user's file: the graph's own values (counts, modes) win over
            # wildcard and /**/name sections, as a launch argument should.
            node_files.append(str(write_params_file(os.path.join(own, f"{spec.name}.yaml"), namespace, [spec])))
        kwargs = dict(package=spec.package, executable=spec.executable, name=spec.name, namespace=namespace,
                      parameters=node_files, output="screen",
                      # Checked just now: the nodes skip their own second of DDS discovery (each still
                      # claims its name on this machine).
                      additional_env={NAMESPACE_CHECKED_ENV: "1", **profile})
        if spec.lifecycle:
            actions += _lifecycle_actions(LifecycleNode(**kwargs))
        else:
            actions.append(Node(**kwargs))
    actions.append(RegisterEventHandler(OnProcessExit(on_exit=_shutdown_on_first_exit())))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value=DEFAULT_NAMESPACE, description="Namespace of the axis"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="Your ROS 2 parameters file, applied after the shipped config/params.yaml "
                                          "(e.g. the shipped config/paper.yaml)"),
        DeclareLaunchArgument("drive_mode", default_value="voltage", choices=list(DRIVE_MODES),
                              description="Amplifier drive mode"),
        DeclareLaunchArgument("feedforward_mode", default_value="dc_gain", choices=list(FEEDFORWARD_MODES),
                              description="Feedforward mode"),
        DeclareLaunchArgument("hardware", default_value="sim", choices=list(HARDWARE),
                              description="sim: our amplifier and tube_sim; external: your DAQ driver; daq: piezo_daq"),
        DeclareLaunchArgument("realtime", default_value="true", description="Pace every node by the wall clock"),
        DeclareLaunchArgument("record", default_value="false", description="Also start the rosbag2 recorder"),
        DeclareLaunchArgument("view", default_value="false",
                              description="Also start the live view (Foxglove WebSocket, ws://127.0.0.1:8765; "
                                          "its page on http://127.0.0.1:8080)"),
        DeclareLaunchArgument("nodes", default_value="",
                              description="Only these nodes, comma separated (the others run on another host)"),
        OpaqueFunction(function=_setup),
    ])
