"""Named sets of parameters for sensors, actuators and implements, each value with its source.

A preset is a bundle of dotted-name overrides (``sensors.tractor_v_y.noise_std``); a scenario
(``config/scenarios/*.yaml``) or the command line names it and the loader expands it before
the parameter records are built, so every node and every result sees explicit values. The
sources are listed in ``doc/conditions.md`` from :data:`SOURCES`.
"""

from __future__ import annotations

import math
from typing import Any

from .errors import ConfigError
from .units import DEG

G_DATASHEET = 9.80665  # m/s², to turn µg into m/s²
G_PAPER = 9.81  # m/s², the value the implement-tire assumption of doc/model.md §2 used


def _per_update(density: float, rate_hz: float) -> float:
    """White-noise standard deviation per update from a noise density: ``σ = N √f_s``."""
    return density * math.sqrt(rate_hz)


# --- sensors ------------------------------------------------------------------------------

# Gyro noise densities (°/s/√Hz): 0.007 for the Xsens MTi-1 (data sheet), 0.015 the default of
# NVIDIA DriveWorks' IMU model; accelerometers 120 µg/√Hz (Xsens MTi-1 data sheet). Gyro bias
# instability about 10 °/h (MTi-1), taken as a constant bias over a run.
_GYRO_MTI1 = 0.007 * DEG
_GYRO_DRIVEWORKS = 0.015 * DEG
_ACCEL_MTI1 = 120e-6 * G_DATASHEET
_GYRO_BIAS = 10.0 * DEG / 3600.0
_ACCEL_BIAS = 0.03e-3 * G_DATASHEET  # MTi-1 accelerometer bias instability 0.03 mg
_IMU_RATE_HZ = 100.0

SENSOR_PRESETS: dict[str, dict[str, Any]] = {
    'ideal': {},
    'rtk_ins': {
        # Dual-antenna RTK GNSS/INS (NovAtel CPT7 class): velocity < 0.03 m/s RMS, GNSS
        # measurements up to 20 Hz; one 50 Hz bus frame of latency (assumption).
        **{
            f'sensors.{ch}.{k}': v
            for ch in ('tractor_v_x', 'tractor_v_y', 'implement_v_y')
            for k, v in (('rate_hz', 20.0), ('noise_std', 0.03), ('latency_s', 0.02))
        },
        **{
            f'sensors.{ch}.{k}': v
            for ch in ('tractor_yaw_rate', 'implement_yaw_rate')
            for k, v in (
                ('rate_hz', _IMU_RATE_HZ),
                ('noise_std', _per_update(_GYRO_MTI1, _IMU_RATE_HZ)),
                ('bias', _GYRO_BIAS),
                ('latency_s', 0.01),
            )
        },
        'sensors.tractor_a_y.rate_hz': _IMU_RATE_HZ,
        'sensors.tractor_a_y.noise_std': _per_update(_ACCEL_MTI1, _IMU_RATE_HZ),
        'sensors.tractor_a_y.bias': _ACCEL_BIAS,
        'sensors.tractor_a_y.latency_s': 0.01,
        'sensors.hitch_angle.rate_hz': 100.0,
        'sensors.hitch_angle.noise_std': 0.05 * DEG,
        'sensors.hitch_angle.quantum': 0.1 * DEG,
        'sensors.road_wheel_angle.rate_hz': 100.0,
        'sensors.road_wheel_angle.quantum': 0.1 * DEG / 16.0,
    },
    'low_cost': {
        # Single-antenna RTK receiver (u-blox ZED-F9P class): velocity 0.05 m/s, 10 Hz; 50 ms
        # latency and 1 % lost updates (assumptions).
        **{
            f'sensors.{ch}.{k}': v
            for ch in ('tractor_v_x', 'tractor_v_y', 'implement_v_y')
            for k, v in (
                ('rate_hz', 10.0),
                ('noise_std', 0.05),
                ('latency_s', 0.05),
                ('dropout', 0.01),
            )
        },
        **{
            f'sensors.{ch}.{k}': v
            for ch in ('tractor_yaw_rate', 'implement_yaw_rate')
            for k, v in (
                ('rate_hz', _IMU_RATE_HZ),
                ('noise_std', _per_update(_GYRO_DRIVEWORKS, _IMU_RATE_HZ)),
                ('bias', _GYRO_BIAS),
                ('latency_s', 0.01),
            )
        },
        'sensors.tractor_a_y.rate_hz': _IMU_RATE_HZ,
        'sensors.tractor_a_y.noise_std': _per_update(_ACCEL_MTI1, _IMU_RATE_HZ),
        'sensors.tractor_a_y.bias': _ACCEL_BIAS,
        'sensors.tractor_a_y.latency_s': 0.01,
        'sensors.hitch_angle.rate_hz': 50.0,
        'sensors.hitch_angle.noise_std': 0.1 * DEG,
        'sensors.hitch_angle.quantum': 0.5 * DEG,
        'sensors.road_wheel_angle.rate_hz': 100.0,
        'sensors.road_wheel_angle.quantum': 0.1 * DEG / 16.0,
    },
}

# --- actuators ----------------------------------------------------------------------------


def _actuator(
    lag_s: float, dead_time_s: float, band_deg: float, band_nm: float
) -> dict[str, float]:
    return {
        'actuators.afs.lag_s': lag_s,
        'actuators.afs.dead_time_s': dead_time_s,
        'actuators.afs.dead_band_deg': band_deg,
        'actuators.rtv.lag_s': lag_s,
        'actuators.rtv.dead_time_s': dead_time_s,
        'actuators.rtv.dead_band_nm': band_nm,
    }


