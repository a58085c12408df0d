"""Per-tick bookkeeping of the graph's messages, without rclpy.

Used by the nodes (:class:`TickInputs`), by the launcher's run logger and by the bag reader
(:class:`RowAssembler`), so a recorded bag and a live run become the same rows as
``tractor-hosm simulate``. Messages are only accessed by attribute (``msg.header.stamp.sec``,
``msg.twist.linear.y``, ``msg.data``), so rclpy messages and ``rosbags``-decoded ones both work.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .core.simulate import COLUMNS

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
RUN_CONFIG = 'controller/config'                  # String: the run's configuration (YAML)
ENGAGED = 'controller/engaged'                    # Bool (latched): corrections applied
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

TWIST, ACCEL, FLOAT64 = ('geometry_msgs/msg/TwistStamped', 'geometry_msgs/msg/AccelStamped',
                         'std_msgs/msg/Float64')
# Type of every topic the graph publishes (the recorder subscribes before publishers exist).
TOPIC_TYPES: dict[str, str] = {
    CLOCK: 'rosgraph_msgs/msg/Clock',
    TRACTOR_TWIST: TWIST, IMPLEMENT_TWIST: TWIST, HITCH_ANGLE: FLOAT64,
    ODOM: 'nav_msgs/msg/Odometry', DELTA_TRUE: ACCEL,
    STEER_WHEEL: FLOAT64, ROAD_WHEEL: FLOAT64,
    REFERENCE_TWIST: TWIST, REFERENCE_ACCEL: ACCEL,
    ESTIMATE_CHI1: TWIST, ESTIMATE_CHI2: ACCEL,
    AFS_ANGLE_CMD: FLOAT64, RTV_MOMENT_CMD: FLOAT64, AFS_FORCE: FLOAT64,
    TRACKING_ERROR: TWIST, NOMINAL_RATE: ACCEL,
    RUN_CONFIG: 'std_msgs/msg/String', ENGAGED: 'std_msgs/msg/Bool',
}


def seconds_of(stamp: Any) -> float:
    return float(stamp.sec + stamp.nanosec * 1e-9)


def tick_index(stamp: Any, period_s: float) -> int:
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


# Topics that make a row, by how they are keyed.
ROW_STAMPED = (TRACTOR_TWIST, IMPLEMENT_TWIST, REFERENCE_TWIST, DELTA_TRUE, ODOM,
               ESTIMATE_CHI1, ESTIMATE_CHI2)
ROW_ORDERED = (STEER_WHEEL, ROAD_WHEEL, AFS_ANGLE_CMD, HITCH_ANGLE, AFS_FORCE, RTV_MOMENT_CMD)
# Without these there is no row at all; the others become NaN (χ: 0, as offline without an
# estimator) when a run or bag does not carry them (a real tractor has no ground truth).
ROW_REQUIRED = (TRACTOR_TWIST, REFERENCE_TWIST, ROAD_WHEEL)


class RowAssembler:
    """Turns the graph's messages into the rows of :data:`core.simulate.COLUMNS`.

    Parameters
    ----------
    period_s
        Control period ``h`` (ticks are stamped ``k h``).
    topics
        The row topics that are present; a row is emitted once every one of them has its
        message for the tick.
    """

    def __init__(self, period_s: float, topics: tuple[str, ...]) -> None:
        self.h = period_s
        self.present = set(topics)
        stamped = tuple(t for t in ROW_STAMPED if t in self.present)
        ordered = tuple(t for t in ROW_ORDERED if t in self.present)
        self.inputs = TickInputs(period_s, stamped, ordered)
        self.rows: list[tuple[float, ...]] = []

    def put(self, topic: str, msg: Any) -> None:
        """Add one message (ignored unless its topic is a present row topic)."""
        if topic not in self.present:
            return
        if topic in ROW_ORDERED:
            self.inputs.put_ordered(topic, msg.data)
        else:
            self.inputs.put_stamped(topic, msg)
        self._collect()

    def _opt(self, topic: str, k: int, default: float = math.nan) -> Any:
        return self.inputs.get(topic, k) if topic in self.present else default

    def _collect(self) -> None:
        k = len(self.rows)
        nan = math.nan
        while self.inputs.has(k):
            g = self._opt
            x = g(TRACTOR_TWIST, k).twist
            ref = g(REFERENCE_TWIST, k).twist
            imp_z = g(IMPLEMENT_TWIST, k).twist.angular.z if IMPLEMENT_TWIST in self.present \
                else nan
            if DELTA_TRUE in self.present:
                truth = g(DELTA_TRUE, k).accel
                d_y, d_z = truth.linear.y, truth.angular.z
            else:
                d_y = d_z = nan
            if ODOM in self.present:
                pose = g(ODOM, k).pose.pose
                px, py = pose.position.x, pose.position.y
                heading = 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)
            else:
                px = py = heading = nan
            c1 = g(ESTIMATE_CHI1, k).twist if ESTIMATE_CHI1 in self.present else None
            c2 = g(ESTIMATE_CHI2, k).accel if ESTIMATE_CHI2 in self.present else None
            chi = (c1.linear.y if c1 else 0.0, c2.linear.y if c2 else 0.0,
                   c1.angular.z if c1 else 0.0, c2.angular.z if c2 else 0.0)
            self.rows.append((
                k * self.h, g(STEER_WHEEL, k), g(ROAD_WHEEL, k), g(AFS_ANGLE_CMD, k, 0.0),
                x.linear.y, x.angular.z, imp_z, g(HITCH_ANGLE, k), ref.linear.y,
                ref.angular.z, g(AFS_FORCE, k, 0.0), g(RTV_MOMENT_CMD, k, 0.0), *chi,
                d_y, d_z, px, py, heading))
            self.inputs.drop_before(k + 1)
            k += 1

    def missing(self) -> list[str]:
        """Topics the next (incomplete) row is waiting for."""
        return self.inputs.missing(len(self.rows))

    def columns(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        return {name: data[:, j] for j, name in enumerate(COLUMNS)}
