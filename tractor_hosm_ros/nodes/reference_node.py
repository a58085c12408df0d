"""reference_node: the ideal tractor (doc/model.md §5).

For every measured driver road-wheel sample δ_d,k (driver/road_wheel_angle, Float64) it
advances its state to tick k at the speed measured at tick k − 1 (tractor/twist linear.x) and
publishes r_k on reference/twist (TwistStamped: linear.y = v_y,ref, angular.z = yaw rate ref)
and ṙ_k = f_ref(r_k, δ_d,k) on reference/accel (AccelStamped).

With ``timing: by_wire`` (a tractor; core/by_wire.py, ``ByWireReference``) it does the same
for every driver sample from the bus (expected every ``controller.period_s``), both messages
stamped alike with its own clock. Samples the safety gate would reject (non-finite, beyond
``safety.road_wheel_angle_max_deg``) are dropped and counted, never fed to the model, and a
reference the gate would reject is not published. After ``safety.road_wheel_angle_timeout_s``
without a plausible sample the model restarts at the ideal tractor's steady state for the
new angle.
"""

from __future__ import annotations

from geometry_msgs.msg import AccelStamped, TwistStamped
from std_msgs.msg import Float64

from ..core import topics
from ..core.rows import TickInputs
from ..core.tick import ReferenceStage
from ..ros.convert import accel, twist
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import TIMING_OPTIONS, declare_config, declare_options, require
from ..ros.qos import SENSOR_QOS, TICK_QOS

OPTIONS = TIMING_OPTIONS
"""Node options ``{name: (default, description)}`` (besides the shared configuration)."""


class ReferenceNode(GraphNode):
    """Ideal-tractor reference model: driver angle in, reference motion and its rate out."""

    OPTIONS = TIMING_OPTIONS
    CORE_PARAMETERS = True  # declares every parameter of the shared configuration

    def __init__(self, **kwargs) -> None:
        super().__init__('reference_node', **kwargs)
        self.cfg = declare_config(self)
        self.h = self.cfg.controller.period_s
        self.stage = ReferenceStage(self.cfg)
        self.k = 0
        self.pub_r = self.create_publisher(TwistStamped, topics.REFERENCE_TWIST, TICK_QOS)
        self.pub_r_dot = self.create_publisher(AccelStamped, topics.REFERENCE_ACCEL, TICK_QOS)
        self.msg_r, self.msg_r_dot = TwistStamped(), AccelStamped()
        self.msg_r.header.frame_id = 'base_link'
        opt = declare_options(self, TIMING_OPTIONS)
        require(
            opt['timing'] in ('tick', 'by_wire'),
            'timing',
            f"must be 'tick' or 'by_wire', got {opt['timing']!r}",
        )
        if opt['timing'] == 'by_wire':
            from rclpy.clock import Clock as RclClock
            from rclpy.clock_type import ClockType

            from ..core.by_wire import ByWireReference

            self.bw = ByWireReference(self.cfg)
            self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
            self.dropped = 0
            self.create_subscription(Float64, topics.ROAD_WHEEL, self._on_sample, SENSOR_QOS)
        else:
            # Sample n of the measured driver angle, at the speed measured at tick n - 1.
            self.inputs = TickInputs(self.h, (topics.TRACTOR_TWIST,), (topics.ROAD_WHEEL,))
            self.create_subscription(Float64, topics.ROAD_WHEEL, self._on_delta, TICK_QOS)
            self.create_subscription(TwistStamped, topics.TRACTOR_TWIST, self._on_twist, TICK_QOS)

    def _on_sample(self, msg: Float64) -> None:
        out = self.bw.on_road_wheel(msg.data, self.steady.now().nanoseconds * 1e-9)
        if out is None:
            self.dropped += 1
            if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                self.get_logger().warning(
                    f'{self.dropped} driver samples without a reference (rejected: '
                    f'{self.bw.rejected}, implausible output: {self.bw.withheld}; last: '
                    f'{msg.data!r} rad)'
                )
            return
        stamp = self.get_clock().now().to_msg()
        msg_r = twist(0.0, self.cfg.scenario.v_x_mps, out.r[0], out.r[1], msg=self.msg_r)
        msg_r_dot = accel(0.0, out.r_dot[0], out.r_dot[1], self.msg_r_dot)
        msg_r.header.stamp = msg_r_dot.header.stamp = stamp
        self.pub_r_dot.publish(msg_r_dot)  # the rate first: the controller pairs them by stamp
        self.pub_r.publish(msg_r)

    def _on_delta(self, msg: Float64) -> None:
        self.inputs.put_ordered(topics.ROAD_WHEEL, msg.data)
        self._process()

    def _on_twist(self, msg: TwistStamped) -> None:
        self.inputs.put_stamped(topics.TRACTOR_TWIST, msg)
        self._process()

    def _process(self) -> None:
        get = self.inputs.get
        while self.inputs.has(self.k, (topics.ROAD_WHEEL,)) and self.inputs.has(
            max(self.k - 1, 0), (topics.TRACTOR_TWIST,)
        ):
            k = self.k
            v_x = get(topics.TRACTOR_TWIST, max(k - 1, 0)).twist.linear.x
            r, r_dot = self.stage.follow(get(topics.ROAD_WHEEL, k), v_x)
            t = k * self.h
            self.pub_r.publish(twist(t, v_x, r[0], r[1], msg=self.msg_r))
            self.pub_r_dot.publish(accel(t, r_dot[0], r_dot[1], self.msg_r_dot))
            self.inputs.drop_before(max(k - 1, 0))
            self.k += 1


def main(args: list[str] | None = None) -> int:
    return run(ReferenceNode, 'reference_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
