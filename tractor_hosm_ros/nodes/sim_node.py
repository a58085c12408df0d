"""sim_node: the tractor–implement plant (true parameters) with its sensors and actuators,
owner of simulated time.

Publishes /clock and what the tractor measures (doc/model.md §9): tractor/twist,
tractor/accel, implement/twist, hitch_angle; and the truth the nodes under test never read:
odom (true pose and twist), ground_truth/delta, ground_truth/implement_twist,
ground_truth/hitch_angle, ground_truth/actuators (what the actuators applied),
ground_truth/conditions (slope, friction factor, true lateral acceleration),
ground_truth/reference (the ideal tractor of the true inputs) and, for each estimate on
estimator/tractor_twist (the predictive law's observer), ground_truth/estimate_error (its error
against the true state of its tick: x v_y, z yaw rate). Consumes the driver's true
road-wheel angle (ground_truth/road_wheel_angle) and the commands afs/steer_angle_cmd,
rtv/yaw_moment_cmd and afs/lateral_force (all std_msgs/Float64). Modes (parameter ``mode``):

lockstep  advance one control period only when the commands of the current tick have arrived
          (deterministic); a command missing for ``command_timeout_s`` is an error naming the
          topic and its publisher.
realtime  advance with the wall clock times ``rate_factor``, holding the last commands: a
          stand-in tractor for by-wire operation. It starts once a driver-angle publisher is
          there and ``min_tractor_subscribers`` readers have matched (0: start at once, as a
          tractor that does not wait for its controller), and reads
          the commands best-effort and volatile, as the by-wire nodes publish them. A
          measured topic is published only when one of its sensors took a new sample (as a
          bus carries it: a slower or dropped sensor shows as an older message).
"""

from __future__ import annotations

import math
import time

from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock as RclClock
from rclpy.clock_type import ClockType
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from ..core.errors import ExitCode, TractorHosmError
from ..core.rows import TickInputs, tick_index
from ..core.sensors import TRACTOR_CHANNELS, Sensors
from ..core.simulate import check_state, n_ticks
from ..core.tick import PlantStage, ReferenceStage
from ..core.topics import (
    AFS_ANGLE_CMD,
    AFS_FORCE,
    CLOCK,
    DELTA_TRUE,
    ESTIMATE_STATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    ODOM,
    RTV_MOMENT_CMD,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    TRUE_ACTUATORS,
    TRUE_CONDITIONS,
    TRUE_ESTIMATE_ERROR,
    TRUE_HITCH,
    TRUE_IMPLEMENT,
    TRUE_REFERENCE,
    TRUE_ROAD_WHEEL,
)
from ..ros.convert import accel, float64, set_stamp, twist
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import declare_config, declare_options, require
from ..ros.qos import CLOCK_QOS, SENSOR_QOS, TICK_QOS

INPUTS = (TRUE_ROAD_WHEEL, AFS_ANGLE_CMD, RTV_MOMENT_CMD, AFS_FORCE)

OPTIONS = {
    'mode': ('lockstep', 'lockstep (deterministic) or realtime (wall clock)'),
    'rate_factor': (1.0, 'realtime: simulated seconds per wall second'),
    'command_timeout_s': (10.0, "lockstep: wall time to wait for a tick's commands"),
    'start_timeout_s': (60.0, 'wall time to wait for the other nodes to appear'),
    'settle_s': (0.5, 'wall time between discovery and the first tick'),
    'min_tractor_subscribers': (
        1,
        'matched subscriptions on tractor/twist before the first tick (a count)',
    ),
    'observed': (
        False,
        'lockstep: an observer (run logger, recorder) reads every topic: wait '
        'until each has a matched reader before the first tick',
    ),
}
"""Node options ``{name: (default, description)}`` (besides the shared configuration)."""


