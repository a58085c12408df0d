"""Lateral-velocity observer: an extended Kalman filter on the nominal tractor–implement model
(doc/model.md §11).

A tractor rarely measures its lateral velocity well: a GNSS/INS gives it at 10–20 Hz with
centimetres per second of noise, and at 7 km/h a slip angle error of ``σ_v / v_x`` is a large
tire-force error. The observer estimates

    s = (v_y, ω_t, ω_i, θ, d_y, d_z, d_i, b_a)

from what a tractor has — yaw rates, lateral acceleration, hitch angle, and the slow noisy
GNSS/INS ``v_y`` — with the nominal model driven by the measured driver angle and the
actuators' outputs. ``d_y, d_z, d_i`` are the lumped uncertainty of ``(v̇_y, ω̇_t, ω̇_i)``
against the nominal model (random walks: a heavier implement, wet ground, a side slope; the
first two are the ``δ`` of doc/model.md §6, so ``(d_y, d_z)`` plays the role of the
super-twisting estimator's ``χ₂``), ``b_a`` the accelerometer's offset (its bias and the
lateral component of gravity on a slope, which an accelerometer does not sense as
acceleration).

Model (continuous, per sample):

    (v̇_y, ω̇_t, ω̇_i) = f_nom(v_y, ω_t, ω_i, θ; δ_d + δ_c, M_z, v_x) + (d_y, d_z, d_i)
    θ̇ = ω_t − ω_i,   ḋ = w_d,   ḃ_a = w_b

Prediction over a period ``h`` is the exponential (Rosenbrock–) Euler step
``x⁺ = x + φ₁(A h) h f(x)`` with the Jacobian ``A`` at the current estimate: exact for the
linearised model and stable however stiff it is (at 7 km/h the nominal model has a mode near
−550 s⁻¹, which explicit RK4 at 10 ms would not survive). The covariance goes with
``F = e^{A h}``. Each channel that took a new sample (its own rate; dropouts) updates the
estimate with its noise variance from the sensor parameters (``σ² + q²/12 + b²``, the bias
counted as noise); a channel with latency ``L`` is compared with the filter's estimate of that
channel ``L`` ago (``L − L_δ`` ago when the driver's angle is ``L_δ`` late and the filter
runs that far behind, :func:`driver_lag_ticks`). An innovation beyond ``outlier_sigma``
standard deviations is rejected (a wild sample must not move the estimate), and the
normalised innovation squared, averaged over ``health_window_s``, tells whether the sensors
behave as their noise model says (:attr:`ObserverEstimate.healthy`).

All values are numpy arrays of shape ``(N,)`` (one vehicle: ``N = 1``), the same code for a
single run and a batch; matrices are ``(N, k, k)``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from .backend import BATCH
from .params import Config
from .plant import PlantModel

STATE_NAMES: tuple[str, ...] = (
    'v_y',
    'yaw_rate',
    'implement_yaw_rate',
    'hitch_angle',
    'd_y',
    'd_z',
    'd_i',
    'a_y_offset',
)
"""The observer's state, in order (SI units: m/s, rad/s, rad/s, rad, m/s², rad/s², rad/s²,
m/s²)."""

N_STATES = len(STATE_NAMES)
N_DYN = 4  # v_y, ω_t, ω_i, θ

MEASURED: tuple[str, ...] = (
    'tractor_v_y',
    'tractor_yaw_rate',
    'implement_yaw_rate',
    'hitch_angle',
    'tractor_a_y',
    'implement_v_y',
)
"""Sensor channels (doc/model.md §9) the observer fuses; ``tractor_v_x`` and the road-wheel
angle are inputs of its model."""

OUTLIER_RUN = 3
"""Rejections in a row after which a channel's next sample is fused whatever its
innovation."""

R_FLOOR = {
    'tractor_v_y': 1e-4,
    'tractor_yaw_rate': 1e-5,
    'implement_yaw_rate': 1e-5,
    'hitch_angle': 1e-5,
    'tractor_a_y': 1e-3,
    'implement_v_y': 1e-4,
}
"""Smallest standard deviation assumed per channel (SI): an exact sensor still gets a finite
variance, so the filter's gains stay bounded."""


