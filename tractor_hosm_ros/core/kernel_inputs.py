"""The inputs of the kernels (:mod:`.kernels`), unpacked from the records of a run: the law's
and the run's constants, the driver's and the field's values of a block of ticks, and the
sensors' and actuators' parameters and memories with their random numbers."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import kernels as K
from .conditions import Conditions
from .maneuvers import SteerGenerator
from .metrics import T_SETTLE_S
from .params import Config
from .plant import PlantModel
from .units import DEG

KERNEL_MODES = {
    'none': K.MODE_NONE,
    'pi': K.MODE_PI,
    'hosm': K.MODE_HOSM,
    'sampled': K.MODE_SAMPLED,
}
"""The laws the kernels run (``controller.mode`` → its number)."""


def law_constants(cfg: Config) -> np.ndarray:
    """The law's and the estimator's parameters in :mod:`.kernels`' layout."""
    c, e = cfg.controller, cfg.estimator
    lim = c.limits
    tire = cfg.vehicle.front_tire
    out = np.zeros(K.LAW_SIZE)
    out[K.L_MODE] = KERNEL_MODES[c.mode]
    out[[K.L_KPY, K.L_KIY, K.L_KPZ, K.L_KIZ]] = c.k_p_y, c.k_i_y, c.k_p_z, c.k_i_z
    out[K.L_AFS_MAX] = lim.afs_angle_max_deg * DEG
    out[K.L_AFS_STEP] = lim.afs_rate_max_deg_s * DEG * c.period_s
    out[K.L_MZ_MAX] = lim.yaw_moment_max_nm
    out[K.L_MZ_STEP] = lim.yaw_moment_rate_max_nm_s * c.period_s
    out[[K.L_TB, K.L_TC, K.L_TD, K.L_TAMAX]] = tire.b, tire.c, tire.d_n, tire.alpha_max_rad
    out[K.L_FORCE_FORM] = cfg.plant.form == 'force'
    out[[K.L_L1Y, K.L_L2Y, K.L_L1Z, K.L_L2Z]] = e.lambda1_y, e.lambda2_y, e.lambda1_z, e.lambda2_z
    out[K.L_IMPLICIT] = e.discretisation == 'implicit'
    out[K.L_NEWTON] = c.newton_steps
    return out


def run_constants(
    cfg: Config, exact_reference: bool, bounds: tuple[float, float, float]
) -> np.ndarray:
    """The run's scalars; ``bounds``: the model's validity, ``|v_y|``, yaw rates and hitch
    angle (:func:`.simulate.validity_bounds`)."""
    h = cfg.controller.period_s
    tau = cfg.reference.speed_filter_s
    out = np.zeros(K.RUN_SIZE)
    out[K.U_H] = h
    out[K.U_NSUB] = PlantModel.substep_count(h, cfg.plant.max_step_s)
    out[K.U_MAX_STEP] = cfg.plant.max_step_s
    out[K.U_FIRST_ORDER] = cfg.plant.steer_hold == 'first_order'
    out[K.U_SPEED_A] = 1.0 - np.exp(-h / tau) if tau > 0.0 else 1.0
    out[K.U_EXACT_REF] = exact_reference
    out[K.U_VX0] = cfg.scenario.v_x_mps
    out[K.U_T_SETTLE] = T_SETTLE_S
    out[[K.U_MAX_V_Y, K.U_MAX_YAW_RATE, K.U_MAX_HITCH]] = bounds
    return out


