"""controller_node's by-wire operation (``timing: by_wire``): ROS around core/by_wire.py.

The decisions are :class:`core.by_wire.ByWireController`'s (the law behind the safety gate,
one command per bus sample, a watchdog every period, orderly stop); this module subscribes,
publishes and keeps the time. The gate's clock is the node's steady clock, read after the
law's computation, never message stamps (a tractor's clock and a computer's disagree).

Published besides the two commands: ``controller/command_stamped`` (Vector3Stamped: x = δ_c
in rad, z = M_z in N m, stamp = the gate's time of the command on this computer's steady
clock), the commands as issued, for monitors and recorders that need their times;
/diagnostics at least every second and at once on every change of state, level, fault causes
or stale inputs; controller/engaged (Bool, latched) tells the estimator when to run.

**Orderly stop.** On SIGINT/SIGTERM, or on the node's own fatal error, :meth:`ByWireTick.
orderly_stop` ramps both commands to zero at the rate limits, one command per period,
publishes the final exact 0.0 and waits until every reader acknowledged it: the last command
is out at most ``ramp_time_s + one period`` after the stop began.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped
from rclpy.clock import Clock as RclClock
from rclpy.clock_type import ClockType
from rclpy.duration import Duration
from std_msgs.msg import Bool, Float64
from std_srvs.srv import SetBool

from ..core import topics
from ..core.by_wire import ByWireController, Issued
from ..core.safety import (
    ESTIMATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    ROAD_WHEEL_ANGLE,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    GateStatus,
)
from ..ros.convert import accel, float64, set_stamp, twist
from ..ros.qos import COMMAND_QOS, CONFIG_QOS, SENSOR_QOS

ACK_TIMEOUT_S = 3.5
"""How long the orderly stop waits for the actuators to acknowledge the final zero (s).

A reliable DDS reader acknowledges at the writer's next heartbeat, not per sample: measured
here 1.2 s after the last command; Fast DDS's default heartbeat period is 3 s."""


def _twist(m: Any) -> tuple[float, float, float]:
    return (m.twist.linear.x, m.twist.linear.y, m.twist.angular.z)


def _stamp_key(m: Any) -> tuple[int, int]:
    return (m.header.stamp.sec, m.header.stamp.nanosec)


