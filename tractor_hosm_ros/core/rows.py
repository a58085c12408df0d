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

from .simulate import COLUMNS
from .topics import (
    AFS_ANGLE_CMD,
    AFS_FORCE,
    DELTA_TRUE,
    ESTIMATE_CHI1,
    ESTIMATE_CHI2,
    ESTIMATE_STATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    ODOM,
    REFERENCE_TWIST,
    ROAD_WHEEL,
    RTV_MOMENT_CMD,
    STEER_WHEEL,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    TRUE_ACTUATORS,
    TRUE_CONDITIONS,
    TRUE_HITCH,
    TRUE_IMPLEMENT,
    TRUE_REFERENCE,
    TRUE_ROAD_WHEEL,
)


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

    def __init__(
        self,
        period_s: float,
        stamped: tuple[str, ...],
        ordered: tuple[str, ...],
        first_tick: dict[str, int] | None = None,
    ) -> None:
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
ROW_STAMPED = (
    TRACTOR_TWIST,
    TRACTOR_ACCEL,
    IMPLEMENT_TWIST,
    REFERENCE_TWIST,
    DELTA_TRUE,
    ODOM,
    ESTIMATE_CHI1,
    ESTIMATE_CHI2,
    TRUE_IMPLEMENT,
    TRUE_ACTUATORS,
    TRUE_CONDITIONS,
    TRUE_REFERENCE,
    ESTIMATE_STATE,
)
ROW_ORDERED = (
    STEER_WHEEL,
    ROAD_WHEEL,
    TRUE_ROAD_WHEEL,
    AFS_ANGLE_CMD,
    HITCH_ANGLE,
    TRUE_HITCH,
    AFS_FORCE,
    RTV_MOMENT_CMD,
)
# Without these there is no row at all; the others become NaN (χ: 0, as offline without an
# estimator) when a run or bag does not carry them. A tractor's own recording has no ground
# truth: its true columns are then its measurements.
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

    def _collect(self) -> None:
        k = len(self.rows)
        while self.inputs.has(k):
            self.rows.append(self._row(k))
            self.inputs.drop_before(k + 1)
            k += 1

    def _row(self, k: int) -> tuple[float, ...]:
        nan = math.nan
        have = self.present

        def get(topic: str, default: Any = None) -> Any:
            return self.inputs.get(topic, k) if topic in have else default

        meas = get(TRACTOR_TWIST).twist
        ref = get(REFERENCE_TWIST).twist
        odom = get(ODOM)
        true_twist = odom.twist.twist if odom is not None else meas
        if odom is not None:
            pose = odom.pose.pose
            px, py = pose.position.x, pose.position.y
            heading = 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)
        else:
            px = py = heading = nan
        imp = get(IMPLEMENT_TWIST)
        imp_meas_z = imp.twist.angular.z if imp is not None else nan
        true_imp = get(TRUE_IMPLEMENT)
        imp_z = true_imp.twist.angular.z if true_imp is not None else imp_meas_z
        hitch_meas = get(HITCH_ANGLE, nan)
        hitch = get(TRUE_HITCH, hitch_meas)
        dd_meas = get(ROAD_WHEEL)
        dd = get(TRUE_ROAD_WHEEL, dd_meas)
        truth = get(DELTA_TRUE)
        d_y, d_z = (
            (truth.accel.linear.y, truth.accel.angular.z) if truth is not None else (nan, nan)
        )
        c1, c2 = get(ESTIMATE_CHI1), get(ESTIMATE_CHI2)
        chi = (
            c1.twist.linear.y if c1 else 0.0,
            c2.accel.linear.y if c2 else 0.0,
            c1.twist.angular.z if c1 else 0.0,
            c2.accel.angular.z if c2 else 0.0,
        )
        delta_c = get(AFS_ANGLE_CMD, 0.0)
        moment = get(RTV_MOMENT_CMD, 0.0)
        accel = get(TRACTOR_ACCEL)
        a_y_meas = accel.accel.linear.y if accel is not None else nan
        act = get(TRUE_ACTUATORS)
        applied = (act.vector.x, act.vector.z) if act is not None else (delta_c, moment)
        cond = get(TRUE_CONDITIONS)
        slope, mu, a_y = (
            (cond.vector.x, cond.vector.y, cond.vector.z)
            if cond is not None
            else (0.0, 1.0, a_y_meas)
        )
        r_true = get(TRUE_REFERENCE)
        ref_true = (
            (r_true.twist.linear.y, r_true.twist.angular.z)
            if r_true is not None
            else (ref.linear.y, ref.angular.z)
        )
        est = get(ESTIMATE_STATE)
        v_y_est = est.twist.linear.y if est is not None else meas.linear.y
        return (
            k * self.h,
            get(STEER_WHEEL, nan),
            dd,
            delta_c,
            true_twist.linear.y,
            true_twist.angular.z,
            imp_z,
            hitch,
            ref.linear.y,
            ref.angular.z,
            get(AFS_FORCE, 0.0),
            moment,
            *chi,
            d_y,
            d_z,
            px,
            py,
            heading,
            true_twist.linear.x,
            meas.linear.x,
            meas.linear.y,
            meas.angular.z,
            imp_meas_z,
            hitch_meas,
            dd_meas,
            a_y_meas,
            applied[0],
            applied[1],
            slope,
            mu,
            a_y,
            ref_true[0],
            ref_true[1],
            v_y_est,
            v_y_est - true_twist.linear.y,
        )

    def missing(self) -> list[str]:
        """Topics the next (incomplete) row is waiting for."""
        return self.inputs.missing(len(self.rows))

    def columns(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        return {name: data[:, j] for j, name in enumerate(COLUMNS)}
