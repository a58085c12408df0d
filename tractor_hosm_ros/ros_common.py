"""What every node shares: topic names, QoS, message conversions, parameters, ``main()``.

Nodes are thin adapters over the core: they declare parameters (the core records' metadata
becomes the descriptors), build the core stage they own, and convert messages with the helpers
here. Topic names are relative, so a namespace or ``--ros-args -r`` remaps them.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import AccelStamped, TwistStamped
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from .core.errors import ConfigError, TractorHosmError
from .core.params import Config, from_mapping, parameter_specs, unflatten

# --- topics (relative names; remap with --ros-args -r old:=new) ---------------------------
TRACTOR_TWIST = 'tractor/twist'                   # TwistStamped: v_x, v_y, yaw rate
IMPLEMENT_TWIST = 'implement/twist'               # TwistStamped: implement v_x, v_y, yaw rate
HITCH_ANGLE = 'hitch_angle'                       # Float64, rad
ODOM = 'odom'                                     # nav_msgs/Odometry, field frame
DELTA_TRUE = 'ground_truth/delta'                 # AccelStamped: δ_y (linear.y), δ_z (angular.z)
STEER_WHEEL = 'driver/steering_wheel_angle'       # Float64, rad
ROAD_WHEEL = 'driver/road_wheel_angle'            # Float64, rad (δ_d)
REFERENCE_TWIST = 'reference/twist'               # TwistStamped: v_y,ref, yaw rate ref
REFERENCE_ACCEL = 'reference/accel'               # AccelStamped: ṙ
ESTIMATE_CHI1 = 'estimator/chi1'                  # TwistStamped: χ₁ (≈ e) per channel
ESTIMATE_CHI2 = 'estimator/chi2'                  # AccelStamped: χ₂ (≈ δ) per channel
AFS_ANGLE_CMD = 'afs/steer_angle_cmd'             # Float64, rad (δ_c)
RTV_MOMENT_CMD = 'rtv/yaw_moment_cmd'             # Float64, N m (M_z)
AFS_FORCE = 'afs/lateral_force'                   # Float64, N (applied Δ_f)
TRACKING_ERROR = 'controller/tracking_error'      # TwistStamped: e_y (linear.y), e_z (angular.z)
NOMINAL_RATE = 'controller/nominal_error_rate'    # AccelStamped: ν for the estimator
CLOCK = '/clock'

# Everything a tick needs is reliable and kept: a lost message would stall lockstep or, on a
# vehicle, silently drop a command. Transient-local lets a subscriber that matches late still
# receive what was published before discovery completed (startup of a lockstep run).
TICK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Visualisation only: may drop.
VIS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.BEST_EFFORT)

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2


# --- conversions --------------------------------------------------------------------------


def stamp_of(t_s: float) -> TimeMsg:
    """Stamp for simulated time ``t_s`` (nanosecond resolution, rounded)."""
    ns = int(round(t_s * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds_of(stamp: TimeMsg) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def twist(t_s: float, v_x: float, v_y: float, yaw_rate: float,
          frame_id: str = '') -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = stamp_of(t_s)
    msg.header.frame_id = frame_id
    msg.twist.linear.x = v_x
    msg.twist.linear.y = v_y
    msg.twist.angular.z = yaw_rate
    return msg


def accel(t_s: float, a_y: float, a_z: float) -> AccelStamped:
    msg = AccelStamped()
    msg.header.stamp = stamp_of(t_s)
    msg.accel.linear.y = a_y
    msg.accel.angular.z = a_z
    return msg


def float64(value: float) -> Float64:
    return Float64(data=float(value))


# --- parameters ---------------------------------------------------------------------------


def _descriptor(name: str, meta: dict[str, Any]) -> ParameterDescriptor:
    unit = meta.get('unit') or ''
    text = meta.get('doc', '')
    if unit:
        text += f' [{unit}]'
    if meta.get('source'):
        text += f' ({meta["source"]})'
    desc = ParameterDescriptor(name=name, description=text, read_only=True)
    if 'choices' in meta:
        desc.additional_constraints = 'one of: ' + ', '.join(meta['choices'])
    elif 'lo' in meta:
        lo = meta['lo'] if meta['lo'] is not None else -sys.float_info.max
        hi = meta['hi'] if meta['hi'] is not None else sys.float_info.max
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                        to_value=float(hi), step=0.0)]
        if meta.get('lo_open'):
            desc.additional_constraints = f'> {lo:g}'
    return desc


def declare_config(node: Node) -> Config:
    """Declare every core parameter on ``node`` (read-only, with ranges) and build Config.

    Raises
    ------
    ConfigError
        Naming the parameter, if a value is of the wrong type, out of range or inconsistent.
    """
    values: dict[str, Any] = {}
    for name, default, meta in parameter_specs():
        try:
            param = node.declare_parameter(name, default, _descriptor(name, meta))
        except Exception as err:  # rclpy raises several exception types here
            raise ConfigError(f'parameter {name}: {err}') from err
        values[name] = param.value
    return from_mapping(Config, unflatten(values))


def declare_options(node: Node, options: dict[str, tuple[Any, str]]) -> dict[str, Any]:
    """Declare node-specific runtime options ``{name: (default, description)}``."""
    out = {}
    for name, (default, text) in options.items():
        try:
            out[name] = node.declare_parameter(
                name, default, ParameterDescriptor(name=name, description=text,
                                                   read_only=True)).value
        except Exception as err:
            raise ConfigError(f'parameter {name}: {err}') from err
    return out


def require(condition: bool, name: str, message: str) -> None:
    """Refuse to start with a message naming parameter ``name``."""
    if not condition:
        raise ConfigError(f'parameter {name}: {message}')


# --- main ---------------------------------------------------------------------------------


def run(node_factory: Callable[[], Node], name: str, args: list[str] | None = None) -> int:
    """Jazzy ``main()``: init, build, spin, and exit non-zero on a core error."""
    if args is None:
        args = sys.argv
    if any(a in ('-h', '--help') for a in args[1:]) and '--ros-args' not in args:
        print(f'usage: {name} [--ros-args --params-file FILE -p NAME:=VALUE -r FROM:=TO]\n\n'
              f'{node_factory.__doc__ or ""}'.rstrip())
        return EXIT_OK
    rclpy.init(args=args)
    node: Node | None = None
    code = EXIT_OK
    try:
        node = node_factory()
        rclpy.spin(node)
        code = getattr(node, 'exit_code', EXIT_OK)
    except Finished as done:
        code = done.code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = getattr(node, 'exit_code', EXIT_OK) if node is not None else EXIT_OK
    except ConfigError as err:
        print(f'[{name}] error: refusing to start: {err}', file=sys.stderr, flush=True)
        code = EXIT_CONFIG
    except TractorHosmError as err:
        print(f'[{name}] error: {err}', file=sys.stderr, flush=True)
        code = EXIT_FAILED
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class Finished(Exception):
    """Raised inside a callback to end the spin with exit status ``code``."""

    def __init__(self, code: int = EXIT_OK) -> None:
        super().__init__(code)
        self.code = code


def tick_index(stamp: TimeMsg, period_s: float) -> int:
    """Tick number ``k`` of a message stamped ``t_k = k h``."""
    return int(round(seconds_of(stamp) / period_s))


class TickInputs:
    """Per-tick input buffer: stamped channels keyed by tick, unstamped ones by arrival order.

    Float64 topics carry no stamp; in a run every publisher sends exactly one message per
    tick, in tick order, over a reliable channel, so the n-th message belongs to tick n.
    """

    def __init__(self, period_s: float, stamped: tuple[str, ...], ordered: tuple[str, ...],
                 first_tick: dict[str, int] | None = None) -> None:
        self.period_s = period_s
        self._data: dict[str, dict[int, Any]] = {n: {} for n in stamped + ordered}
        self._next: dict[str, int] = {n: (first_tick or {}).get(n, 0) for n in ordered}
        self.first_seen: dict[str, int] = {}  # first tick seen per channel (diagnostics)

    def put_stamped(self, name: str, msg: Any) -> int:
        k = tick_index(msg.header.stamp, self.period_s)
        self.first_seen.setdefault(name, k)
        self._data[name][k] = msg
        return k

    def put_ordered(self, name: str, value: Any) -> int:
        k = self._next[name]
        self._data[name][k] = value
        self._next[name] = k + 1
        return k

    def has(self, k: int, names: tuple[str, ...] | None = None) -> bool:
        return all(k in self._data[n] for n in (names or tuple(self._data)))

    def missing(self, k: int) -> list[str]:
        return [n for n, d in self._data.items() if k not in d]

    def get(self, name: str, k: int) -> Any:
        return self._data[name][k]

    def drop_before(self, k: int) -> None:
        for d in self._data.values():
            for old in [j for j in d if j < k]:
                del d[old]