class ByWireTick:
    """Subscriptions, watchdog timer, service, publishers and orderly stop of the by-wire
    controller.

    Parameters
    ----------
    node
        The controller node; its ``cfg``, ``controller`` (the law) and ``h`` are used, and
        everything is created on it.
    """

    def __init__(self, node: Any) -> None:
        self.node = node
        cfg = node.cfg
        self.stage = ByWireController(cfg, node.controller)
        self.h = node.h
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.pub_afs = node.create_publisher(Float64, topics.AFS_ANGLE_CMD, COMMAND_QOS)
        self.pub_rtv = node.create_publisher(Float64, topics.RTV_MOMENT_CMD, COMMAND_QOS)
        self.pub_stamped = node.create_publisher(
            Vector3Stamped, topics.COMMAND_STAMPED, COMMAND_QOS
        )
        self.pub_nu = node.create_publisher(AccelStamped, topics.NOMINAL_RATE, SENSOR_QOS)
        self.pub_error = node.create_publisher(TwistStamped, topics.TRACKING_ERROR, SENSOR_QOS)
        self.pub_engaged = node.create_publisher(Bool, topics.ENGAGED, CONFIG_QOS)
        self.pub_diag = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.msg_afs, self.msg_rtv, self.msg_stamped = Float64(), Float64(), Vector3Stamped()
        self.msg_stamped.header.frame_id = 'base_link'
        self._last_logged: tuple[object, ...] | None = None
        for topic, kind, channel, pick in (
            (topics.TRACTOR_TWIST, TwistStamped, TRACTOR_TWIST, _twist),
            (topics.IMPLEMENT_TWIST, TwistStamped, IMPLEMENT_TWIST, _twist),
            (topics.HITCH_ANGLE, Float64, HITCH_ANGLE, lambda m: (m.data,)),
            (topics.ROAD_WHEEL, Float64, ROAD_WHEEL_ANGLE, lambda m: (m.data,)),
            (
                topics.ESTIMATE_CHI2,
                AccelStamped,
                ESTIMATE,
                lambda m: (m.accel.linear.y, m.accel.angular.z, m.accel.angular.y),
            ),
        ):
            node.create_subscription(kind, topic, self._observer(channel, pick), SENSOR_QOS)
        node.create_subscription(
            AccelStamped,
            topics.REFERENCE_ACCEL,
            self._reference('rate', lambda m: (m.accel.linear.y, m.accel.angular.z)),
            SENSOR_QOS,
        )
        node.create_subscription(
            TwistStamped,
            topics.REFERENCE_TWIST,
            self._reference('twist', lambda m: (m.twist.linear.y, m.twist.angular.z)),
            SENSOR_QOS,
        )
        if self.stage.predictive:  # the observer's state and uncertainty precede its χ₂
            node.create_subscription(
                AccelStamped,
                topics.TRACTOR_ACCEL,
                self._observer(TRACTOR_ACCEL, lambda m: (m.accel.linear.y,)),
                SENSOR_QOS,
            )
            self._state: Any = None
            node.create_subscription(
                TwistStamped, topics.ESTIMATE_STATE, self._on_state, SENSOR_QOS
            )
            node.create_subscription(
                AccelStamped, topics.ESTIMATE_SIGMA, self._on_sigma, SENSOR_QOS
            )
        node.create_service(SetBool, '~/engage', self._on_engage)
        node.create_timer(node.h, self._on_watchdog, clock=self.steady)
        node.publish_config(cfg)
        gate = self.stage.gate
        node.get_logger().info(
            f'by-wire: {cfg.controller.mode} law every {node.h * 1e3:g} ms behind the safety '
            f'gate (commands at zero within {gate.fault_to_zero_bound_s:.3f} s of a lost '
            f'input; {"engaged" if cfg.safety.initial_request == "engaged" else "disengaged"}'
            ' on request via ~/engage)'
        )

    def now_s(self) -> float:
        """The gate's clock: this computer's steady clock (s)."""
        return self.steady.now().nanoseconds * 1e-9

    # --- inputs ---------------------------------------------------------------------------

    def _observer(self, channel: str, pick: Callable[[Any], tuple[float, ...]]):
        def callback(msg: Any) -> None:
            if self.stage.on_sample(channel, pick(msg), self.now_s()):
                self.issue(law=True)

        return callback

    def _reference(self, part: str, pick: Callable[[Any], tuple[float, ...]]):
        def callback(msg: Any) -> None:
            if self.stage.on_reference_part(part, pick(msg), _stamp_key(msg), self.now_s()):
                self.issue(law=True)

        return callback

    def _on_state(self, msg: Any) -> None:
        self._state = msg

    def _on_sigma(self, msg: Any) -> None:
        state = self._state
        if state is None or _stamp_key(state) != _stamp_key(msg):
            return
        a = msg.accel
        self.stage.on_observer(
            _twist(state),
            (a.linear.x, a.linear.y, a.angular.x, a.angular.z, a.angular.y),
            self.now_s(),
        )

    def _on_engage(self, request: Any, response: Any) -> Any:
        response.message = self.stage.request_engaged(request.data)
        response.success = not self.stage.stopping
        self.node.get_logger().info(response.message)
        return response

    def _on_watchdog(self) -> None:
        if self.stage.watchdog_due(self.now_s()):
            self.issue(law=False)

    # --- commands -------------------------------------------------------------------------

    def issue(self, law: bool) -> Issued:
        """One command: evaluated, gated, published at once; then what depends on it."""
        issued = self.stage.issue(self.now_s, law)
        self.msg_afs.data = issued.afs_angle_rad
        self.msg_rtv.data = issued.yaw_moment_nm
        self.pub_afs.publish(self.msg_afs)
        self.pub_rtv.publish(self.msg_rtv)
        m = self.msg_stamped
        set_stamp(m.header.stamp, issued.t_s)
        m.vector.x, m.vector.z = issued.afs_angle_rad, issued.yaw_moment_nm
        self.pub_stamped.publish(m)
        follow = self.stage.follow_up(issued)
        if follow.nominal_rate is not None:
            self.pub_nu.publish(accel(0.0, *follow.nominal_rate))
        if follow.tracking_error is not None:
            self.pub_error.publish(twist(0.0, 0.0, *follow.tracking_error))
        if follow.estimator_active is not None:
            self.pub_engaged.publish(Bool(data=follow.estimator_active))
        if follow.diagnostics is not None:
            self.publish_diagnostics(follow.diagnostics, issued)
        return issued

    def publish_diagnostics(self, st: GateStatus, issued: Issued) -> None:
        if self._last_logged != (st.state, st.stale_channels):
            self._last_logged = (st.state, st.stale_channels)
            self.node.get_logger().info(f'safety gate: {st.state.value} ({st.message})')
        msg = DiagnosticArray()
        set_stamp(msg.header.stamp, issued.t_s)
        msg.status = [
            DiagnosticStatus(
                level=bytes([int(st.level)]),
                name='controller_node: safety gate',
                hardware_id='afs_rtv',
                message=st.message,
                values=[KeyValue(key=k, value=v) for k, v in st.as_key_values()],
            )
        ]
        self.pub_diag.publish(msg)

    # --- orderly stop ---------------------------------------------------------------------

    def request_stop(self) -> None:
        """Start ramping to zero at the next command (safe to call from a signal handler)."""
        if not self.stage.stopping:
            self.stage.stop()

    def orderly_stop(self) -> None:
        """Ramp both commands to zero at the rate limits, one command per period, publish the
        final 0.0 and wait until the actuators acknowledged it (at most ACK_TIMEOUT_S)."""
        log = self.node.get_logger()
        stage = self.stage
        self.request_stop()
        t0 = time.monotonic()
        limit_s = stage.stop_bound_s + 1.0  # a net: the ramp itself ends by stop_bound_s
        t_next = t0
        try:
            while True:
                self.issue(law=False)
                if stage.at_zero:
                    break
                t_next += self.h
                now = time.monotonic()
                if now - t0 > limit_s:
                    raise RuntimeError(f'commands not at zero {now - t0:.3f} s after the stop')
                time.sleep(max(0.0, t_next - now))
        except Exception as err:  # the gate itself failed: zero at once, the last resort
            log.error(f'orderly stop: {err!r}; publishing zero commands at once')
            self.pub_afs.publish(float64(0.0))
            self.pub_rtv.publish(float64(0.0))
        t_zero = time.monotonic() - t0
        deadline = time.monotonic() + ACK_TIMEOUT_S
        late = [
            p.topic_name
            for p in (self.pub_afs, self.pub_rtv, self.pub_stamped)
            if not p.wait_for_all_acked(
                Duration(nanoseconds=int(max(0.0, deadline - time.monotonic()) * 1e9))
            )
        ]
        t_ack = time.monotonic() - t0 - t_zero
        log.info(
            f'orderly stop: commands at zero {t_zero:.3f} s after the stop began (bound '
            f'{stage.stop_bound_s:.3f} s); '
            + (
                f'not acknowledged on {", ".join(late)} within {ACK_TIMEOUT_S:g} s'
                if late
                else f'acknowledged {t_ack:.3f} s later'
            )
        )