class Devices:
    """The sensors and actuators of ``n`` vehicles in the kernels' layout, and the random
    numbers of their next block of ticks: drawn from each channel's own stream
    (:class:`.sensors.SensorChannel`: ``default_rng([seed, channel])``, blocks of
    :data:`.sensors.BLOCK_UPDATES` updates of three numbers) in the order the stage classes
    draw them, so every engine measures the same values."""

    def __init__(self, cfg: Config, seeds: np.ndarray) -> None:
        from .backend import BATCH
        from .sensors import BLOCK_UPDATES, Sensors
        from .tick import PlantStage

        h = cfg.controller.period_s
        n = seeds.shape[0]
        self.n = n
        self.block_updates = BLOCK_UPDATES
        chans = Sensors(cfg.sensors, h, seeds, BATCH).channels
        self.channels = [chans[name] for name in chans]
        assert len(self.channels) == K.N_CHANNELS
        self.par = np.zeros((K.N_CHANNELS, K.SENSOR_SIZE))
        hist = 1
        for c, ch in enumerate(self.channels):
            p = ch.p
            self.par[c] = (
                ch.ideal,
                ch.random,
                ch._lag_ticks,
                ch._update_dt,
                p.noise_std,
                p.bias,
                p.bias_rw,
                p.quantum,
                p.dropout,
                ch._history.maxlen,
            )
            hist = max(hist, int(ch._history.maxlen or 1))
        self.state = np.zeros((n, K.N_CHANNELS, K.SENSOR_STATE))
        self.hist = np.zeros((n, K.N_CHANNELS, hist))
        self.ideal_sensors = all(ch.ideal for ch in self.channels)
        self.random = [c for c, ch in enumerate(self.channels) if ch.random]
        self._left = {(i, c): np.empty((0, 3)) for i in range(n) for c in self.random}
        plant = PlantStage(cfg)  # the actuators as the plant builds them (and its checks)
        self.act_par = np.zeros((2, K.ACTUATOR_SIZE))
        for j, a in enumerate((plant.afs, plant.rtv)):
            self.act_par[j] = (a.dead_time_substeps, a.decay, a.dead_band, a.limit, a.ideal)
        self.ideal_actuators = plant.ideal_actuators
        dead = max(1, plant.afs.dead_time_substeps, plant.rtv.dead_time_substeps)
        self.act_state = np.zeros((n, 2, K.ACTUATOR_STATE))
        self.act_line = np.zeros((n, 2, dead))

    def block_ticks(self, wanted: int) -> int:
        """Ticks per block keeping the random numbers of a block near 32 MB."""
        if not self.random:
            return wanted
        return max(64, min(wanted, (1 << 22) // (self.n * len(self.random) * 3)))

    def draws(self, ticks: int) -> np.ndarray:
        """``(n, channels, ticks, 3)``: each random channel's next numbers (at most one update
        per tick)."""
        out = np.zeros((self.n, K.N_CHANNELS, ticks if self.random else 1, 3))
        for c in self.random:
            rngs = self.channels[c]._rngs
            for i in range(self.n):
                left = self._left[i, c]
                while left.shape[0] < ticks:
                    rng = rngs[i]
                    b = self.block_updates
                    left = np.concatenate(
                        (left, np.column_stack((rng.standard_normal((b, 2)), rng.random(b))))
                    )
                out[i, c] = left[:ticks]
                self._left[i, c] = left
        return out

    def used(self) -> None:
        """Drop the numbers the last block used."""
        for c in self.random:
            for i in range(self.n):
                j = int(self.state[i, c, K.Y_DRAW])
                self._left[i, c] = self._left[i, c][j:]
                self.state[i, c, K.Y_DRAW] = 0.0

    def arrays(self, draws: np.ndarray, i: int | None) -> tuple[np.ndarray, ...]:
        if i is None:
            return (
                self.par,
                self.state,
                self.hist,
                draws,
                self.act_par,
                self.act_state,
                self.act_line,
            )
        return (
            self.par,
            self.state[i],
            self.hist[i],
            draws[i],
            self.act_par,
            self.act_state[i],
            self.act_line[i],
        )


class Inputs:
    """The driver's and the field's values of a block of ticks (open loop: functions of
    time only), evaluated as the stage classes do (the plant's clock accumulates ``h``)."""

    def __init__(self, cfg: Config, n_sub: int, mod: Any = K) -> None:
        self.h = cfg.controller.period_s
        self.rate_limit = mod.rate_limit
        self.ratio = cfg.maneuver.steering_ratio
        self.n_sub = n_sub
        self.driver = SteerGenerator(cfg.maneuver)
        self.cond = Conditions(cfg)
        self.trivial = self.cond.trivial
        self.vx = cfg.scenario.v_x_mps
        first = self.driver.sample(0.0)
        self._next = (first.steer_wheel_rad, first.road_wheel_rad)
        self._clock = 0.0
        self._k = 0

    def block(self, k0: int, k1: int) -> tuple[np.ndarray, ...]:
        assert k0 == self._k, 'blocks are evaluated in order'
        n, h, ns = k1 - k0, self.h, self.n_sub
        t = np.arange(k0, k1) * h
        steer, road = np.empty(n + 1), np.empty(n + 1)
        steer[0], road[0] = self._next
        # The driver (:class:`.maneuvers.SteerGenerator`): targets, then its rate limiter.
        times = np.arange(k0 + 1, k1 + 1) * h
        target = self.driver._target
        limiter = self.driver._limiter
        targets = np.array([target(tj) for tj in times.tolist()])
        limiter.value = self.rate_limit(
            times, targets, limiter.rate_per_s, limiter.value, limiter._t, steer[1:]
        )
        limiter._t = float(times[-1])
        road[1:] = steer[1:] / self.ratio
        self._next = (float(steer[-1]), float(road[-1]))
        ground = np.empty((n, 4))
        field = np.empty((n, K.FIELD_ROWS, ns))
        if self.trivial:
            v_x = np.full(n, self.vx)
            ground[:] = (0.0, 0.0, 1.0, 0.0)
            field[:, K.F_VX], field[:, K.F_MU] = self.vx, 1.0
            field[:, K.F_GS], field[:, K.F_DOWN] = 0.0, 0.0
            self._clock += n * h  # unused on trivial ground
        else:
            v_x = np.empty(n)
            speed, terrain = self.cond.speed, self.cond.terrain
            dt = h / ns
            for j in range(n):
                clock = self._clock
                g = terrain.at(clock)
                v_x[j] = speed(clock)
                ground[j] = g.g_slope_mps2, g.downhill_heading_rad, g.friction_factor, g.slope_rad
                field[j] = self.cond.substeps(clock, dt, ns)
                self._clock = clock + h
        self._k = k1
        return t, steer, road, v_x, ground, field
