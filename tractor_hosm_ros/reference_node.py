"""reference_node: the ideal tractor (MODEL §5).

For every driver road-wheel sample δ_d,k (driver/road_wheel_angle, Float64) it advances its
state to tick k and publishes r_k on reference/twist (TwistStamped: linear.y = v_y,ref,
angular.z = yaw rate ref) and ṙ_k = f_ref(r_k, δ_d,k) on reference/accel (AccelStamped).

With ``timing: by_wire`` (a tractor) it does the same for every driver sample from the bus
(expected every ``controller.period_s``), stamped with its own clock; samples that are
non-finite or beyond ``safety.road_wheel_angle_max_deg`` are dropped and counted, never fed
to the model (a NaN would poison the reference for good).
"""

from __future__ import annotations

from std_msgs.msg import Float64

import math

from . import ros_common as rc
from .core.tick import ReferenceStage


class ReferenceNode(rc.GraphNode):
    """Ideal-tractor reference model: driver angle in, reference motion and its rate out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('reference_node', **kwargs)
        self.cfg = rc.declare_config(self)
        self.h = self.cfg.controller.period_s
        self.first_order = self.cfg.plant.steer_hold == 'first_order'
        self.stage = ReferenceStage(self.cfg)
        self.k = 0
        self.last_delta: float | None = None
        self.pub_r = self.create_publisher(rc.TwistStamped, rc.REFERENCE_TWIST, rc.TICK_QOS)
        self.pub_r_dot = self.create_publisher(rc.AccelStamped, rc.REFERENCE_ACCEL, rc.TICK_QOS)
        self.msg_r, self.msg_r_dot = rc.TwistStamped(), rc.AccelStamped()
        self.msg_r.header.frame_id = 'base_link'
        opt = rc.declare_options(self, rc.TIMING_OPTIONS)
        rc.require(opt['timing'] in ('tick', 'by_wire'), 'timing',
                   f"must be 'tick' or 'by_wire', got {opt['timing']!r}")
        if opt['timing'] == 'by_wire':
            self.max_abs_delta = math.radians(self.cfg.safety.road_wheel_angle_max_deg)
            self.rejected = 0
            self.create_subscription(Float64, rc.ROAD_WHEEL, self._on_sample, rc.SENSOR_QOS)
        else:
            self.create_subscription(Float64, rc.ROAD_WHEEL, self._on_delta, rc.TICK_QOS)

    def _on_sample(self, msg: Float64) -> None:
        delta = msg.data
        if not (math.isfinite(delta) and abs(delta) <= self.max_abs_delta):
            self.rejected += 1
            if self.rejected in (1, 10, 100) or self.rejected % 1000 == 0:
                self.get_logger().warning(f'dropped {self.rejected} implausible driver '
                                          f'samples (last: {delta!r} rad)')
            return
        if self.last_delta is not None:
            self.stage.advance(self.h, self.last_delta, delta if self.first_order else None)
        self.last_delta = delta
        r, r_dot = self.stage.output(delta)
        now = self.get_clock().now()
        msg = rc.twist(0.0, self.cfg.scenario.v_x_mps, r[0], r[1], 'base_link')
        msg.header.stamp = now.to_msg()
        acc = rc.accel(0.0, r_dot[0], r_dot[1])
        acc.header.stamp = msg.header.stamp
        self.pub_r_dot.publish(acc)  # the rate first: the controller acts on the twist
        self.pub_r.publish(msg)

    def _on_delta(self, msg: Float64) -> None:
        delta = msg.data
        if self.last_delta is not None:
            self.stage.advance(self.h, self.last_delta, delta if self.first_order else None)
            self.k += 1
        r, r_dot = self.stage.output(delta)
        t = self.k * self.h
        self.pub_r.publish(rc.twist(t, self.cfg.scenario.v_x_mps, r[0], r[1],
                                    msg=self.msg_r))
        self.pub_r_dot.publish(rc.accel(t, r_dot[0], r_dot[1], self.msg_r_dot))
        self.last_delta = delta


def main(args: list[str] | None = None) -> int:
    return rc.run(ReferenceNode, 'reference_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
