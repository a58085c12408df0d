"""controller_node: the control law (none, pi, hosm, sampled, predictive) and the actuator
limits.

Tick k needs tractor/twist, implement/twist, hitch_angle, driver/road_wheel_angle,
reference/twist and reference/accel of tick k (and estimator/chi2 in hosm mode; in predictive
mode estimator/chi2, estimator/chi2_std and estimator/tractor_twist, the observer's). It
publishes
the by-wire commands afs/steer_angle_cmd (rad) and rtv/yaw_moment_cmd (N m) and the applied AFS
force afs/lateral_force (N) as std_msgs/Float64, the tracking error (TwistStamped) and the
nominal error rate ν for the estimator (AccelStamped).

With ``timing: by_wire`` (by-wire operation on a tractor) it evaluates the law once per bus
sample with the latest inputs, and every command passes the safety gate (core/safety.py,
core/by_wire.py, by_wire.py): plausibility checks and per-input staleness watchdogs, speed
threshold, engagement through the ``~/engage`` service (std_srvs/SetBool), magnitude and rate
limits, ramps to zero outside ENGAGED, a watchdog command every period while the bus is
silent. Gate state and counters go to /diagnostics at least every second and on every change;
controller/engaged (Bool, latched) tells the estimator when to run. On SIGINT/SIGTERM or its
own fatal error it ramps both commands to zero at the rate limits and publishes the final 0.0
before it exits.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import AccelStamped, TwistStamped
from std_msgs.msg import Float64

from ..core.control import Controller, Measurement
from ..core.observer import ObserverEstimate
from ..core.plant import PlantModel
from ..core.reference import ReferenceModel
from ..core.rows import TickInputs
from ..core.tick import ZERO_ESTIMATE, predictive_law
from ..core.topics import (
    AFS_ANGLE_CMD,
    AFS_FORCE,
    ESTIMATE_CHI2,
    ESTIMATE_SIGMA,
    ESTIMATE_STATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    NOMINAL_RATE,
    REFERENCE_ACCEL,
    REFERENCE_TWIST,
    ROAD_WHEEL,
    RTV_MOMENT_CMD,
    TRACKING_ERROR,
    TRACTOR_TWIST,
)
from ..ros.convert import accel, float64, twist
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import TIMING_OPTIONS, declare_config, declare_options, require
from ..ros.qos import TICK_QOS

OPTIONS = TIMING_OPTIONS
"""Node options ``{name: (default, description)}`` (besides the shared configuration)."""


class ControllerNode(GraphNode):
    """Tracking controller: by-wire AFS steer angle and RTV yaw moment commands."""

    OPTIONS = TIMING_OPTIONS
    CORE_PARAMETERS = True  # declares every parameter of the shared configuration

    ORDERLY_STOP = True  # ros_common.run: own signal handling, then orderly_stop()

    def __init__(self, **kwargs) -> None:
        self.by_wire = None
        super().__init__('controller_node', **kwargs)
        cfg = self.cfg = declare_config(self)
        self.h = cfg.controller.period_s
        v_x = cfg.scenario.v_x_mps
        self.controller = Controller(
            cfg.controller,
            PlantModel(cfg.vehicle, v_x),
            ReferenceModel(cfg.vehicle, cfg.reference, v_x),
            cfg.plant.form,
            cfg.plant.max_step_s,
            cfg.plant.steer_hold == 'first_order',
            predictive=predictive_law(cfg),
        )
        self.hosm = cfg.controller.mode == 'hosm'
        self.predictive = cfg.controller.mode == 'predictive'
        opt = declare_options(self, TIMING_OPTIONS)
        require(
            opt['timing'] in ('tick', 'by_wire'),
            'timing',
            f"must be 'tick' or 'by_wire', got {opt['timing']!r}",
        )
        if opt['timing'] == 'by_wire':
            require(
                cfg.plant.form == 'angle',
                'plant.form',
                "by-wire operation commands a steer angle: must be 'angle'",
            )
            from .by_wire import ByWireTick

            self.by_wire = ByWireTick(self)
            return
        self.stamped = (
            (TRACTOR_TWIST, IMPLEMENT_TWIST, REFERENCE_TWIST, REFERENCE_ACCEL)
            + ((ESTIMATE_CHI2,) if self.hosm else ())
            + ((ESTIMATE_CHI2, ESTIMATE_SIGMA, ESTIMATE_STATE) if self.predictive else ())
        )
        ordered = (HITCH_ANGLE, ROAD_WHEEL)
        self.inputs = TickInputs(self.h, self.stamped, ordered)
        self.k = 0
        self.pub_afs = self.create_publisher(Float64, AFS_ANGLE_CMD, TICK_QOS)
        self.pub_rtv = self.create_publisher(Float64, RTV_MOMENT_CMD, TICK_QOS)
        self.pub_force = self.create_publisher(Float64, AFS_FORCE, TICK_QOS)
        self.pub_error = self.create_publisher(TwistStamped, TRACKING_ERROR, TICK_QOS)
        self.pub_nu = self.create_publisher(AccelStamped, NOMINAL_RATE, TICK_QOS)
        self.msg_nu, self.msg_error = AccelStamped(), TwistStamped()
        kinds = {
            TRACTOR_TWIST: TwistStamped,
            IMPLEMENT_TWIST: TwistStamped,
            REFERENCE_TWIST: TwistStamped,
            REFERENCE_ACCEL: AccelStamped,
            ESTIMATE_CHI2: AccelStamped,
            ESTIMATE_SIGMA: AccelStamped,
            ESTIMATE_STATE: TwistStamped,
        }
        for topic in self.stamped:
            self.create_subscription(kinds[topic], topic, self._stamped(topic), TICK_QOS)
        for topic in ordered:
            self.create_subscription(Float64, topic, self._ordered(topic), TICK_QOS)
        self.publish_config(cfg)

    def request_stop(self) -> None:
        """A signal arrived: by-wire, the commands start ramping to zero at once."""
        if self.by_wire is not None:
            self.by_wire.request_stop()

    def orderly_stop(self) -> None:
        """Before the node is destroyed: by-wire, ramp to zero and publish the final 0.0."""
        if self.by_wire is not None:
            self.by_wire.orderly_stop()

    def _stamped(self, topic: str):
        def callback(msg) -> None:
            self.inputs.put_stamped(topic, msg)
            self._process()

        return callback

    def _ordered(self, topic: str):
        def callback(msg: Float64) -> None:
            self.inputs.put_ordered(topic, msg.data)
            self._process()

        return callback

    def _process(self) -> None:
        while self.inputs.has(self.k):
            k = self.k
            get = self.inputs.get
            x = get(TRACTOR_TWIST, k).twist
            m = Measurement(
                x.linear.y,
                x.angular.z,
                get(IMPLEMENT_TWIST, k).twist.angular.z,
                get(HITCH_ANGLE, k),
                x.linear.x,
            )
            r = get(REFERENCE_TWIST, k).twist
            r_dot = get(REFERENCE_ACCEL, k).accel
            observer = None
            if self.hosm or self.predictive:
                chi2 = get(ESTIMATE_CHI2, k).accel
                chi = (chi2.linear.y, chi2.angular.z)
            else:
                chi = (ZERO_ESTIMATE.chi2_y, ZERO_ESTIMATE.chi2_z)
            if self.predictive:
                observer, m = observer_estimate(
                    get(ESTIMATE_STATE, k).twist,
                    get(ESTIMATE_CHI2, k).accel,
                    get(ESTIMATE_SIGMA, k).accel,
                    m,
                )
            cmd = self.controller.compute(
                m,
                get(ROAD_WHEEL, k),
                (r.linear.y, r.angular.z),
                (r_dot.linear.y, r_dot.angular.z),
                chi,
                observer,
            )
            t = k * self.h
            # The plant's inputs first (it waits for them), then the estimator's ν.
            self.pub_force.publish(float64(cmd.afs_force_n))
            self.pub_afs.publish(float64(cmd.delta_c_rad))
            self.pub_rtv.publish(float64(cmd.yaw_moment_nm))
            self.pub_nu.publish(accel(t, cmd.nu_y, cmd.nu_z, self.msg_nu))
            self.pub_error.publish(twist(t, 0.0, cmd.e_y_mps, cmd.e_z_rps, msg=self.msg_error))
            self.inputs.drop_before(k + 1)
            self.k += 1


def observer_estimate(state, chi2, sigma, m: Measurement) -> tuple[ObserverEstimate, Measurement]:
    """The observer's estimate as estimator_node published it (estimator/tractor_twist, chi2,
    chi2_std), and the measurement the law then uses: the observer's tractor motion at its
    filtered speed, the implement as measured."""
    est = ObserverEstimate(
        state.linear.y,
        state.angular.z,
        m.implement_yaw_rate_rps,
        m.hitch_angle_rad,
        chi2.linear.y,
        chi2.angular.z,
        math.nan,  # type: ignore[arg-type]  # floats in a single run
        sigma.linear.y,
        sigma.angular.z,
        sigma.linear.x,
        sigma.angular.x > 0.5,
        chi2.angular.y,
        sigma.angular.y,
    )
    return est, Measurement(
        state.linear.y, state.angular.z, m.implement_yaw_rate_rps, m.hitch_angle_rad, state.linear.x
    )


def main(args: list[str] | None = None) -> int:
    return run(ControllerNode, 'controller_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
