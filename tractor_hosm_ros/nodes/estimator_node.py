"""estimator_node: the two super-twisting estimators (doc/model.md §6, §7), or the predictive
law's lateral-velocity observer (§11).

Tick k needs tractor/twist and reference/twist stamped t_k (for e_k) and, from k = 1 on, the
controller's nominal error rate ν_{k−1} (controller/nominal_error_rate). It publishes χ₁ on
estimator/chi1 (TwistStamped: linear.y = χ₁,y ≈ e_y, angular.z = χ₁,z ≈ e_z) and χ₂ on
estimator/chi2 (AccelStamped: linear.y = χ₂,y ≈ δ_y, angular.z = χ₂,z ≈ δ_z), stamped t_k.

With ``timing: by_wire`` (core/by_wire.py, ``ByWireEstimator``) it updates once per reference
message (one per bus sample) with the latest plausible tractor motion and the latest ν, judged
by the safety gate's own plausibility check, and stamps its output with the reference's
stamp. While the controller reports it inactive (controller/engaged, std_msgs/Bool) it
publishes the re-initialised estimate (χ₁ = e, χ₂ = 0); it also restarts on its own when it
has had nothing usable for ``safety.estimate_timeout_s`` or its state leaves the plausible
range, and then stays silent until the controller has re-armed (quarantine).

With ``controller.mode: predictive`` it runs the observer instead (core/observer.py, through
``ObserverStage``, the stage the offline simulator runs). Tick k needs tractor/twist,
tractor/accel, implement/twist, reference/twist (stamped t_k), hitch_angle and
driver/road_wheel_angle of tick k and, from k = 1 on, the commands of tick k − 1
(afs/steer_angle_cmd, rtv/yaw_moment_cmd: its own model of the actuators turns them into the
input it predicts with). It publishes estimator/chi2 (the observer's lumped uncertainty
``d̂``, as χ₂: linear.y ``d̂_y``, angular.z ``d̂_z``, angular.y the implement's ``d̂_i``),
estimator/chi2_std (AccelStamped: linear.y, angular.z, angular.y the standard deviations of
``d̂_y``, ``d̂_z``, ``d̂_i``; linear.x the normalised innovation squared of the noisiest
channel, angular.x 1.0 while the sensors match their noise model, else 0.0),
estimator/tractor_twist (linear.x the filtered speed, linear.y ``v̂_y``, angular.z ``ω̂_t``)
and estimator/chi1 (``x̂ − r``), stamped t_k. It runs in this node because it is the
chain's estimation stage: it feeds on the previous tick's input as the super-twisting
estimator does, and a tractor with its own INS/observer can replace it on the same topics.

By wire (``ByWireObserver``) it updates once per reference message with the latest plausible
value of each sensor (the safety gate's plausibility check; a repeated value is not fused)
and the gated command of controller/command_stamped, and publishes the state and uncertainty
before χ₂, stamped with the reference's stamp. Its health flag (estimator/chi2_std
angular.x) is the verdict with hysteresis (0.0 from the NIS above ``observer.health_limit``
until it is back below ``safety.health_clear_ratio`` of it); outside the gate's speed range
it holds itself restarted. It publishes nothing while the tractor twist or the driver's angle
is stale, or in quarantine after a restart on its own; each such change is logged once.
"""

from __future__ import annotations

from geometry_msgs.msg import AccelStamped, TwistStamped
from std_msgs.msg import Bool

from ..core import topics
from ..core.rows import TickInputs
from ..core.tick import EstimatorStage
from ..ros.convert import accel, twist
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import TIMING_OPTIONS, declare_config, declare_options, require
from ..ros.qos import CONFIG_QOS, SENSOR_QOS, TICK_QOS

STAMPED = (topics.TRACTOR_TWIST, topics.REFERENCE_TWIST, topics.NOMINAL_RATE)


OPTIONS = TIMING_OPTIONS
"""Node options ``{name: (default, description)}`` (besides the shared configuration)."""


