"""estimator_node: the two super-twisting estimators (MODEL §6, §7).

Tick k needs tractor/twist and reference/twist stamped t_k (for e_k) and, from k = 1 on, the
controller's nominal error rate ν_{k−1} (controller/nominal_error_rate). It publishes χ₁ on
estimator/chi1 (TwistStamped: linear.y = χ₁,y ≈ e_y, angular.z = χ₁,z ≈ e_z) and χ₂ on
estimator/chi2 (AccelStamped: linear.y = χ₂,y ≈ δ_y, angular.z = χ₂,z ≈ δ_z), stamped t_k.
"""

from __future__ import annotations


from . import ros_common as rc
from .core.tick import EstimatorStage

STAMPED = (rc.TRACTOR_TWIST, rc.REFERENCE_TWIST, rc.NOMINAL_RATE)


class EstimatorNode(rc.GraphNode):
    """Super-twisting (HOSM) estimator of the lumped uncertainty, both channels."""

    def __init__(self, **kwargs) -> None:
        super().__init__('estimator_node', **kwargs)
        self.cfg = rc.declare_config(self)
        self.h = self.cfg.controller.period_s
        self.stage = EstimatorStage(self.cfg)
        self.k = 0
        self.inputs = rc.TickInputs(self.h, STAMPED, ())
        self.pub_chi1 = self.create_publisher(rc.TwistStamped, rc.ESTIMATE_CHI1, rc.TICK_QOS)
        self.pub_chi2 = self.create_publisher(rc.AccelStamped, rc.ESTIMATE_CHI2, rc.TICK_QOS)
        for topic, kind in ((rc.TRACTOR_TWIST, rc.TwistStamped),
                            (rc.REFERENCE_TWIST, rc.TwistStamped),
                            (rc.NOMINAL_RATE, rc.AccelStamped)):
            self.create_subscription(kind, topic, self._on(topic), rc.TICK_QOS)

    def _on(self, topic: str):
        def callback(msg) -> None:
            self.inputs.put_stamped(topic, msg)
            self._process()
        return callback

    def _process(self) -> None:
        while self.inputs.has(self.k, STAMPED[:2]) and (
                self.k == 0 or self.inputs.has(self.k - 1, (rc.NOMINAL_RATE,))):
            k = self.k
            if k > 0:
                nu = self.inputs.get(rc.NOMINAL_RATE, k - 1).accel
                self.stage.set_input(nu.linear.y, nu.angular.z)
            x = self.inputs.get(rc.TRACTOR_TWIST, k).twist
            r = self.inputs.get(rc.REFERENCE_TWIST, k).twist
            est = self.stage.update(x.linear.y - r.linear.y, x.angular.z - r.angular.z, self.h)
            t = k * self.h
            self.pub_chi1.publish(rc.twist(t, 0.0, est.chi1_y, est.chi1_z))
            self.pub_chi2.publish(rc.accel(t, est.chi2_y, est.chi2_z))
            self.inputs.drop_before(k)
            self.k += 1


def main(args: list[str] | None = None) -> int:
    return rc.run(EstimatorNode, 'estimator_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
