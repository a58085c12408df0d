"""steer_node: the driver and the steering-angle sensor. A rate-limited manoeuvre at the
steering wheel, divided by the steering ratio, and its measurement (doc/model.md §9).

On each /clock tick t_k it publishes the sample of tick k+1 (and, on the first tick, also the
sample of tick 0): the steering-wheel angle on driver/steering_wheel_angle, the true
road-wheel angle the plant feels on ground_truth/road_wheel_angle and the measured one the
controller reads on driver/road_wheel_angle (std_msgs/Float64, rad). The manoeuvre is a known
function of time, and the plant needs the next sample to move the wheel continuously over the
period.
"""

from __future__ import annotations

from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from ..core.rows import tick_index
from ..core.simulate import n_ticks
from ..core.tick import DriverStage
from ..core.topics import CLOCK, ROAD_WHEEL, STEER_WHEEL, TRUE_ROAD_WHEEL
from ..ros.convert import float64
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import declare_config, declare_options, require
from ..ros.qos import CLOCK_QOS, TICK_QOS

OPTIONS = {
    'lookahead_ticks': (
        1,
        'publish the sample of tick k + this at tick k (in ticks): 1 for lockstep (the plant '
        'interpolates to the next sample), 0 for a stand-in tractor (a sensor)',
    )
}
"""Node options ``{name: (default, description)}`` (besides the shared configuration)."""


class SteerNode(GraphNode):
    """Driver steering generator (double step, step, ramp, sine, chirp, CSV profile) and the
    steering-angle sensor."""

    OPTIONS = OPTIONS
    CORE_PARAMETERS = True  # declares every parameter of the shared configuration

    def __init__(self, **kwargs) -> None:
        super().__init__('steer_node', **kwargs)
        self.cfg = declare_config(self)
        self.h = self.cfg.controller.period_s
        self.n = n_ticks(self.cfg)
        self.driver = DriverStage(self.cfg)
        self.next_k = 0
        opt = declare_options(self, OPTIONS)
        require(opt['lookahead_ticks'] in (0, 1), 'lookahead_ticks', 'must be 0 or 1')
        self.lookahead = opt['lookahead_ticks']
        # The plant's input first: it is what a lockstep tick waits for.
        self.pub_true = self.create_publisher(Float64, TRUE_ROAD_WHEEL, TICK_QOS)
        self.pub_road = self.create_publisher(Float64, ROAD_WHEEL, TICK_QOS)
        self.pub_wheel = self.create_publisher(Float64, STEER_WHEEL, TICK_QOS)
        self.create_subscription(Clock, CLOCK, self._on_clock, CLOCK_QOS)

    def _on_clock(self, msg: Clock) -> None:
        k = tick_index(msg.clock, self.h)
        while self.next_k <= min(k + self.lookahead, self.n):
            steer, measured = self.driver.sample(self.next_k * self.h)
            self.pub_true.publish(float64(steer.road_wheel_rad))
            self.pub_road.publish(float64(measured))
            self.pub_wheel.publish(float64(steer.steer_wheel_rad))
            self.next_k += 1


def main(args: list[str] | None = None) -> int:
    return run(SteerNode, 'steer_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