def driver_lag_ticks(cfg: Config) -> int:
    """Control periods the observer and the predictive law run behind the tractor: the
    measured driver's angle's latency, rounded to periods as every channel's is. Their models
    are driven by that angle, so they describe the tractor of that long ago; each measured
    channel is compared at its own latency minus this one (doc/model.md §11, "What the law
    assumes about the driver's input"). 0 where the angle comes without latency."""
    return int(round(cfg.sensors.road_wheel_angle.latency_s / cfg.controller.period_s))


def sample_interval_s(rate_hz: float) -> float:
    """Time between a channel's samples (0: sampled at every tick)."""
    return 1.0 / rate_hz if rate_hz > 0.0 else 0.0


def health_recovery_s(cfg: Config, limit: float | None = None) -> float:
    """Worst case (s) for a channel's health average to fall from its largest value (the
    outlier gate's, ``outlier_sigma²``) to ``limit`` (default ``health_limit``; above 1) once
    its innovations are as their noise model says (NIS 1 on average):
    ``window · ln((σ_o² − 1)/(limit − 1))``."""
    p = cfg.observer
    limit = p.health_limit if limit is None else limit
    top = p.outlier_sigma**2
    if top <= limit:
        return 0.0  # the average never exceeds the limit
    return p.health_window_s * math.log((top - 1.0) / (limit - 1.0))


