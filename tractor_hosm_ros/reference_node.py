"""reference_node: the ideal tractor (MODEL §5).

For every driver road-wheel sample δ_d,k (driver/road_wheel_angle, Float64) it advances its
state to tick k and publishes r_k on reference/twist (TwistStamped: linear.y = v_y,ref,
angular.z = yaw rate ref) and ṙ_k = f_ref(r_k, δ_d,k) on reference/accel (AccelStamped).
"""

from __future__ import annotations

from std_msgs.msg import Float64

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
        self.create_subscription(Float64, rc.ROAD_WHEEL, self._on_delta, rc.TICK_QOS)

    def _on_delta(self, msg: Float64) -> None:
        delta = msg.data
        if self.last_delta is not None:
            self.stage.advance(self.h, self.last_delta, delta if self.first_order else None)
            self.k += 1
        r, r_dot = self.stage.output(delta)
        t = self.k * self.h
        self.pub_r.publish(rc.twist(t, self.cfg.scenario.v_x_mps, r[0], r[1], 'base_link'))
        self.pub_r_dot.publish(rc.accel(t, r_dot[0], r_dot[1]))
        self.last_delta = delta


def main(args: list[str] | None = None) -> int:
    return rc.run(ReferenceNode, 'reference_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
