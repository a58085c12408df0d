"""The control tick: the one definition shared by the offline simulator and the node graph.

A tick at ``t_k = k h`` runs these stages, each owned by one node in the ROS graph:

1. driver and steering-angle sensor (``steer_node``): the true road-wheel angle
   ``δ_d,k = SteerGenerator.sample(t_k)`` and its measurement;
2. the tractor's other sensors (``sim_node``): the measurements of ``x_k``, ``v_x`` and the
   lateral acceleration (doc/model.md §9; exact in the paper's world);
3. reference (``reference_node``): advanced from the previous measured driver sample to this
   one, at the speed measured at the previous tick, then ``r_k`` and
   ``ṙ_k = f_ref(r_k, δ_d,k)``;
4. estimator (``estimator_node``, ``hosm`` mode): update with ``e_k = x_k − r_k`` and the
   nominal error rate ``ν_{k−1}`` of the input applied at the previous tick;
5. controller (``controller_node``): ``u_k`` from the measurements, ``r_k``, ``ṙ_k`` and
   ``χ₂,k``; publishes ``ν_k`` for the estimator's next update;
6. plant (``sim_node``): the actuators turn ``u_k`` into the values applied in each RK4
   substep, ground truth ``δ_k``, then ``x_{k+1}`` by RK4 over ``h`` with the driver's true
   angle ramping from ``δ_d,k`` to ``δ_d,k+1`` (the steering wheel moves continuously; the
   driver model is sampled one tick ahead), at the prescribed speed and on the prescribed
   ground; the ideal tractor driven by the true inputs (the reference the tracking is judged
   against) advances alike.

Each stage is a small class here; :class:`ClosedLoop` chains them in that order. The same
classes run one vehicle (floats) or a batch of ``N`` true plants (``factors``: ``(N,)`` arrays,
the Monte Carlo study); what is the same for every sample of a batch (the driver, the speed,
the ground, the reference when the driver angle and the speed are measured exactly) stays a
scalar.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .actuators import Actuator
from .backend import BATCH, SCALAR, Backend
from .conditions import Conditions, Ground
from .control import Command, Controller, Measurement
from .errors import ConfigError
from .estimator import Estimate, HosmEstimator
from .maneuvers import SteerGenerator, SteerSample
from .params import Config
from .plant import (
    ZERO_STATE,
    PlantModel,
    Substeps,
    check_factors,
    implement_lateral_velocity,
)
from .reference import ReferenceModel, RefState, SpeedFilter, mean_driver_angle
from .sensors import DRIVER_CHANNELS, TRACTOR_CHANNELS, ChannelValues, Sensors
from .units import DEG

if TYPE_CHECKING:
    from .observer import ObserverEstimate


class DriverStage:
    """The driver and the steering-angle sensor (``steer_node``): the true road-wheel angle
    of tick ``k`` and its measurement."""

    def __init__(self, cfg: Config, seeds: Any = None, backend: Backend = SCALAR) -> None:
        self.generator = SteerGenerator(cfg.maneuver)
        self.sensors = Sensors(
            cfg.sensors, cfg.controller.period_s, seeds, backend, DRIVER_CHANNELS
        )

    def sample(self, t_s: float) -> tuple[SteerSample, Any]:
        """The driver at ``t_s`` and the measured road-wheel angle; call once per tick, in
        order (the sensor's stream is drawn in tick order)."""
        steer = self.generator.sample(t_s)
        if self.sensors.ideal:
            return steer, steer.road_wheel_rad
        return steer, self.sensors.measure_channel('road_wheel_angle', t_s, steer.road_wheel_rad)


class ReferenceStage:
    """Reference model with its state; output at ``δ_d,k`` then advance.

    ``backend``: floats, or ``(N,)`` arrays when each sample of a batch has its own
    measured driver angle and speed.
    """

    def __init__(self, cfg: Config, backend: Backend = SCALAR) -> None:
        self.model = ReferenceModel(cfg.vehicle, cfg.reference, cfg.scenario.v_x_mps, backend)
        self.max_step_s = cfg.plant.max_step_s
        self.h_s = cfg.controller.period_s
        self.first_order = cfg.plant.steer_hold == 'first_order'
        self.xp = backend
        self.r: RefState = (0.0, 0.0)
        self._last_delta: Any = None
        self.speed = SpeedFilter(cfg.reference.speed_filter_s, self.h_s)

    def follow(self, delta_d_rad: Any, v_x_mps: Any) -> tuple[RefState, RefState]:
        """The controller's reference at the next driver sample: advanced from the previous
        sample (the angle ramping to this one, or held) at the speed ``v_x_mps`` measured at
        the previous tick (filtered, :class:`~.reference.SpeedFilter`), then ``r_k`` and
        ``ṙ_k``. The first call only outputs."""
        v_x_mps = self.speed(v_x_mps)
        if self._last_delta is not None:
            self.advance(
                self.h_s, self._last_delta, delta_d_rad if self.first_order else None, v_x_mps
            )
        self._last_delta = delta_d_rad
        return self.output(delta_d_rad, v_x_mps)

    def output(self, delta_d_rad: Any, v_x_mps: Any = None) -> tuple[RefState, RefState]:
        return self.r, self.model.derivative(self.r, delta_d_rad, v_x_mps)

    def advance(
        self, h_s: float, delta_d_rad: Any, delta_d_next_rad: Any, v_x_mps: Any = None
    ) -> None:
        """Advance to the next tick; ``δ_d`` ramps to ``delta_d_next_rad`` (held if None);
        ``v_x_mps``: a held speed, one per substep (a list), or the model's."""
        self.r = self.model.step(
            self.r, h_s, delta_d_rad, self.max_step_s, delta_d_next_rad, v_x_mps
        )

    def retire(self, mask: Any) -> None:
        """Zero the state of the samples in ``mask`` (batch)."""
        where = self.xp.where
        self.r = (where(mask, 0.0, self.r[0]), where(mask, 0.0, self.r[1]))


class EstimatorStage:
    """Super-twisting estimator fed with ``e_k`` and the previous tick's ``ν``."""

    def __init__(self, cfg: Config, backend: Backend = SCALAR) -> None:
        self.estimator = HosmEstimator(cfg.estimator, backend)
        self.nu: tuple[Any, Any] = (0.0, 0.0)
        self.xp = backend

    def update(self, e_y: Any, e_z: Any, h_s: float) -> Estimate:
        return self.estimator.update(e_y, e_z, self.nu[0], self.nu[1], h_s)

    def set_input(self, nu_y: Any, nu_z: Any) -> None:
        self.nu = (nu_y, nu_z)

    def retire(self, mask: Any) -> None:
        """Zero the channels and the held ``ν`` of the samples in ``mask`` (batch)."""
        self.estimator.retire(mask)
        where = self.xp.where
        self.nu = (where(mask, 0.0, self.nu[0]), where(mask, 0.0, self.nu[1]))


class ObserverStage:
    """The lateral-velocity observer of the predictive law (``estimator_node``,
    :mod:`.observer`), with its own model of the actuators fed with the controller's
    commands, and the filtered speed it runs at.

    A channel's sample is fused when it is new: its value changed since the last one fused
    (a held or lost sample repeats the last value, on the simulated tractor and on a bus
    alike), or the channel is measured at every tick (``rate_hz`` 0). The offline run, the
    node in lockstep and by wire therefore fuse the same samples.

    ``backend``: floats for one vehicle, ``(N,)`` arrays for a batch of ``n``.
    """

    def __init__(self, cfg: Config, backend: Backend = SCALAR, n: int | None = None) -> None:
        from .observer import LateralObserver
        from .predictive import ActuatorModel

        self.n = 1 if n is None else n
        self.xp = backend
        self.observer = LateralObserver(cfg, self.n)
        self.actuators = ActuatorModel(cfg, self.n)
        self.speed = SpeedFilter(cfg.reference.speed_filter_s, cfg.controller.period_s)
        self.first_order = cfg.plant.steer_hold == 'first_order'
        self.every_tick = {
            name: getattr(cfg.sensors, name).rate_hz == 0.0 for name in OBSERVER_CHANNELS
        }
        self.v_x_mps: Any = None
        self._started = False
        self._applied: tuple[Any, Any] = (0.0, 0.0)
        self._delta_d: Any = 0.0
        self._last: dict[str, np.ndarray] = {}

    def update(
        self, measured: ChannelValues, arrived: Mapping[str, bool] | None = None
    ) -> 'ObserverEstimate':
        """The estimate at this tick: predicted over the last period with the applied input,
        then corrected with the channels that took a new sample. Sets :attr:`v_x_mps` (the
        filtered measured speed).

        ``arrived`` (on a bus): per channel of :data:`OBSERVER_CHANNELS`, whether a sample
        arrived since the last update; one that did not is not fused, whatever its rate."""
        self.v_x_mps = self.speed(measured.tractor_v_x)
        obs = self.observer
        if self._started:
            # The driver's angle over the period, as the plant's hold gives it (ramping from
            # the last sample to this one, or held).
            dc, mz = self.actuators.applied_behind()  # the filter's time: the angle's
            delta = mean_driver_angle(
                np.asarray(self._delta_d, float),
                np.asarray(measured.road_wheel_angle, float),
                self.first_order,
            )
            obs.set_input(delta + dc, mz)
            obs.predict(self.v_x_mps)
        self._started = True
        values = {
            name: np.broadcast_to(np.asarray(getattr(measured, name), float), (self.n,))
            for name in OBSERVER_CHANNELS
        }
        fresh = {}
        for name, v in values.items():
            last = self._last.get(name)
            fresh[name] = True if self.every_tick[name] or last is None else v != last
            if arrived is not None and not arrived[name]:
                fresh[name] = np.zeros(self.n, dtype=bool)
        self._last = {name: v.copy() for name, v in values.items()}
        obs.update(values, fresh)
        return obs.estimate()

    def coast(self) -> None:
        """One period predicted with the input in flight and no measurement (a bus period
        whose update was skipped: the filter stays on time and its uncertainty grows)."""
        if not self._started:
            return
        dc, mz = self.actuators.applied_behind()
        self.observer.set_input(np.asarray(self._delta_d, float) + dc, mz)
        self.observer.predict(self.v_x_mps)

    def restart(self, measured: ChannelValues) -> None:
        """Start the filter afresh at the measured tractor motion (after a gap: it has not
        been propagated meanwhile); the actuator model keeps the commands in flight."""
        start = np.zeros((self.n, 8))
        start[:, 0] = measured.tractor_v_y
        start[:, 1] = measured.tractor_yaw_rate
        start[:, 2] = measured.implement_yaw_rate
        start[:, 3] = measured.hitch_angle
        self.observer.reset(np.ones(self.n, dtype=bool), start)
        self.speed.reset()
        self._started = False
        self._last = {}

    def set_commands(self, delta_d_rad: Any, delta_c_rad: Any, yaw_moment_nm: Any) -> None:
        """The controller's commands of this tick and the driver's measured angle: the
        observer's input over the coming period (the modelled actuator outputs)."""
        self._applied = self.actuators.push(delta_c_rad, yaw_moment_nm)
        self._delta_d = delta_d_rad

    def retire(self, mask: Any) -> None:
        self.observer.retire(mask)
        self.actuators.retire(mask)


OBSERVER_CHANNELS = (
    'tractor_v_y',
    'tractor_yaw_rate',
    'implement_yaw_rate',
    'hitch_angle',
    'tractor_a_y',
    'implement_v_y',
)
"""The channels the observer fuses (:data:`.observer.MEASURED`); the speed and the driver's
angle are inputs of its model."""


def scalar_estimate(est: Any) -> Any:
    """An :class:`~.observer.ObserverEstimate` of one vehicle with floats."""
    return type(est)(*(float(v[0]) if v.dtype != bool else bool(v[0]) for v in est))


class GroundTruth(NamedTuple):
    """Lumped uncertainty ``δ = ė_true − ν`` per channel (m/s², rad/s²)."""

    delta_y: Any
    delta_z: Any


class Applied(NamedTuple):
    """What the actuators apply over one tick: a value per plant substep (the first is the
    one reported for the tick)."""

    afs_angle_rad: list[Any]
    afs_force_n: list[Any]
    yaw_moment_nm: list[Any]


class PlantStage:
    """The true tractor–implement with its actuators, on the prescribed speed and ground.

    Parameters
    ----------
    cfg
        The run; without ``factors`` its true plant is ``cfg.true_vehicle``.
    factors
        ``(N, 7)`` factors of ``N`` true plants (``cfg.vehicle`` scaled by each row): the
        state components become ``(N,)`` arrays.
    """

    def __init__(self, cfg: Config, factors: Any = None) -> None:
        v_x = cfg.scenario.v_x_mps
        if factors is None:
            self.true = PlantModel(cfg.true_vehicle, v_x)
            self.x: tuple[Any, ...] = ZERO_STATE
            zero: Any = 0.0
        else:
            self.true = PlantModel(cfg.vehicle, v_x, factors)
            self.x = tuple(np.zeros(self.true.size) for _ in ZERO_STATE)
            zero = np.zeros(self.true.size)
        self.xp = self.true.xp
        self.nominal = PlantModel(cfg.vehicle, v_x, backend=self.xp)
        self.vehicle = cfg.vehicle
        self.form = cfg.plant.form
        self.max_step_s = cfg.plant.max_step_s
        self.h_s = cfg.controller.period_s
        self.n_sub = PlantModel.substep_count(self.h_s, self.max_step_s)
        dt = self.h_s / self.n_sub
        self.conditions = Conditions(cfg)
        a, lim = cfg.actuators, cfg.controller.limits
        self.afs = Actuator(
            a.afs.lag_s,
            a.afs.dead_time_s,
            a.afs.dead_band_deg * DEG,
            lim.afs_angle_max_deg * DEG,
            dt,
            self.xp,
            zero,
        )
        self.rtv = Actuator(
            a.rtv.lag_s,
            a.rtv.dead_time_s,
            a.rtv.dead_band_nm,
            lim.yaw_moment_max_nm,
            dt,
            self.xp,
            zero,
        )
        if self.form == 'force' and not self.afs.ideal:
            raise ConfigError(
                'actuators.afs: a steering actuator model needs plant.form: '
                'angle (the force form has no steer angle to delay)'
            )
        self.ideal_actuators = self.afs.ideal and self.rtv.ideal
        self._t_s = 0.0
        self._ground = self.conditions.terrain.at(0.0)
        self._prev_applied: tuple[Any, Any, Any] = (zero, zero, zero)  # δ_c, Δ_f, M_z
        self._delta_d_end = 0.0  # the driver's angle at the end of the last tick

    @property
    def ground(self) -> Ground:
        """The ground under the tractor at the current tick."""
        return self._ground

    @property
    def v_x_mps(self) -> float:
        """The true speed at the current tick."""
        return self.conditions.speed(self._t_s)

    def measurement(self) -> Measurement:
        """The true state in the controller's terms (the paper's exact measurement)."""
        x = self.x
        return Measurement(x[0], x[1], x[2], x[3])

    def truth(self, delta_d_rad: float | None = None) -> ChannelValues:
        """The true value of every measured channel at the current tick (doc/model.md §9).

        The lateral specific force is that of the state now with the inputs applied just
        before (what an accelerometer reads at the start of the tick; the driver's angle at
        the end of the last tick's ramp, zero at the start, where the steering wheel rests):
        ``a_y = v̇_y + v_x ω_t − g sin φ sin(ψ_s − ψ)``. ``delta_d_rad``: the driver's angle
        of this tick, for the road-wheel channel (default: that end of the ramp).
        """
        x = self.x
        vx = self.v_x_mps
        g = self._ground
        dc, force, mz = self._prev_applied
        delta_f, f_in = self._inputs(self._delta_d_end, dc, force)
        acc = self.true.accelerations(
            x[0],
            x[1],
            x[2],
            x[3],
            delta_f,
            f_in,
            mz,
            vx,
            g.friction_factor,
            g.g_slope_mps2,
            x[4],
            g.downhill_heading_rad,
        )
        a_y = acc[0] + vx * x[1]
        if g.g_slope_mps2:
            a_y = a_y - g.g_slope_mps2 * self.xp.sin(g.downhill_heading_rad - x[4])
        return ChannelValues(
            vx,
            x[0],
            x[1],
            a_y,
            implement_lateral_velocity(x, self.vehicle, vx),
            x[2],
            x[3],
            self._delta_d_end if delta_d_rad is None else delta_d_rad,
        )

    def _inputs(self, delta_d_rad: Any, delta_c_rad: Any, afs_force_n: Any) -> tuple[Any, Any]:
        if self.form == 'angle':
            return delta_d_rad + delta_c_rad, 0.0
        return delta_d_rad, afs_force_n

    def actuate(self, delta_c_rad: Any, afs_force_n: Any, yaw_moment_nm: Any) -> Applied:
        """The actuators' outputs over the coming tick for the commands of this one.

        ``afs_force_n`` (the law's ``Δ_f`` as the nominal tire sees it) is applied directly in
        the force form; in the angle form the plant feels ``δ_c`` through its own tire.
        """
        n = self.n_sub
        if self.form == 'angle':
            dc = self.afs.substeps(delta_c_rad, n)
            force = [0.0] * n
        else:
            dc = [0.0] * n
            force = self.afs.substeps(afs_force_n, n) if not self.afs.ideal else [afs_force_n] * n
        mz = self.rtv.substeps(yaw_moment_nm, n)
        return Applied(dc, force, mz)

    def ground_truth(
        self,
        delta_d_rad: float,
        delta_c_rad: Any,
        afs_force_n: Any,
        yaw_moment_nm: Any,
        phi: tuple[Any, Any] | None = None,
        applied: Applied | None = None,
    ) -> GroundTruth:
        """``δ`` at ``x_k``: true ``(v̇_y, ω̇_t)`` minus the nominal ``φ(x) + G u``.

        ``u`` is the law's command (``afs_force_n``: its ``Δ_f`` as the nominal tire sees it,
        the ``u`` that entered ``ν``); the true plant feels what the actuators apply
        (``applied``: their first substep; the command itself if ``None``). ``phi``: ``φ(x_k)``
        if the caller has it (the law evaluated it at the same measured state), else it is
        computed here from the true state.
        """
        x = self.x
        if applied is not None:
            delta_c_rad_true, force_true, mz_true = (
                applied.afs_angle_rad[0],
                applied.afs_force_n[0],
                applied.yaw_moment_nm[0],
            )
        else:
            delta_c_rad_true, force_true, mz_true = delta_c_rad, afs_force_n, yaw_moment_nm
        delta_f, force = self._inputs(delta_d_rad, delta_c_rad_true, force_true)
        g = self._ground
        if self.conditions.trivial:
            a = self.true.accelerations(x[0], x[1], x[2], x[3], delta_f, force, mz_true)
        else:
            a = self.true.accelerations(
                x[0],
                x[1],
                x[2],
                x[3],
                delta_f,
                force,
                mz_true,
                self.v_x_mps,
                g.friction_factor,
                g.g_slope_mps2,
                x[4],
                g.downhill_heading_rad,
            )
        if phi is None:
            phi = self.nominal.drift(x[0], x[1], x[2], x[3], delta_d_rad, self.v_x_mps)
        gu = self.nominal.input_effect(afs_force_n, yaw_moment_nm)
        return GroundTruth(a[0] - phi[0] - gu[0], a[1] - phi[1] - gu[1])

    def retire(self, mask: Any) -> None:
        """Zero the states of the samples in ``mask`` (batch: diverged, no longer run)."""
        where = self.xp.where
        self.x = tuple(where(mask, 0.0, c) for c in self.x)
        self.afs.retire(mask)
        self.rtv.retire(mask)
        self._prev_applied = tuple(
            where(mask, 0.0, v)  # type: ignore[assignment]
            for v in self._prev_applied
        )

    def advance(
        self,
        h_s: float,
        delta_d_rad: float,
        delta_d_next_rad: float,
        delta_c_rad: Any,
        afs_force_n: Any,
        yaw_moment_nm: Any,
        applied: Applied | None = None,
    ) -> None:
        """Integrate over one tick: the actuators' outputs (``applied``, or the commands held
        when ``None``), the driver's angle ramping to the next sample (the steering wheel
        moves continuously; only the controller samples it), speed and ground per substep."""
        cond = self.conditions
        ideal = applied is None or self.ideal_actuators
        if ideal and cond.trivial:
            delta_f, force = self._inputs(delta_d_rad, delta_c_rad, afs_force_n)
            delta_f_end = delta_f + (delta_d_next_rad - delta_d_rad)
            self.x = self.true.step(
                self.x, h_s, delta_f, force, yaw_moment_nm, self.max_step_s, delta_f_end
            )
            if applied is not None:
                self._prev_applied = (
                    applied.afs_angle_rad[-1],
                    applied.afs_force_n[-1],
                    applied.yaw_moment_nm[-1],
                )
        else:
            if applied is None:
                applied = Applied(
                    [delta_c_rad] * self.n_sub,
                    [afs_force_n] * self.n_sub,
                    [yaw_moment_nm] * self.n_sub,
                )
            dt = h_s / self.n_sub
            vx, mu, gs, down = cond.substeps(self._t_s, dt, self.n_sub)
            ground = cond.terrain.trivial
            subs = Substeps(
                v_x_mps=vx,
                friction=() if ground else mu,
                g_slope_mps2=() if ground else gs,
                downhill_rad=() if ground else down,
                afs_force_n=applied.afs_force_n,
                yaw_moment_nm=applied.yaw_moment_nm,
                afs_angle_rad=applied.afs_angle_rad if self.form == 'angle' else [0.0] * self.n_sub,
            )
            self.x = self.true.step(
                self.x, h_s, delta_d_rad, 0.0, 0.0, self.max_step_s, delta_d_next_rad, subs
            )
            self._prev_applied = (
                applied.afs_angle_rad[-1],
                applied.afs_force_n[-1],
                applied.yaw_moment_nm[-1],
            )
        self._t_s += h_s
        self._delta_d_end = delta_d_next_rad
        self._ground = cond.terrain.at(self._t_s)


class TickRecord(NamedTuple):
    """Everything one tick produced (SI units; per-sample values are ``(N,)`` in a batch)."""

    t_s: float
    steer: SteerSample
    x: tuple[Any, ...]
    r: RefState
    r_dot: RefState
    estimate: Estimate
    command: Command
    truth: GroundTruth
    measured: ChannelValues
    true_channels: ChannelValues
    applied: tuple[Any, Any]
    """``(δ_c, M_z)`` the actuators applied at the start of the tick."""
    ground: Ground
    r_true: RefState
    """The ideal tractor driven by the true driver angle at the true speed."""
    used: Measurement
    """The state the controller used: the measurement, or the observer's estimate."""


ZERO_ESTIMATE = Estimate(0.0, 0.0, 0.0, 0.0)


class ClosedLoop:
    """The stages chained in tick order: the executable specification of a tick.

    Parameters
    ----------
    cfg
        The run.
    factors
        ``None``: one vehicle, the true plant of ``cfg``. An ``(N, 7)`` factor array: ``N``
        true plants ticked together (:data:`~.plant.FACTOR_NAMES`), each sample exactly the
        single run of its factors.
    seeds
        Measurement-noise seeds: an int for one vehicle (default ``cfg.sensors.seed``), or
        ``N`` ints, one per sample of a batch (default: ``cfg.sensors.seed`` for all).
    """

    def __init__(self, cfg: Config, factors: Any = None, seeds: Any = None) -> None:
        self.cfg = cfg
        self.h_s = cfg.controller.period_s
        if factors is not None:
            factors = check_factors(factors)
        self.n = None if factors is None else factors.shape[0]
        xp = SCALAR if factors is None else BATCH
        if seeds is None:
            seeds = cfg.sensors.seed if self.n is None else np.full(self.n, cfg.sensors.seed)
        self.seeds = seeds
        self.driver = DriverStage(cfg, seeds, xp)
        self.sensors = Sensors(cfg.sensors, self.h_s, seeds, xp, TRACTOR_CHANNELS)
        # The controller's reference sees the measured driver angle and speed; when both are
        # exact it is the ideal tractor of the true inputs, the same for every sample.
        self.exact_reference_inputs = exact_reference_inputs(cfg)
        self.reference = ReferenceStage(cfg, SCALAR if self.exact_reference_inputs else xp)
        self.reference_true = ReferenceStage(cfg)
        self.estimator = EstimatorStage(cfg, xp)
        self.predictive = cfg.controller.mode == 'predictive'
        self.observer = ObserverStage(cfg, xp, self.n) if self.predictive else None
        self.plant = PlantStage(cfg, factors)
        self.first_order_steer = cfg.plant.steer_hold == 'first_order'
        self.controller = Controller(
            cfg.controller,
            self.plant.nominal,
            self.reference.model,
            cfg.plant.form,
            cfg.plant.max_step_s,
            self.first_order_steer,
            self.n,
            predictive_law(cfg, self.n),
        )
        self.k = 0
        self._driver_next = self.driver.sample(0.0)
        self._v_x_prev: Any = None

    def tick(self) -> TickRecord:
        h = self.h_s
        t = self.k * h
        # The driver's steering is sampled one tick ahead: the plant and the reference see
        # it move linearly between samples (first-order hold).
        steer, dd_meas = self._driver_next
        self._driver_next = self.driver.sample((self.k + 1) * h)
        delta_d = steer.road_wheel_rad
        delta_d_next = self._driver_next[0].road_wheel_rad if self.first_order_steer else delta_d
        plant = self.plant
        true_ch = plant.truth(delta_d)
        meas = self.sensors.measure(t, true_ch)._replace(road_wheel_angle=dd_meas)
        # The reference of tick k, at the speed measured at tick k - 1 (the first: tick 0).
        v_x_ref = meas.tractor_v_x if self._v_x_prev is None else self._v_x_prev
        self._v_x_prev = meas.tractor_v_x
        r, r_dot = self.reference.follow(dd_meas, v_x_ref)
        m = Measurement(
            meas.tractor_v_y,
            meas.tractor_yaw_rate,
            meas.implement_yaw_rate,
            meas.hitch_angle,
            meas.tractor_v_x,
        )
        obs = None
        if self.observer is not None:
            obs = self.observer.update(meas)
            if self.n is None:
                obs = scalar_estimate(obs)
            # The observer's tractor motion; the implement as measured (what controller_node
            # receives).
            m = Measurement(
                obs.v_y,
                obs.yaw_rate,
                m.implement_yaw_rate_rps,
                m.hitch_angle_rad,
                self.observer.v_x_mps,
            )
            est = Estimate(obs.v_y - r[0], obs.d_y, obs.yaw_rate - r[1], obs.d_z)
        elif self.cfg.controller.mode == 'hosm':
            est = self.estimator.update(m.v_y_mps - r[0], m.yaw_rate_rps - r[1], h)
        else:
            est = ZERO_ESTIMATE
        cmd = self.controller.compute(m, dd_meas, r, r_dot, (est.chi2_y, est.chi2_z), obs)
        self.estimator.set_input(cmd.nu_y, cmd.nu_z)
        if self.observer is not None:
            self.observer.set_commands(dd_meas, cmd.delta_c_rad, cmd.yaw_moment_nm)
        applied = plant.actuate(cmd.delta_c_rad, cmd.afs_force_n, cmd.yaw_moment_nm)
        phi = (
            (cmd.phi_y, cmd.phi_z)
            if self.sensors.ideal and self.driver.sensors.ideal and obs is None
            else None
        )
        truth = plant.ground_truth(
            delta_d, cmd.delta_c_rad, cmd.afs_force_n, cmd.yaw_moment_nm, phi, applied
        )
        r_true = r if self.exact_reference_inputs else self.reference_true.r
        record = TickRecord(
            t,
            steer,
            plant.x,
            r,
            r_dot,
            est,
            cmd,
            truth,
            meas,
            true_ch,
            (applied.afs_angle_rad[0], applied.yaw_moment_nm[0]),
            plant.ground,
            r_true,
            m,
        )
        if not self.exact_reference_inputs:
            # The ideal tractor of the true inputs, at the true speed per substep.
            vx_true = (
                None
                if plant.conditions.speed.constant
                else plant.conditions.substeps(t, h / plant.n_sub, plant.n_sub)[0]
            )
            self.reference_true.advance(h, delta_d, delta_d_next, vx_true)
        plant.advance(
            h, delta_d, delta_d_next, cmd.delta_c_rad, cmd.afs_force_n, cmd.yaw_moment_nm, applied
        )
        self.k += 1
        return record

    def retire(self, mask: Any) -> None:
        """Zero every per-sample state of the samples in ``mask`` (batch: diverged, no longer
        meaningful), so that they stay finite while the others run on."""
        self.plant.retire(mask)
        self.estimator.retire(mask)
        self.controller.retire(mask)
        if self.observer is not None:
            self.observer.retire(mask)
        self.sensors.retire(mask)
        self.driver.sensors.retire(mask)
        if self.reference.xp.batched:
            self.reference.retire(mask)


def predictive_law(cfg: Config, n: int | None = None) -> Any:
    """The predictive law for ``n`` vehicles (one for ``None``) in that mode, else None."""
    if cfg.controller.mode != 'predictive':
        return None
    from .predictive import PredictiveLaw

    return PredictiveLaw(cfg, 1 if n is None else n)


def exact_reference_inputs(cfg: Config) -> bool:
    """Whether the controller's reference gets the true driver angle and speed: exact
    steering-angle and speed sensors and a constant speed. Its reference is then the ideal
    tractor of the true inputs, which the tracking is judged against."""
    from .conditions import SpeedProfile

    s = cfg.sensors
    exact = Sensors(s, cfg.controller.period_s, channels=('road_wheel_angle', 'tractor_v_x'))
    return exact.ideal and SpeedProfile(cfg.scenario).constant