class EstimatorNode(GraphNode):
    """Super-twisting (HOSM) estimator of the lumped uncertainty, both channels."""

    OPTIONS = TIMING_OPTIONS
    CORE_PARAMETERS = True  # declares every parameter of the shared configuration

    def __init__(self, **kwargs) -> None:
        super().__init__('estimator_node', **kwargs)
        self.cfg = declare_config(self)
        self.h = self.cfg.controller.period_s
        self.stage = EstimatorStage(self.cfg)
        self.k = 0
        self.inputs = TickInputs(self.h, STAMPED, ())
        self.pub_chi1 = self.create_publisher(TwistStamped, topics.ESTIMATE_CHI1, TICK_QOS)
        self.pub_chi2 = self.create_publisher(AccelStamped, topics.ESTIMATE_CHI2, TICK_QOS)
        self.msg_chi1, self.msg_chi2 = TwistStamped(), AccelStamped()
        opt = declare_options(self, TIMING_OPTIONS)
        require(
            opt['timing'] in ('tick', 'by_wire'),
            'timing',
            f"must be 'tick' or 'by_wire', got {opt['timing']!r}",
        )
        if self.cfg.controller.mode == 'predictive':
            self.observer = (
                ObserverByWire(self) if opt['timing'] == 'by_wire' else ObserverTick(self)
            )
            return
        if opt['timing'] == 'by_wire':
            from rclpy.clock import Clock as RclClock
            from rclpy.clock_type import ClockType

            from ..core.by_wire import ByWireEstimator

            self.bw = ByWireEstimator(self.cfg)
            self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
            self.logged = (0, 0)
            self.create_subscription(TwistStamped, topics.TRACTOR_TWIST, self._on_twist, SENSOR_QOS)
            self.create_subscription(AccelStamped, topics.NOMINAL_RATE, self._on_nu, SENSOR_QOS)
            self.create_subscription(Bool, topics.ENGAGED, self._on_engaged, CONFIG_QOS)
            self.create_subscription(
                TwistStamped, topics.REFERENCE_TWIST, self._on_reference, SENSOR_QOS
            )
            return
        for topic, kind in (
            (topics.TRACTOR_TWIST, TwistStamped),
            (topics.REFERENCE_TWIST, TwistStamped),
            (topics.NOMINAL_RATE, AccelStamped),
        ):
            self.create_subscription(kind, topic, self._on(topic), TICK_QOS)

    # --- by-wire --------------------------------------------------------------------------

    def _now_s(self) -> float:
        return self.steady.now().nanoseconds * 1e-9

    def _on_twist(self, msg) -> None:
        t = msg.twist
        self.bw.on_tractor_twist((t.linear.x, t.linear.y, t.angular.z), self._now_s())

    def _on_nu(self, msg) -> None:
        self.bw.on_nominal_rate((msg.accel.linear.y, msg.accel.angular.z), self._now_s())

    def _on_engaged(self, msg: Bool) -> None:
        self.bw.on_active(msg.data, self._now_s())

    def _on_reference(self, msg) -> None:
        est = self.bw.on_reference((msg.twist.linear.y, msg.twist.angular.z), self._now_s())
        restarts = self.bw.restarts
        counts = (restarts['no_usable_input'], restarts['implausible_state'])
        if counts != self.logged:
            self.logged = counts
            self.get_logger().warning(
                f'estimator restarted on its own (no usable input: {counts[0]}, implausible '
                f'state: {counts[1]} times); silent until the controller re-arms'
            )
        if est is None:
            return
        chi1 = twist(0.0, 0.0, est.chi1_y, est.chi1_z, msg=self.msg_chi1)
        chi2 = accel(0.0, est.chi2_y, est.chi2_z, msg=self.msg_chi2)
        chi1.header.stamp = chi2.header.stamp = msg.header.stamp
        self.pub_chi2.publish(chi2)  # χ₂ first: the controller acts on it
        self.pub_chi1.publish(chi1)

    def _on(self, topic: str):
        def callback(msg) -> None:
            self.inputs.put_stamped(topic, msg)
            self._process()

        return callback

    def _process(self) -> None:
        while self.inputs.has(self.k, STAMPED[:2]) and (
            self.k == 0 or self.inputs.has(self.k - 1, (topics.NOMINAL_RATE,))
        ):
            k = self.k
            if k > 0:
                nu = self.inputs.get(topics.NOMINAL_RATE, k - 1).accel
                self.stage.set_input(nu.linear.y, nu.angular.z)
            x = self.inputs.get(topics.TRACTOR_TWIST, k).twist
            r = self.inputs.get(topics.REFERENCE_TWIST, k).twist
            est = self.stage.update(x.linear.y - r.linear.y, x.angular.z - r.angular.z, self.h)
            t = k * self.h
            # χ₂ first: the controller waits for it; χ₁ is for evaluation only.
            self.pub_chi2.publish(accel(t, est.chi2_y, est.chi2_z, self.msg_chi2))
            self.pub_chi1.publish(twist(t, 0.0, est.chi1_y, est.chi1_z, msg=self.msg_chi1))
            self.inputs.drop_before(k)
            self.k += 1


def observer_chi2(t_s: float, est, msg: AccelStamped) -> AccelStamped:
    """estimator/chi2 of an observer estimate: ``d̂_y``, ``d̂_z``, ``d̂_i`` (linear.y,
    angular.z, angular.y)."""
    chi2 = accel(t_s, float(est.d_y[0]), float(est.d_z[0]), msg)
    chi2.accel.angular.y = float(est.d_i[0])
    return chi2