class SimNode(GraphNode):
    """Tractor-implement plant simulator; publishes /clock (lockstep or realtime)."""

    OPTIONS = OPTIONS
    CORE_PARAMETERS = True  # declares every parameter of the shared configuration

    def __init__(self, **kwargs) -> None:
        super().__init__('sim_node', **kwargs)
        self.cfg = declare_config(self)
        opt = declare_options(self, OPTIONS)
        require(
            opt['mode'] in ('lockstep', 'realtime'),
            'mode',
            f"must be 'lockstep' or 'realtime', got {opt['mode']!r}",
        )
        require(opt['rate_factor'] > 0.0, 'rate_factor', 'must be > 0')
        require(opt['command_timeout_s'] > 0.0, 'command_timeout_s', 'must be > 0')
        self.opt = opt
        self.h = self.cfg.controller.period_s
        self.n = n_ticks(self.cfg)
        self.stage = PlantStage(self.cfg)
        self.sensors = Sensors(self.cfg.sensors, self.h, channels=TRACTOR_CHANNELS)
        self.reference_true = ReferenceStage(self.cfg)
        self.k = 0
        self.exit_code = ExitCode.OK
        pub = self.create_publisher
        self.pub_clock = pub(Clock, CLOCK, CLOCK_QOS)
        self.pub_tractor = pub(TwistStamped, TRACTOR_TWIST, TICK_QOS)
        self.pub_accel = pub(AccelStamped, TRACTOR_ACCEL, TICK_QOS)
        self.pub_implement = pub(TwistStamped, IMPLEMENT_TWIST, TICK_QOS)
        self.pub_hitch = pub(Float64, HITCH_ANGLE, TICK_QOS)
        self.pub_odom = pub(Odometry, ODOM, TICK_QOS)
        self.pub_truth = pub(AccelStamped, DELTA_TRUE, TICK_QOS)
        self.pub_true_implement = pub(TwistStamped, TRUE_IMPLEMENT, TICK_QOS)
        self.pub_true_hitch = pub(Float64, TRUE_HITCH, TICK_QOS)
        self.pub_actuators = pub(Vector3Stamped, TRUE_ACTUATORS, TICK_QOS)
        self.pub_conditions = pub(Vector3Stamped, TRUE_CONDITIONS, TICK_QOS)
        self.pub_reference = pub(TwistStamped, TRUE_REFERENCE, TICK_QOS)
        self.pub_estimate_error = pub(Vector3Stamped, TRUE_ESTIMATE_ERROR, TICK_QOS)
        self.true_motion: dict[int, tuple[float, float]] = {}  # tick -> (v_y, yaw rate)
        self.tick_publishers = (
            self.pub_tractor,
            self.pub_accel,
            self.pub_implement,
            self.pub_hitch,
            self.pub_odom,
            self.pub_truth,
            self.pub_true_implement,
            self.pub_true_hitch,
            self.pub_actuators,
            self.pub_conditions,
            self.pub_reference,
        )
        odom = Odometry()
        odom.header.frame_id = 'field'
        odom.child_frame_id = 'base_link'
        self.msgs = {
            'tractor': twist(0.0, 0.0, 0.0, 0.0, 'base_link'),
            'accel': AccelStamped(),
            'implement': twist(0.0, 0.0, 0.0, 0.0, 'implement'),
            'true_implement': twist(0.0, 0.0, 0.0, 0.0, 'implement'),
            'clock': Clock(),
            'odom': odom,
            'truth': AccelStamped(),
            'actuators': Vector3Stamped(),
            'conditions': Vector3Stamped(),
            'reference': twist(0.0, 0.0, 0.0, 0.0, 'base_link'),
        }
        self.msgs['accel'].header.frame_id = 'base_link'
        self.realtime = opt['mode'] == 'realtime'
        # Driver angle: the sample of tick k+1 arrives during tick k (first-order hold).
        self.inputs = TickInputs(self.h, (), INPUTS)
        self.latest = {name: 0.0 for name in INPUTS}
        qos = TICK_QOS if opt['mode'] == 'lockstep' else SENSOR_QOS
        for name in INPUTS:
            self.create_subscription(Float64, name, self._on_input(name), qos)
        self.create_subscription(TwistStamped, ESTIMATE_STATE, self._on_estimate, qos)
        self.started = False
        self.t_wait = time.monotonic()
        self.t_wait_ready = self.t_wait  # last time the graph was not ready (settle from here)
        self.t_start = 0.0
        # Wall-clock timers: this node makes simulated time, it must not wait for it.
        self.wall = RclClock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(0.02, self._on_timer, clock=self.wall)

    # --- inputs ---------------------------------------------------------------------------

    def _on_input(self, name: str):
        lockstep = self.opt['mode'] == 'lockstep'

        def callback(msg: Float64) -> None:
            if lockstep:
                self.inputs.put_ordered(name, msg.data)
            self.latest[name] = msg.data
            if self.started and self.opt['mode'] == 'lockstep':
                self._advance_ready()

        return callback

    def _on_estimate(self, msg: TwistStamped) -> None:
        """The observer's estimate of a tick: its error against the truth of that tick."""
        k = tick_index(msg.header.stamp, self.h)
        truth = self.true_motion.get(k)
        if truth is None:
            return
        err = Vector3Stamped()
        err.header.stamp = msg.header.stamp
        err.vector.x = msg.twist.linear.y - truth[0]
        err.vector.z = msg.twist.angular.z - truth[1]
        self.pub_estimate_error.publish(err)

    def _graph_ready(self) -> bool:
        # Publish tick 0 only once every reader has matched: a reliable writer delivers to
        # matched readers only, and lockstep must not lose the first tick.
        if self.opt['mode'] == 'realtime':  # a driver, and whoever must see the first tick
            return (
                self.count_publishers(self.resolve_topic_name(TRUE_ROAD_WHEEL)) > 0
                and self.pub_tractor.get_subscription_count() >= self.opt['min_tractor_subscribers']
            )
        # The controller reads these too; odom and ground truth may have no reader at all,
        # unless an observer reads everything.
        pubs = (
            self.tick_publishers if self.opt['observed'] else (self.pub_implement, self.pub_hitch)
        )
        return (
            all(self.count_publishers(self.resolve_topic_name(t)) > 0 for t in INPUTS)
            and all(p.get_subscription_count() > 0 for p in pubs)
            and self.pub_tractor.get_subscription_count() >= self.opt['min_tractor_subscribers']
        )

    # --- time -----------------------------------------------------------------------------

    def _on_timer(self) -> None:
        now = time.monotonic()
        if not self.started:
            if not self._graph_ready():
                if now - self.t_wait > self.opt['start_timeout_s']:
                    missing = [
                        t for t in INPUTS if self.count_publishers(self.resolve_topic_name(t)) == 0
                    ]
                    readers = self.pub_tractor.get_subscription_count()
                    raise TractorHosmError(
                        f'after {self.opt["start_timeout_s"]:g} s: '
                        + (
                            f'no publisher on {", ".join(missing)}'
                            if missing
                            else f'{readers} of {self.opt["min_tractor_subscribers"]} readers of '
                            f'{TRACTOR_TWIST}, or none of implement/twist, hitch_angle'
                        )
                    )
                self.t_wait_ready = now
                return
            if now - self.t_wait_ready < self.opt['settle_s']:
                return
            self.started = True
            self.t_start = now
            self.tick_wall_s: list[float] = []
            self.t_prev_step = time.perf_counter()
            self.t_last_tick = now
            self._publish_state()
            if self.opt['mode'] == 'realtime':
                self.timer.cancel()
                self.timer = self.create_timer(
                    self.h / self.opt['rate_factor'], self._realtime_tick, clock=self.wall
                )
            return
        if self.opt['mode'] == 'lockstep':
            self._advance_ready()
            if now - self.t_last_tick > self.opt['command_timeout_s']:
                self._missing_command()

    def _missing_command(self) -> None:
        k = self.k
        need = [n for n in INPUTS if not self.inputs.has(k + (n == TRUE_ROAD_WHEEL), (n,))]
        who = []
        for topic in need:
            nodes = {
                i.node_name
                for i in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))
            }
            who.append(f'{topic} (from {", ".join(sorted(nodes)) or "no publisher"})')
        raise TractorHosmError(
            f'lockstep: tick {k} (t = {k * self.h:.3f} s) got no '
            f'command within {self.opt["command_timeout_s"]:g} s on '
            f'{"; ".join(who)}'
        )

    def _advance_ready(self) -> None:
        while (
            self.k < self.n
            and self.inputs.has(self.k, INPUTS)
            and self.inputs.has(self.k + 1, (TRUE_ROAD_WHEEL,))
        ):
            k = self.k
            get = self.inputs.get
            self._step(
                get(TRUE_ROAD_WHEEL, k),
                get(TRUE_ROAD_WHEEL, k + 1),
                get(AFS_ANGLE_CMD, k),
                get(AFS_FORCE, k),
                get(RTV_MOMENT_CMD, k),
            )
            self.inputs.drop_before(self.k)
            self.t_last_tick = time.monotonic()

    def _realtime_tick(self) -> None:
        d = self.latest[TRUE_ROAD_WHEEL]
        self._step(
            d, d, self.latest[AFS_ANGLE_CMD], self.latest[AFS_FORCE], self.latest[RTV_MOMENT_CMD]
        )

    def _step(
        self, delta_d: float, delta_d_next: float, delta_c: float, force: float, moment: float
    ) -> None:
        now = time.perf_counter()
        self.tick_wall_s.append(now - self.t_prev_step)  # tick k-1 published -> tick k in
        self.t_prev_step = now
        t = self.k * self.h
        stage = self.stage
        applied = stage.actuate(delta_c, force, moment)
        truth = stage.ground_truth(delta_d, delta_c, force, moment, None, applied)
        self.pub_truth.publish(accel(t, truth.delta_y, truth.delta_z, self.msgs['truth']))
        act = self.msgs['actuators']
        set_stamp(act.header.stamp, t)
        act.vector.x, act.vector.z = applied.afs_angle_rad[0], applied.yaw_moment_nm[0]
        self.pub_actuators.publish(act)
        if self.cfg.plant.steer_hold == 'zero_order':
            delta_d_next = delta_d
        speed = stage.conditions.speed
        vx_true = (
            None
            if speed.constant
            else stage.conditions.substeps(t, self.h / stage.n_sub, stage.n_sub)[0]
        )
        self.reference_true.advance(self.h, delta_d, delta_d_next, vx_true)
        stage.advance(self.h, delta_d, delta_d_next, delta_c, force, moment, applied)
        self.k += 1
        if self.k >= self.n:
            wall = time.monotonic() - self.t_start
            self.get_logger().info(
                f'scenario done: {self.n} ticks, {self.n * self.h:g} s '
                f'simulated in {wall:.2f} s wall'
            )
            self._report_tick_times()
            self._finish()
            return
        self._publish_state()

    def _report_tick_times(self) -> None:
        """Percentiles of the wall time per tick (state out -> commands back -> next state)."""
        import json

        import numpy as np

        d = np.array(self.tick_wall_s[1:]) * 1e3
        if d.size:
            q = {f'p{p}': float(np.percentile(d, p)) for p in (50, 90, 99)}
            print(
                '[sim_node] tick wall time ms '
                + json.dumps(
                    {**q, 'max': float(d.max()), 'mean': float(d.mean()), 'ticks': int(d.size)}
                ),
                flush=True,
            )

    def _publish_state(self) -> None:
        # /clock first: every message of tick k is then published after the /clock of tick
        # k, so a recorder places it at t_k by its source timestamp (bag/log_time.py). Then
        # what the controller and the estimator wait for, then what only observers read.
        # The messages are built once and refilled (see ros/convert.py).
        t = self.k * self.h
        stage = self.stage
        x = stage.x
        m = self.msgs
        clock = m['clock']
        set_stamp(clock.clock, t)
        self.pub_clock.publish(clock)
        true_ch = stage.truth()
        meas = self.sensors.measure(t, true_ch)
        self.true_motion[self.k] = (x[0], x[1])
        self.true_motion.pop(self.k - 100, None)
        updated = self.sensors.updated if self.realtime else (lambda _name: True)
        if updated('tractor_v_x') or updated('tractor_v_y') or updated('tractor_yaw_rate'):
            self.pub_tractor.publish(
                twist(
                    t, meas.tractor_v_x, meas.tractor_v_y, meas.tractor_yaw_rate, msg=m['tractor']
                )
            )
        if updated('implement_v_y') or updated('implement_yaw_rate'):
            self.pub_implement.publish(
                twist(
                    t,
                    meas.tractor_v_x,
                    meas.implement_v_y,
                    meas.implement_yaw_rate,
                    msg=m['implement'],
                )
            )
        if updated('hitch_angle'):
            self.pub_hitch.publish(float64(meas.hitch_angle))
        if updated('tractor_a_y'):
            self.pub_accel.publish(accel(t, meas.tractor_a_y, 0.0, m['accel']))
        odom = m['odom']
        set_stamp(odom.header.stamp, t)
        odom.pose.pose.position.x = x[5]
        odom.pose.pose.position.y = x[6]
        odom.pose.pose.orientation.z = math.sin(0.5 * x[4])
        odom.pose.pose.orientation.w = math.cos(0.5 * x[4])
        odom.twist.twist.linear.x = true_ch.tractor_v_x
        odom.twist.twist.linear.y = x[0]
        odom.twist.twist.angular.z = x[1]
        self.pub_odom.publish(odom)
        self.pub_true_implement.publish(
            twist(t, true_ch.tractor_v_x, true_ch.implement_v_y, x[2], msg=m['true_implement'])
        )
        self.pub_true_hitch.publish(float64(x[3]))
        g = stage.ground
        cond = m['conditions']
        set_stamp(cond.header.stamp, t)
        cond.vector.x, cond.vector.y, cond.vector.z = (
            g.slope_rad,
            g.friction_factor,
            true_ch.tractor_a_y,
        )
        self.pub_conditions.publish(cond)
        r = self.reference_true.r
        self.pub_reference.publish(twist(t, true_ch.tractor_v_x, r[0], r[1], msg=m['reference']))
        check_state(t, x)

    def _finish(self) -> None:
        self.timer.cancel()
        self.finish_when_delivered()


def main(args: list[str] | None = None) -> int:
    return run(SimNode, 'sim_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
