"""Figures of the studies over many runs: the Monte Carlo box plots and the study's figure
(its ratio to no correction per cell)."""

from __future__ import annotations

import math
import pathlib
from typing import Any

import numpy as np

from .style import load_matplotlib

#: Printed and plotted metrics of a Monte Carlo study: (key, label with unit, factor from SI
#: to the label's unit).
MONTECARLO_ROWS: tuple[tuple[str, str, float], ...] = (
    ('rms_e_y_mps', 'RMS e_y (m/s)', 1.0),
    ('max_abs_e_y_mps', 'max |e_y| (m/s)', 1.0),
    ('rms_e_z_rps', 'RMS e_z (rad/s)', 1.0),
    ('max_abs_e_z_rps', 'max |e_z| (rad/s)', 1.0),
    ('peak_afs_angle_rad', 'peak AFS angle (deg)', 180.0 / math.pi),
    ('peak_afs_force_n', 'peak AFS force (N)', 1.0),
    ('peak_yaw_moment_nm', 'peak yaw moment (N m)', 1.0),
    ('saturated_tick_share', 'ticks at a limit (%)', 100.0),
    ('rms_chi2_minus_delta_y_after_1s', 'RMS chi2 - delta, y, after 1 s (m/s^2)', 1.0),
    ('rms_chi2_minus_delta_z_after_1s', 'RMS chi2 - delta, z, after 1 s (rad/s^2)', 1.0),
)


def plot_montecarlo(path: pathlib.Path, results: list[Any], title: str) -> pathlib.Path:
    """Box plots of the main metrics over the completed runs, one box per controller.

    ``results`` are :class:`~..core.montecarlo.BatchResult` of the same plants.
    """
    load_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    keys = [
        r
        for r in MONTECARLO_ROWS
        if r[0]
        in (
            'rms_e_y_mps',
            'max_abs_e_y_mps',
            'rms_e_z_rps',
            'max_abs_e_z_rps',
            'peak_afs_angle_rad',
            'peak_yaw_moment_nm',
        )
    ]
    fig = Figure(figsize=(13, 7.5), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3)
    labels = [
        f'{r.config.controller.mode}\n{r.config.controller.period_s * 1e3:g} ms\n'
        f'{r.diverged.mean() * 100:.0f} % diverged'
        for r in results
    ]
    for ax, (key, label, scale) in zip(axes.flat, keys):
        data = [r.metrics[key][~r.diverged] * scale for r in results]
        data = [d[np.isfinite(d)] for d in data]
        shown = [d if d.size else np.array([np.nan]) for d in data]
        ax.boxplot(shown, whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        # Tracking errors span decades between controllers; actuator peaks stay linear (the
        # open loop's are zero up to round-off).
        if key.endswith(('_mps', '_rps')) and all(d.size and np.all(d > 0) for d in data):
            ax.set_yscale('log')
        ax.set_ylabel(label)
        ax.set_title(label.split(' (')[0], fontsize=10)
        ax.grid(True, which='both', axis='y', alpha=0.3)
    fig.suptitle(
        title + '\nboxes: quartiles and median; whiskers: 5th-95th percentile; '
        'diverged runs left out',
        fontsize=10,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_study(path: pathlib.Path, result: Any) -> pathlib.Path:
    """The study at a glance: (a) each controller's ratio to no correction, median and 95th
    percentile over the seeds, per scenario (green helps, red harms, log colour scale);
    (b, c) the true RMS tracking errors per scenario and controller, median with a bar to the
    95th percentile (log scale).

    ``result`` is a :class:`~.study.StudyResult`.
    """
    load_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    spec = result.spec
    scenarios = list(result.descriptions)  # the variants, in the grid's order
    controllers = list(spec.controllers)
    corrected = [(m, p) for m, p in controllers if m != 'none']
    fig = Figure(figsize=(13, 4.2 + 0.45 * len(scenarios) + 4.2), layout='constrained')
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, height_ratios=[1.2 + 0.45 * len(scenarios), 4.0])
    ax = fig.add_subplot(grid[0, :])
    norm = Normalize(-2.0, 2.0)
    if corrected and all(result.cell(s, corrected[0][0]).ratio is not None for s in scenarios):
        image = np.full((len(scenarios), len(corrected)), np.nan)
        for i, s in enumerate(scenarios):
            for k, (m, _) in enumerate(corrected):
                summ = result.cell(s, m).summary()
                med = summ['ratio']['median']
                image[i, k] = math.log10(med) if math.isfinite(med) and med > 0 else 2.0
                text = (
                    f'{_short(summ["ratio"]["median"])} / {_short(summ["ratio"]["p95"])}'
                    f'\n{summ["verdict"]}'
                    + (f', {summ["diverged"]}/{summ["seeds"]} diverged' if summ['diverged'] else '')
                )
                ax.text(
                    k,
                    i,
                    text,
                    ha='center',
                    va='center',
                    fontsize=8.5,
                    color='white' if abs(image[i, k]) > 1.2 else 'black',
                )
        shown = ax.imshow(np.clip(image, -2.0, 2.0), cmap='RdYlGn_r', norm=norm, aspect='auto')
        bar = fig.colorbar(shown, ax=ax, shrink=0.9)
        bar.set_label('log10 median ratio')
        ax.set_xticks(range(len(corrected)), [f'{m} {p * 1e3:g} ms' for m, p in corrected])
        ax.set_yticks(range(len(scenarios)), scenarios)
        ax.grid(False)
        ax.set_title(
            '(a) ratio of the true RMS tracking error to no correction, max of the '
            'two channels: median / p95 over the seeds (< 1 helps, > 1 harms)'
        )
    else:
        ax.set_axis_off()
        ax.set_title('(a) no ratio: the study did not run the uncorrected tractor (none)')
    for col, (key, label) in enumerate(
        (('rms_e_y_mps', 'RMS e_y (m/s)'), ('rms_e_z_rps', 'RMS e_z (rad/s)'))
    ):
        axe = fig.add_subplot(grid[1, col])
        width = 0.8 / len(controllers)
        for k, (m, p) in enumerate(controllers):
            x = np.arange(len(scenarios)) + (k - (len(controllers) - 1) / 2) * width
            med, p95 = [], []
            for s in scenarios:
                st = result.cell(s, m).summary()['metrics'][key]
                med.append(np.nan if st is None else st['median'])
                p95.append(np.nan if st is None else st['p95'])
            med_a, p95_a = np.asarray(med), np.asarray(p95)
            axe.errorbar(
                x,
                med_a,
                yerr=[np.zeros_like(med_a), np.maximum(p95_a - med_a, 0)],
                fmt='o',
                capsize=2,
                label=f'{m} {p * 1e3:g} ms',
            )
        axe.set_yscale('log')
        axe.set_xticks(range(len(scenarios)), scenarios, rotation=25, ha='right', fontsize=9)
        axe.set_ylabel(label)
        axe.set_title(
            f'({"bc"[col]}) {label.split(" (")[0]}: median, bar to p95; a missing '
            'point: every seed diverged',
            fontsize=10,
        )
        axe.legend(fontsize=8)
    fig.suptitle(
        f'{spec.runs_per_cell} runs per cell; true state against the ideal tractor '
        'of the true inputs',
        fontsize=11,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _short(v: float) -> str:
    return '∞' if math.isinf(v) else f'{v:.2g}'