def observer_sigma(t_s: float, est, msg: AccelStamped) -> AccelStamped:
    """estimator/chi2_std of an observer estimate: the standard deviations of ``d̂_y``,
    ``d̂_z``, ``d̂_i`` (linear.y, angular.z, angular.y), the NIS (linear.x) and the health flag
    (angular.x, 1.0 or 0.0)."""
    sigma = accel(t_s, float(est.sigma_d_y[0]), float(est.sigma_d_z[0]), msg)
    sigma.accel.linear.x = float(est.nis[0])
    sigma.accel.angular.x = 1.0 if bool(est.healthy[0]) else 0.0
    sigma.accel.angular.y = float(est.sigma_d_i[0])
    return sigma


class ObserverTick:
    """The observer of the predictive law in lockstep (``timing: tick``)."""

    STAMPED = (
        topics.TRACTOR_TWIST,
        topics.TRACTOR_ACCEL,
        topics.IMPLEMENT_TWIST,
        topics.REFERENCE_TWIST,
    )
    ORDERED = (topics.HITCH_ANGLE, topics.ROAD_WHEEL)
    COMMANDS = (topics.AFS_ANGLE_CMD, topics.RTV_MOMENT_CMD)

    def __init__(self, node: EstimatorNode) -> None:
        from std_msgs.msg import Float64

        from ..core.tick import ObserverStage

        self.node = node
        self.stage = ObserverStage(node.cfg)
        self.h = node.h
        self.k = 0
        self.inputs = TickInputs(self.h, self.STAMPED, self.ORDERED + self.COMMANDS)
        pub = node.create_publisher
        self.pub_state = pub(TwistStamped, topics.ESTIMATE_STATE, TICK_QOS)
        self.pub_sigma = pub(AccelStamped, topics.ESTIMATE_SIGMA, TICK_QOS)
        self.msg_state, self.msg_sigma = TwistStamped(), AccelStamped()
        kinds = {
            topics.TRACTOR_TWIST: TwistStamped,
            topics.TRACTOR_ACCEL: AccelStamped,
            topics.IMPLEMENT_TWIST: TwistStamped,
            topics.REFERENCE_TWIST: TwistStamped,
        }
        for topic in self.STAMPED:
            node.create_subscription(kinds[topic], topic, self._stamped(topic), TICK_QOS)
        for topic in self.ORDERED + self.COMMANDS:
            node.create_subscription(Float64, topic, self._ordered(topic), TICK_QOS)

    def _stamped(self, topic: str):
        def callback(msg) -> None:
            self.inputs.put_stamped(topic, msg)
            self._process()

        return callback

    def _ordered(self, topic: str):
        def callback(msg) -> None:
            self.inputs.put_ordered(topic, msg.data)
            self._process()

        return callback

    def _process(self) -> None:
        from ..core.sensors import ChannelValues

        get = self.inputs.get
        while self.inputs.has(self.k, self.STAMPED + self.ORDERED) and (
            self.k == 0 or self.inputs.has(self.k - 1, self.COMMANDS)
        ):
            k = self.k
            if k > 0:
                self.stage.set_commands(
                    get(topics.ROAD_WHEEL, k - 1),
                    get(topics.AFS_ANGLE_CMD, k - 1),
                    get(topics.RTV_MOMENT_CMD, k - 1),
                )
            x = get(topics.TRACTOR_TWIST, k).twist
            imp = get(topics.IMPLEMENT_TWIST, k).twist
            measured = ChannelValues(
                x.linear.x,
                x.linear.y,
                x.angular.z,
                get(topics.TRACTOR_ACCEL, k).accel.linear.y,
                imp.linear.y,
                imp.angular.z,
                get(topics.HITCH_ANGLE, k),
                get(topics.ROAD_WHEEL, k),
            )
            est = self.stage.update(measured)
            r = get(topics.REFERENCE_TWIST, k).twist
            t = k * self.h
            v_y, w = float(est.v_y[0]), float(est.yaw_rate[0])
            node = self.node
            # What the controller waits for first.
            node.pub_chi2.publish(observer_chi2(t, est, node.msg_chi2))
            self.pub_sigma.publish(observer_sigma(t, est, self.msg_sigma))
            self.pub_state.publish(twist(t, float(self.stage.v_x_mps), v_y, w, msg=self.msg_state))
            node.pub_chi1.publish(
                twist(t, 0.0, v_y - r.linear.y, w - r.angular.z, msg=node.msg_chi1)
            )
            self.inputs.drop_before(k)
            self.k += 1


