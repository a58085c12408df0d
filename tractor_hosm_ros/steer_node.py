"""steer_node: the driver. Rate-limited maneuver at the steering wheel, divided by the ratio.

On each /clock tick t_k it publishes the sample of tick k+1 (and, on the first tick, also the
sample of tick 0) on driver/steering_wheel_angle and driver/road_wheel_angle (Float64, rad):
the maneuver is a known function of time, and the plant needs the next sample to move the
wheel continuously over the period.
"""

from __future__ import annotations

from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from . import ros_common as rc
from .core.maneuvers import SteerGenerator
from .core.simulate import n_ticks


class SteerNode(rc.GraphNode):
    """Driver steering generator (double step, step, ramp, sine, chirp, CSV profile)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('steer_node', **kwargs)
        self.cfg = rc.declare_config(self)
        self.h = self.cfg.controller.period_s
        self.n = n_ticks(self.cfg)
        self.generator = SteerGenerator(self.cfg.maneuver)
        self.next_k = 0
        opt = rc.declare_options(self, {'lookahead_ticks': (
            1, 'publish the sample of tick k + this at tick k: 1 for lockstep (the plant '
               'interpolates to the next sample), 0 for a stand-in tractor (a sensor)')})
        rc.require(opt['lookahead_ticks'] in (0, 1), 'lookahead_ticks', 'must be 0 or 1')
        self.lookahead = opt['lookahead_ticks']
        self.pub_wheel = self.create_publisher(Float64, rc.STEER_WHEEL, rc.TICK_QOS)
        self.pub_road = self.create_publisher(Float64, rc.ROAD_WHEEL, rc.TICK_QOS)
        self.create_subscription(Clock, rc.CLOCK, self._on_clock, rc.CLOCK_QOS)

    def _on_clock(self, msg: Clock) -> None:
        k = rc.tick_index(msg.clock, self.h)
        while self.next_k <= min(k + self.lookahead, self.n):
            sample = self.generator.sample(self.next_k * self.h)
            self.pub_wheel.publish(rc.float64(sample.steer_wheel_rad))
            self.pub_road.publish(rc.float64(sample.road_wheel_rad))
            self.next_k += 1


def main(args: list[str] | None = None) -> int:
    return rc.run(SteerNode, 'steer_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
