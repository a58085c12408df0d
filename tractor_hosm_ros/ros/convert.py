"""Messages to and from numbers: stamps, twists, accelerations, floats (SI, REP 103).

The fill functions write into ``msg`` when given: a node keeps one message per topic and
refills it every tick (rclpy serialises on publish, so the object is free again at once);
building a stamped message costs several times more than filling one.
"""

from __future__ import annotations

import importlib
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import AccelStamped, TwistStamped
from std_msgs.msg import Float64


def stamp_of(t_s: float) -> TimeMsg:
    """Stamp for simulated time ``t_s`` (nanosecond resolution, rounded)."""
    return set_stamp(TimeMsg(), t_s)


def set_stamp(stamp: TimeMsg, t_s: float) -> TimeMsg:
    """Write simulated time ``t_s`` into ``stamp`` (nanosecond resolution, rounded)."""
    ns = int(round(t_s * 1e9))
    stamp.sec = ns // 1_000_000_000
    stamp.nanosec = ns % 1_000_000_000
    return stamp


def twist(
    t_s: float,
    v_x: float,
    v_y: float,
    yaw_rate: float,
    frame_id: str = '',
    msg: TwistStamped | None = None,
) -> TwistStamped:
    if msg is None:
        msg = TwistStamped()
        msg.header.frame_id = frame_id
    set_stamp(msg.header.stamp, t_s)
    msg.twist.linear.x = v_x
    msg.twist.linear.y = v_y
    msg.twist.angular.z = yaw_rate
    return msg


def accel(t_s: float, a_y: float, a_z: float, msg: AccelStamped | None = None) -> AccelStamped:
    if msg is None:
        msg = AccelStamped()
    set_stamp(msg.header.stamp, t_s)
    msg.accel.linear.y = a_y
    msg.accel.angular.z = a_z
    return msg


def float64(value: float) -> Float64:
    return Float64(data=float(value))


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)