class ObserverByWire:
    """The observer of the predictive law on the bus (``timing: by_wire``): ROS around
    :class:`core.by_wire.ByWireObserver`."""

    def __init__(self, node: EstimatorNode) -> None:
        from geometry_msgs.msg import Vector3Stamped
        from rclpy.clock import Clock as RclClock
        from rclpy.clock_type import ClockType
        from std_msgs.msg import Float64

        from ..core import safety
        from ..core.by_wire import ByWireObserver

        self.node = node
        self.bw = ByWireObserver(node.cfg)
        self.steady = RclClock(clock_type=ClockType.STEADY_TIME)
        self.logged: tuple[object, ...] = (0, 0, False, False)
        pub = node.create_publisher
        self.pub_state = pub(TwistStamped, topics.ESTIMATE_STATE, SENSOR_QOS)
        self.pub_sigma = pub(AccelStamped, topics.ESTIMATE_SIGMA, SENSOR_QOS)
        self.msg_state, self.msg_sigma = TwistStamped(), AccelStamped()

        def twist_of(m):
            return (m.twist.linear.x, m.twist.linear.y, m.twist.angular.z)

        for topic, kind, channel, pick in (
            (topics.TRACTOR_TWIST, TwistStamped, safety.TRACTOR_TWIST, twist_of),
            (topics.IMPLEMENT_TWIST, TwistStamped, safety.IMPLEMENT_TWIST, twist_of),
            (
                topics.TRACTOR_ACCEL,
                AccelStamped,
                safety.TRACTOR_ACCEL,
                lambda m: (m.accel.linear.y,),
            ),
            (topics.HITCH_ANGLE, Float64, safety.HITCH_ANGLE, lambda m: (m.data,)),
            (topics.ROAD_WHEEL, Float64, safety.ROAD_WHEEL_ANGLE, lambda m: (m.data,)),
        ):
            node.create_subscription(kind, topic, self._sample(channel, pick), SENSOR_QOS)
        node.create_subscription(
            Vector3Stamped, topics.COMMAND_STAMPED, self._on_command, SENSOR_QOS
        )
        node.create_subscription(Bool, topics.ENGAGED, self._on_engaged, CONFIG_QOS)
        node.create_subscription(
            TwistStamped, topics.REFERENCE_TWIST, self._on_reference, SENSOR_QOS
        )

    def _now_s(self) -> float:
        return self.steady.now().nanoseconds * 1e-9

    def _sample(self, channel: str, pick):
        def callback(msg) -> None:
            self.bw.on_sample(channel, pick(msg), self._now_s())

        return callback

    def _on_command(self, msg) -> None:
        self.bw.on_command(msg.vector.x, msg.vector.z, self._now_s())

    def _on_engaged(self, msg: Bool) -> None:
        self.bw.on_active(msg.data, self._now_s())

    def _on_reference(self, msg) -> None:
        bw = self.bw
        out = bw.on_reference((msg.twist.linear.y, msg.twist.angular.z), self._now_s())
        self._log_changes()
        if out is None:
            return
        e, stamp = out.estimate, msg.header.stamp
        state = twist(0.0, out.v_x_mps, float(e.v_y[0]), float(e.yaw_rate[0]), msg=self.msg_state)
        sigma = observer_sigma(0.0, e, self.msg_sigma)
        sigma.accel.angular.x = 1.0 if out.consistent else 0.0  # the verdict, with hysteresis
        node = self.node
        chi2 = observer_chi2(0.0, e, node.msg_chi2)
        chi1 = twist(0.0, 0.0, *out.chi1, msg=node.msg_chi1)
        for m in (state, sigma, chi2, chi1):
            m.header.stamp = stamp
        # State and uncertainty first: the controller acts on χ₂ with them.
        self.pub_state.publish(state)
        self.pub_sigma.publish(sigma)
        node.pub_chi2.publish(chi2)
        node.pub_chi1.publish(chi1)

    def _log_changes(self) -> None:
        bw = self.bw
        now = (
            bw.restarts['no_usable_input'],
            bw.restarts['implausible_state'],
            bw.degraded,
            bw.quarantined,
        )
        if now == self.logged:
            return
        log = self.node.get_logger()
        if now[:2] != self.logged[:2]:
            log.warning(
                f'observer restarted on its own (no usable input: {now[0]}, '
                f'implausible state: {now[1]} times); silent until the controller '
                're-arms'
            )
        if now[2] != self.logged[2]:
            if now[2]:
                log.warning(
                    'observer: sensors worse than their noise model (degraded); '
                    'the gate stays off until they are back within it'
                )
            else:
                log.info('observer: sensors within their noise model again')
        if not now[3] and self.logged[3]:
            log.info('observer: quarantine over, estimating')
        self.logged = now


def main(args: list[str] | None = None) -> int:
    return run(EstimatorNode, 'estimator_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
