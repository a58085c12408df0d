"""Every controller on one configuration, side by side: the results table of doc/results.md.

Rows are the required set (none, pi at 1 ms, hosm at 1/2/5 ms, sampled at 10/20 ms) with the
configuration as given, then optionally the same controllers with the driver's angle held
between ticks and the explicit estimator at λ = 2 (the setting of doc/model.md §7's
reference runs). ``tractor-hosm compare`` runs it (doc/results.md: ``tractor-hosm compare
--model-setting --markdown doc/results.md``).
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from ..core.params import Config, with_overrides
from ..core.simulate import simulate

ROWS = [
    ('none', 0.001),
    ('pi', 0.001),
    ('hosm', 0.001),
    ('hosm', 0.002),
    ('hosm', 0.005),
    ('sampled', 0.010),
    ('sampled', 0.020),
]
MODEL_SETTING = {
    'plant.steer_hold': 'zero_order',
    'estimator.discretisation': 'explicit',
    'estimator.lambda1_y': 2.0,
    'estimator.lambda2_y': 2.0,
    'estimator.lambda1_z': 2.0,
    'estimator.lambda2_z': 2.0,
}
BEGIN, END = '<!-- results-table:begin -->', '<!-- results-table:end -->'


def run(job: tuple[Config, str, float, bool]) -> dict[str, Any]:
    """The metrics of one row: ``(configuration, controller mode, period s, model setting)``."""
    cfg, mode, period, model_setting = job
    overrides: dict[str, Any] = {'controller.mode': mode, 'controller.period_s': period}
    if model_setting:
        overrides.update(MODEL_SETTING)
    res = simulate(with_overrides(cfg, overrides))
    return {**res.metrics, 'model_setting': model_setting}


def fmt(m: dict[str, Any]) -> str:
    """One Markdown row of a run's metrics."""
    est = m['rms_chi2_minus_delta_z_after_1s']
    est_s = '—' if est is None else f'{m["rms_chi2_minus_delta_y_after_1s"]:.1e} / {est:.1e}'
    setting = 'held δ_d, explicit λ=2' if m['model_setting'] else 'as configured'
    outcome = 'ok' if m['success'] else 'diverged'
    if m['success'] and m['saturated_ticks'] > 0.5 * m['ticks']:
        outcome = 'unstable, held at limits'
    return (
        f'| {m["controller"]} | {m["period_s"] * 1e3:g} ms | {setting} '
        f'| {m["rms_e_y_mps"]:.1e} | {m["max_abs_e_y_mps"]:.1e} '
        f'| {m["rms_e_z_rps"]:.1e} | {m["max_abs_e_z_rps"]:.1e} '
        f'| {math.degrees(m["peak_afs_angle_rad"]):.3f} | {m["peak_afs_force_n"]:.0f} '
        f'| {m["peak_yaw_moment_nm"]:.0f} | {m["saturated_ticks"]} | {est_s} | {outcome} |'
    )


HEADER = (
    '| controller | period | setting | RMS e_y (m/s) | max abs e_y (m/s) '
    '| RMS e_z (rad/s) | max abs e_z (rad/s) | peak AFS angle (deg) '
    '| peak AFS force (N) | peak yaw moment (N m) | saturated ticks '
    '| RMS χ₂−δ y / z after 1 s | outcome |\n'
    '|---|---|---|---|---|---|---|---|---|---|---|---|---|'
)


def compare_table(
    cfg: Config,
    model_setting: bool = False,
    rows: list[tuple[str, float]] | None = None,
    workers: int | None = None,
) -> str:
    """The Markdown table of every row of ``rows`` (default :data:`ROWS`) on ``cfg``, and with
    ``model_setting`` the same rows again in doc/model.md §7's setting; runs in parallel on
    ``workers`` processes (default: one per core)."""
    rows = ROWS if rows is None else rows
    jobs = [(cfg, mode, h, False) for mode, h in rows]
    if model_setting:
        jobs += [(cfg, mode, h, True) for mode, h in rows]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(run, jobs))
    return HEADER + '\n' + '\n'.join(fmt(m) for m in results)