ACTUATOR_PRESETS: dict[str, dict[str, Any]] = {
    'ideal': {},
    'fast': _actuator(0.05, 0.02, 0.02, 20.0),
    'typical': _actuator(0.1, 0.1, 0.05, 50.0),
    'slow': _actuator(0.27, 0.24, 0.1, 100.0),
}

# --- implements ---------------------------------------------------------------------------


def _implement(
    m_kg: float, l_f_m: float, l_r_m: float, length_m: float, width_m: float
) -> dict[str, float]:
    """A single-axle implement: yaw inertia of a uniform box ``m (L² + W²)/12``, tire peak
    force a friction coefficient of 1 times the axle's static load ``m g l_f/(l_f + l_r)``
    (the hitch carries the rest; its load on the tractor is neglected)."""
    return {
        'vehicle.m_i_kg': m_kg,
        'vehicle.l_f_i_m': l_f_m,
        'vehicle.l_r_i_m': l_r_m,
        'vehicle.j_i_kgm2': round(m_kg * (length_m**2 + width_m**2) / 12.0, 1),
        'vehicle.implement_tire.d_n': round(m_kg * G_PAPER * l_f_m / (l_f_m + l_r_m), 1),
    }


IMPLEMENT_PRESETS: dict[str, dict[str, Any]] = {
    'paper_2t': {
        'vehicle.m_i_kg': 1956.8,
        'vehicle.j_i_kgm2': 6018.9,
        'vehicle.l_f_i_m': 3.62,
        'vehicle.l_r_i_m': 0.1,
        'vehicle.implement_tire.d_n': 18680.0,
    },
    'trailer_8t': _implement(8000.0, 4.0, 0.3, 6.0, 2.5),
    'trailer_14t': _implement(14000.0, 5.0, 0.4, 7.5, 2.55),
}

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    'sensors': SENSOR_PRESETS,
    'actuators': ACTUATOR_PRESETS,
    'implement': IMPLEMENT_PRESETS,
}
"""Every preset, by kind."""

SOURCES: dict[str, dict[str, str]] = {
    'sensors': {
        'ideal': "exact, instantaneous measurements at every control tick (the paper's world)",
        'rtk_ins': 'dual-antenna RTK GNSS/INS: velocity < 0.03 m/s RMS, GNSS measurements up '
        'to 20 Hz (NovAtel CPT7 performance specifications); gyro 0.007 °/s/√Hz, '
        'bias instability 10 °/h, accelerometer 120 µg/√Hz and 0.03 mg (Xsens MTi-1 '
        'data sheet) at 100 Hz; hitch-angle sensor 0.1° steps, steering-angle sensor '
        '0.1° at the steering wheel (Danfoss SASA class), ratio 16; latencies '
        'assumed',
        'low_cost': 'single-antenna RTK receiver: velocity 0.05 m/s (u-blox ZED-F9P data sheet) '
        'at 10 Hz with 1 % lost updates (assumed); gyro 0.015 °/s/√Hz (NVIDIA '
        'DriveWorks IMU default), accelerometer as MTi-1; hitch-angle potentiometer '
        '0.5° steps (assumed); latencies assumed',
    },
    'actuators': {
        'ideal': 'no lag, no dead time, no dead band',
        'fast': 'lag 0.05 s, dead time 0.02 s (a fast steer-by-wire motor; assumed)',
        'typical': "lag 0.1 s, dead time 0.1 s (order of the default of Autoware's "
        'simple_planning_simulator delay-and-lag steering model)',
        'slow': "lag 0.27 s, dead time 0.24 s (Autoware's sample vehicle, "
        'simulator_model.param.yaml: steer_time_constant, steer_time_delay)',
    },
    'implement': {
        'paper_2t': "the paper's implement (1956.8 kg)",
        'trailer_8t': 'loaded single-axle trailer, 8 t: hitch to CG 4.0 m, CG to axle 0.3 m, '
        'box 6 × 2.5 m (assumed)',
        'trailer_14t': 'loaded tandem trailer treated as one axle, 14 t: hitch to CG 5.0 m, CG '
        'to axle 0.4 m, box 7.5 × 2.55 m (assumed)',
    },
}
"""Where each preset's values come from (doc/conditions.md). Dead bands (AFS 0.02–0.1°, RTV
20–100 N·m) are assumptions; electro-hydraulic tractor steering is known to have dead band,
asymmetric gain and dead time (Qiu, Zhang, Reid and Wu, ASAE paper 993076, 1999)."""


def expand(kind: str, name: str) -> dict[str, Any]:
    """The dotted-name overrides of preset ``name`` of ``kind``.

    A sensor or actuator preset sets every parameter of its kind (but ``sensors.seed``):
    what it does not name is at its default, the exact sensor or actuator, so a scenario
    that names ``ideal`` is ideal on any base file (on config/by_wire.yaml, which assumes a
    tractor's sensors, too).

    Raises
    ------
    ConfigError
        For an unknown kind or name (the known ones are listed).
    """
    table = PRESETS.get(kind)
    if table is None:
        raise ConfigError(f'unknown preset kind {kind!r}; known: {", ".join(PRESETS)}')
    if name not in table:
        raise ConfigError(f'unknown {kind} preset {name!r}; known: {", ".join(table)}')
    if kind in ('sensors', 'actuators'):
        from .params import parameter_specs

        base = {
            key: default
            for key, default, _ in parameter_specs()
            if key.startswith(f'{kind}.') and key != 'sensors.seed'
        }
        return {**base, **table[name]}
    return dict(table[name])