def expm_batch(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of each ``(k, k)`` matrix of ``a`` (``(N, k, k)``).

    Scaling and squaring with a degree-12 Taylor polynomial: each matrix is scaled by
    ``2^{−s}`` so that its 1-norm is at most 1/2, which bounds the truncation error by
    ``0.5¹³ / 13! < 2e-14`` relative, then squared ``s`` times.
    """
    a = np.asarray(a, dtype=float)
    norm = np.max(np.sum(np.abs(a), axis=-2), axis=-1)  # 1-norm per matrix
    s = np.maximum(0, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.5))).astype(int)
    scaled = a / (2.0**s)[:, None, None]
    k = a.shape[-1]
    eye = np.broadcast_to(np.eye(k), a.shape)
    out = eye.copy()
    term = eye.copy()
    for j in range(1, 13):
        term = term @ scaled / j
        out = out + term
    for _ in range(int(s.max(initial=0))):
        more = s > 0
        out = np.where(more[:, None, None], out @ out, out)
        s = s - more
    return out


def exponential_euler(a: np.ndarray, h_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{A h}, φ₁(A h) h)`` for each ``(k, k)`` Jacobian of ``a``, with
    ``φ₁(z) = (e^z − 1)/z``: the top blocks of ``exp([[A h, h I], [0, 0]])``."""
    n, k = a.shape[0], a.shape[-1]
    m = np.zeros((n, 2 * k, 2 * k))
    m[:, :k, :k] = a * h_s
    m[:, :k, k:] = np.eye(k) * h_s
    e = expm_batch(m)
    return e[:, :k, :k], e[:, :k, k:]


class ObserverEstimate(NamedTuple):
    """The observer's output for one tick (``(N,)`` arrays)."""

    v_y: np.ndarray
    yaw_rate: np.ndarray
    implement_yaw_rate: np.ndarray
    hitch_angle: np.ndarray
    d_y: np.ndarray
    """Lumped uncertainty of ``v̇_y`` (m/s²): the role of the estimator's ``χ₂,y``."""
    d_z: np.ndarray
    """Lumped uncertainty of ``ω̇_t`` (rad/s²): the role of ``χ₂,z``."""
    sigma_v_y: np.ndarray
    """Standard deviations of ``v_y``, ``d_y`` and ``d_z`` (the filter's covariance)."""
    sigma_d_y: np.ndarray
    sigma_d_z: np.ndarray
    nis: np.ndarray
    """The largest channel's normalised innovation squared averaged over
    ``health_window_s`` (1 when the sensors match their noise model)."""
    healthy: np.ndarray
    """``nis`` below ``observer.health_limit`` and every value finite."""
    d_i: np.ndarray
    """Lumped uncertainty of the implement's ``ω̇_i`` (rad/s²)."""
    sigma_d_i: np.ndarray
    """Its standard deviation."""


class LateralObserver:
    """The extended Kalman filter of the module docstring.

    Parameters
    ----------
    cfg
        The run: nominal vehicle, sensor noise (the measurement variances and latencies),
        the observer's process noise (``cfg.observer``), the control period.
    n
        Number of vehicles (``N``).
    """

    def __init__(self, cfg: Config, n: int = 1) -> None:
        p = cfg.observer
        self.n = n
        self.h_s = cfg.controller.period_s
        self.model = PlantModel(cfg.vehicle, cfg.scenario.v_x_mps, backend=BATCH)
        v = cfg.vehicle
        self._geometry = (v.l_p_m, v.l_f_i_m)
        q = np.array(
            [p.q_state, p.q_state, p.q_state, p.q_state, p.q_d_y, p.q_d_z, p.q_d_i, p.q_a_y_offset]
        )
        self.q = np.diag(q)
        self.outlier_sigma = p.outlier_sigma
        self.health_limit = p.health_limit
        # The health average forgets over health_window_s of time, whatever a channel's rate.
        self._nis_decay = {
            name: float(
                np.exp(
                    -max(self.h_s, sample_interval_s(getattr(cfg.sensors, name).rate_hz))
                    / p.health_window_s
                )
            )
            for name in MEASURED
        }
        self.r: dict[str, float] = {}
        self.lag_ticks: dict[str, int] = {}
        self.behind_ticks = driver_lag_ticks(cfg)
        """Periods the filter's time is behind the tractor's (:func:`driver_lag_ticks`)."""
        for name in MEASURED:
            c = getattr(cfg.sensors, name)
            var = c.noise_std**2 + c.quantum**2 / 12.0 + c.bias**2
            self.r[name] = max(var, R_FLOOR[name] ** 2)
            # < 0: the sample is younger than the filter's time; it waits that many periods.
            self.lag_ticks[name] = int(round(c.latency_s / self.h_s)) - self.behind_ticks
        self._p0 = np.diag([1.0, 0.1, 0.1, 0.1, 10.0, 10.0, 10.0, 1.0])
        self._history: deque[dict[str, np.ndarray]] = deque(
            maxlen=max(1, max(self.lag_ticks.values()))
        )
        self._waiting: dict[str, deque[tuple[np.ndarray, np.ndarray]]] = {
            name: deque() for name in MEASURED if self.lag_ticks[name] < 0
        }
        # The posterior estimate of each channel at the last ticks, newest last.
        self._input: tuple[np.ndarray, np.ndarray] = (np.zeros(n), np.zeros(n))
        self._rejected_run = {name: np.zeros(n, dtype=int) for name in MEASURED}
        self.outliers = {name: 0 for name in MEASURED}
        """Samples rejected as outliers, per channel (all samples of a batch together)."""
        self.reset(np.ones(n, dtype=bool))

    # --- state ------------------------------------------------------------------------

    def reset(self, mask: np.ndarray, start: np.ndarray | None = None) -> None:
        """Restart the samples in ``mask``: state ``start`` (``(N, 8)``, default zero; only
        the masked rows are used), the initial covariance, a fresh health average."""
        mask = np.asarray(mask, dtype=bool)
        if not hasattr(self, 's'):
            self.s = np.zeros((self.n, N_STATES))
            self.p = np.broadcast_to(self._p0, (self.n, N_STATES, N_STATES)).copy()
            self.nis = np.ones(self.n)
            self.nis_channel = {name: np.ones(self.n) for name in MEASURED}
            """Per channel, the normalised innovation squared averaged over
            ``health_window_s`` (1 when the channel's noise is as its parameters say)."""
        new = np.zeros((self.n, N_STATES)) if start is None else np.asarray(start, float)
        self.s = np.where(mask[:, None], new, self.s)
        self.p = np.where(mask[:, None, None], self._p0, self.p)
        self.nis = np.where(mask, 1.0, self.nis)
        for name in MEASURED:
            self.nis_channel[name] = np.where(mask, 1.0, self.nis_channel[name])
        if mask.all():
            self._history.clear()
            for queue in self._waiting.values():
                queue.clear()

    def set_input(self, delta_f_rad: Any, yaw_moment_nm: Any) -> None:
        """The front road-wheel angle (driver's measured angle + AFS output) and the yaw
        moment applied over the coming period (``(N,)`` or scalars)."""
        self._input = (
            np.broadcast_to(np.asarray(delta_f_rad, float), (self.n,)).copy(),
            np.broadcast_to(np.asarray(yaw_moment_nm, float), (self.n,)).copy(),
        )

    # --- the filter -------------------------------------------------------------------

    def _rates(
        self, s: np.ndarray, delta_f: np.ndarray, mz: np.ndarray, v_x: np.ndarray
    ) -> np.ndarray:
        """``(v̇_y, ω̇_t, ω̇_i, θ̇)`` of the states ``s`` (``(M, 8)``; inputs ``(M,)``)."""
        a = self.model.accelerations(s[:, 0], s[:, 1], s[:, 2], s[:, 3], delta_f, 0.0, mz, v_x)
        return np.stack(
            (a[0] + s[:, 4], a[1] + s[:, 5], a[2] + s[:, 6], s[:, 1] - s[:, 2]), axis=-1
        )

    def jacobian(
        self, s: np.ndarray, delta_f: np.ndarray, mz: np.ndarray, v_x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(rates, A)``: the rates at ``s`` and their Jacobian ``(N, 4, 8)`` (central
        differences on the four dynamic states, exact ones for ``d``)."""
        n = s.shape[0]
        steps = 1e-6 * np.maximum(1.0, np.abs(s[:, :N_DYN]))  # (N, 4)
        stack = [s]
        for j in range(N_DYN):
            for sign in (1.0, -1.0):
                t = s.copy()
                t[:, j] = t[:, j] + sign * steps[:, j]
                stack.append(t)
        big = np.concatenate(stack)
        rep = 1 + 2 * N_DYN
        rates = self._rates(big, np.tile(delta_f, rep), np.tile(mz, rep), np.tile(v_x, rep))
        f0 = rates[:n]
        a = np.zeros((n, N_DYN, N_STATES))
        for j in range(N_DYN):
            plus = rates[n * (1 + 2 * j) : n * (2 + 2 * j)]
            minus = rates[n * (2 + 2 * j) : n * (3 + 2 * j)]
            a[:, :, j] = (plus - minus) / (2.0 * steps[:, j : j + 1])
        a[:, 0, 4] = a[:, 1, 5] = a[:, 2, 6] = 1.0
        return f0, a

    def predict(self, v_x: Any) -> None:
        """Advance one period with the input of :meth:`set_input`."""
        v_x = np.broadcast_to(np.asarray(v_x, float), (self.n,))
        delta_f, mz = self._input
        f0, a = self.jacobian(self.s, delta_f, mz, v_x)
        e, phi = exponential_euler(a[:, :, :N_DYN], self.h_s)
        s = self.s.copy()
        s[:, :N_DYN] = s[:, :N_DYN] + np.einsum('nij,nj->ni', phi, f0)
        f = np.broadcast_to(np.eye(N_STATES), (self.n, N_STATES, N_STATES)).copy()
        f[:, :N_DYN, :N_DYN] = e
        f[:, :N_DYN, N_DYN:] = phi @ a[:, :, N_DYN:]
        self.s = s
        self.p = f @ self.p @ np.swapaxes(f, 1, 2) + self.q * self.h_s
        self._f0, self._a, self._v_x = f0, a, v_x

    def _measurement(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Predicted value ``(N,)`` and row ``H`` ``(N, 8)`` of channel ``name``."""
        s, n = self.s, self.n
        h = np.zeros((n, N_STATES))
        if name == 'tractor_a_y':
            # Specific force a_y = v̇_y + v_x ω_t + b_a (b_a: bias and the slope's gravity).
            v_x = self._v_x
            h[:, :] = self._a[:, 0, :]
            h[:, 1] += v_x
            h[:, 7] = 1.0
            return self._f0[:, 0] + v_x * s[:, 1] + s[:, 7], h
        if name == 'implement_v_y':
            l_p, l_fi = self._geometry
            v_x = self._v_x
            h[:, 0], h[:, 1], h[:, 2], h[:, 3] = 1.0, -l_p, -l_fi, v_x
            return s[:, 0] - l_p * s[:, 1] - l_fi * s[:, 2] + v_x * s[:, 3], h
        j = {'tractor_v_y': 0, 'tractor_yaw_rate': 1, 'implement_yaw_rate': 2, 'hitch_angle': 3}[
            name
        ]
        h[:, j] = 1.0
        return s[:, j].copy(), h

    def update(self, measured: dict[str, Any], fresh: dict[str, Any]) -> None:
        """Fuse the channels of ``measured`` that took a new sample (``fresh[name]``:
        ``(N,)`` booleans or one for all). Needs a :meth:`predict` first (or the initial
        Jacobian at rest)."""
        if not hasattr(self, '_a'):
            self.predict(measured.get('tractor_v_x', self.model.v_x_mps))
        for name in MEASURED:
            if name not in measured:
                continue
            decay = self._nis_decay[name]
            use = np.broadcast_to(np.asarray(fresh.get(name, True), dtype=bool), (self.n,))
            z = np.broadcast_to(np.asarray(measured[name], float), (self.n,))
            lag = self.lag_ticks[name]
            if lag < 0:
                # Younger than the filter's time: fused -lag periods later, when it is due.
                queue = self._waiting[name]
                queue.append((z.copy(), use.copy()))
                if len(queue) <= -lag:
                    continue
                z, use = queue.popleft()
            if not use.any():
                continue
            z_hat, h = self._measurement(name)
            if lag > 0 and len(self._history) >= lag:
                # A channel with latency L measures the state of L periods ago: it is compared
                # with the estimate of that time (the filter's posterior then).
                z_hat = self._history[-lag][name]
            ph = np.einsum('nij,nj->ni', self.p, h)
            s_var = np.einsum('ni,ni->n', h, ph) + self.r[name]
            innov = z - z_hat
            ratio2 = innov * innov / s_var
            # An outlier is rejected, but never for long: after OUTLIER_RUN rejections in a
            # row the channel is believed again (a real change, not a wild sample), so an
            # overconfident filter cannot lock its own sensor out.
            wild = ratio2 > self.outlier_sigma**2
            run = self._rejected_run[name]
            believe = run >= OUTLIER_RUN
            ok = use & np.isfinite(innov) & (~wild | believe)
            # Health: the channel's NIS, averaged over its samples (a rejected outlier counts
            # at the gate's value, so a channel that keeps throwing outliers is unhealthy).
            seen = use & np.isfinite(innov)
            nis = np.minimum(ratio2, self.outlier_sigma**2)
            avg = self.nis_channel[name]
            self.nis_channel[name] = np.where(seen, decay * avg + (1.0 - decay) * nis, avg)
            self._rejected_run[name] = np.where(
                use & wild & ~believe, run + 1, np.where(use, 0, run)
            )
            self.outliers[name] += int(np.count_nonzero(use & wild & ~believe))
            gain = np.where(ok[:, None], ph / s_var[:, None], 0.0)
            self.s = self.s + gain * np.where(ok, innov, 0.0)[:, None]
            self.p = self.p - gain[:, :, None] * ph[:, None, :]
        self.p = 0.5 * (self.p + np.swapaxes(self.p, 1, 2))
        self.nis = np.max(np.stack([self.nis_channel[name] for name in MEASURED]), axis=0)
        self._history.append({name: self._measurement(name)[0] for name in MEASURED})

    def estimate(self) -> ObserverEstimate:
        s, p = self.s, self.p
        finite = np.all(np.isfinite(s), axis=1) & np.all(np.isfinite(p), axis=(1, 2))
        sd = np.sqrt(np.maximum(np.diagonal(p, axis1=1, axis2=2), 0.0))
        return ObserverEstimate(
            s[:, 0].copy(),
            s[:, 1].copy(),
            s[:, 2].copy(),
            s[:, 3].copy(),
            s[:, 4].copy(),
            s[:, 5].copy(),
            sd[:, 0],
            sd[:, 4],
            sd[:, 5],
            self.nis.copy(),
            finite & (self.nis <= self.health_limit),
            s[:, 6].copy(),
            sd[:, 6],
        )

    def retire(self, mask: Any) -> None:
        """Zero the samples in ``mask`` (batch: diverged, no longer run)."""
        mask = np.asarray(mask, dtype=bool)
        self.s = np.where(mask[:, None], 0.0, self.s)
        self.p = np.where(mask[:, None, None], self._p0, self.p)
        self.nis = np.where(mask, 1.0, self.nis)
