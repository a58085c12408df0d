"""Plot styling and building blocks shared by every figure: roles, scaled units, panels.

matplotlib is imported only when a figure is drawn (:func:`load_matplotlib`), and figures are
rendered with the Agg canvas (no display, no global pyplot state).
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable, Sequence

import numpy as np

from ..core.params import Config
from .geometry import speed_from_path_mps
from .run import AnalysisError, Run

if TYPE_CHECKING:  # matplotlib is imported lazily at run time
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

RAD2DEG = 180.0 / math.pi


@dataclass(frozen=True)
class FigureSpec:
    """One figure file: its name, the paper's figure it reproduces and its caption."""

    name: str
    label: str
    title: str
    caption: str
    needs_estimator: bool = False

    @property
    def filename(self) -> str:
        return f'{self.name}.png'


# --- plotting building blocks ---------------------------------------------------------------

STYLE: dict[str, dict[str, Any]] = {
    'actual': {'color': 'black', 'linestyle': '-', 'linewidth': 1.6},
    'reference': {'color': '#d62728', 'linestyle': (0, (5, 2.5)), 'linewidth': 1.6},
    'estimate': {'color': '#1f77b4', 'linestyle': (0, (5, 2.5)), 'linewidth': 1.6},
    'error': {'color': '#7b3294', 'linestyle': '-', 'linewidth': 1.2},
    'applied': {'color': '#2a9d8f', 'linestyle': '-', 'linewidth': 1.2},
    'context': {'color': '0.6', 'linestyle': '-', 'linewidth': 1.3},
    'implement': {'color': '#e07b00', 'linestyle': '-', 'linewidth': 1.6},
}
RC_PARAMS: dict[str, Any] = {
    'font.size': 11,
    'axes.titlesize': 11.5,
    'axes.labelsize': 11,
    'legend.fontsize': 10,
    'xtick.labelsize': 10,
    'ytick.labelsize': 10,
    'figure.titlesize': 13,
    'axes.grid': True,
    'grid.alpha': 0.35,
    'grid.linewidth': 0.6,
    'axes.spines.top': False,
    'axes.spines.right': False,
    'axes.titlelocation': 'left',
    'legend.frameon': False,
    'axes.formatter.useoffset': False,
    'axes.formatter.use_mathtext': True,
}
_SI_PREFIXES = {-9: 'n', -6: 'µ', -3: 'm', 3: 'k', 6: 'M'}
_PREFIXABLE_UNITS = ('m', 'm/s', 'm/s²', 'N', 'N m', 'rad/s', 'rad/s²')
_SUPERSCRIPT = str.maketrans('-0123456789', '⁻⁰¹²³⁴⁵⁶⁷⁸⁹')


# Actuator commands below these are floating-point round-off of a zero command (the AFS
# inversion of a zero force increment gives ~1e-19 rad): plotted unscaled, as zero.
ROUND_OFF: dict[str, float] = {'deg': 1e-9, 'N': 1e-6, 'N m': 1e-6}


def is_round_off(arrays: Iterable[np.ndarray], unit: str) -> bool:
    """Whether every value is below the round-off level :data:`ROUND_OFF` of ``unit``."""
    floor = ROUND_OFF.get(unit)
    return floor is not None and all(float(np.max(np.abs(a))) < floor for a in arrays if a.size)


def scaled_unit(arrays: Iterable[np.ndarray], unit: str) -> tuple[float, str]:
    """Factor and unit label that bring the peak of ``arrays`` into [0.01, 10 000).

    SI units get a prefix (µm/s, kN m); others a power of ten (10⁻³ deg/s). Signals already
    in range, identically zero or at round-off level (:data:`ROUND_OFF`) keep their unit.
    """
    arrays = list(arrays)
    peaks = [float(np.max(np.abs(a))) for a in arrays if a.size]
    peak = max(peaks) if peaks else 0.0
    if not math.isfinite(peak) or peak == 0.0 or 1e-2 <= peak < 1e4 or is_round_off(arrays, unit):
        return 1.0, unit
    exp = 3 * math.floor(math.log10(peak) / 3)
    if unit in _PREFIXABLE_UNITS and exp in _SI_PREFIXES:
        return 10.0**-exp, _SI_PREFIXES[exp] + unit
    return 10.0**-exp, f'10{str(exp).translate(_SUPERSCRIPT)} {unit}'


def load_matplotlib() -> Any:
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
        from matplotlib.figure import Figure  # noqa: F401
    except ModuleNotFoundError as err:
        raise AnalysisError(
            f"figures need matplotlib: pip install '.[plot]' (missing module {err.name})"
        ) from err
    return matplotlib


@dataclass
class PlotContext:
    """What every figure needs: the columns, the configuration and the run's label."""

    cols: dict[str, np.ndarray]
    cfg: Config | None
    run_label: str
    v_x_mps: float
    events_s: list[float]

    @property
    def t(self) -> np.ndarray:
        return self.cols['t_s']


def plot_context(run: Run, cfg: Config | None) -> PlotContext:
    if cfg is not None:
        v_x = cfg.scenario.v_x_mps
        mode = {
            'none': 'open loop',
            'pi': 'PI law (no estimator)',
            'hosm': 'HOSM law',
            'sampled': 'sampled-data law',
        }[cfg.controller.mode]
        label = (
            f'{mode} at {cfg.controller.period_s * 1e3:g} ms, {cfg.plant.model} plant, '
            f'v_x = {cfg.scenario.v_x_kmh:g} km/h'
        )
        m = cfg.maneuver
        events = {
            'double_step': [m.t_start_s, m.t_reverse_s, m.t_end_s],
            'step': [m.t_start_s],
            'ramp': [m.t_start_s],
            'sine': [m.t_start_s, m.t_end_s],
            'chirp': [m.t_start_s, m.t_end_s],
        }.get(m.kind, [])
    else:
        v_x = speed_from_path_mps(run.columns)
        label = (
            f'{pathlib.Path(run.source).name}, configuration unknown, '
            f'v_x ≈ {v_x * 3.6:.3g} km/h (from the path)'
        )
        events = []
    t = run.columns['t_s']
    events = [e for e in events if t[0] < e < t[-1]]
    return PlotContext(run.columns, cfg, label, v_x, events)


def suptitle(ctx: PlotContext, spec: FigureSpec) -> str:
    return f'{spec.label}: {spec.title}   ·   {ctx.run_label.replace("v_x", "$v_x$")}'


def new_figure(
    ctx: PlotContext,
    spec: FigureSpec,
    rows: int,
    cols: int = 1,
    height_ratios: Sequence[float] | None = None,
    panel_height_in: float = 2.3,
) -> tuple[Figure, np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width = 10.0 if cols == 1 else 12.0
    fig = Figure(figsize=(width, 0.9 + panel_height_in * rows), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(
        rows,
        cols,
        sharex=True,
        squeeze=False,
        gridspec_kw={'height_ratios': height_ratios} if height_ratios else None,
    )
    fig.suptitle(suptitle(ctx, spec))
    for ax in axes.flat:
        ax.set_xlim(float(ctx.t[0]), float(ctx.t[-1]))
        for e in ctx.events_s:
            ax.axvline(e, color='0.75', linewidth=0.8, linestyle=':', zorder=0)
    for ax in axes[-1, :]:
        ax.set_xlabel('time t (s)')
    return fig, axes


def panel_title(ax: Axes, letter: str, text: str) -> None:
    ax.set_title(f'({letter}) {text}', loc='left')


def legend_above(ax: Axes) -> None:
    """Legend above the axes on the right, next to the panel title: it never covers data."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            handles,
            labels,
            loc='lower right',
            bbox_to_anchor=(1.0, 1.0),
            ncol=len(handles),
            borderaxespad=0.1,
            handlelength=2.6,
            columnspacing=1.2,
        )


def plot_series(
    ax: Axes, t: np.ndarray, y: np.ndarray, role: str, label: str | None = None, **kw: Any
) -> None:
    ax.plot(t, y, label=label, **{**STYLE[role], **kw})


def signal_panel(
    ax: Axes, t: np.ndarray, series: Sequence[tuple[np.ndarray, str, str]], quantity: str, unit: str
) -> float:
    """Plot ``(values, role, label)`` series on a common scaled unit; returns the factor."""
    factor, shown = scaled_unit([s[0] for s in series], unit)
    for values, role, label in series:
        if is_round_off([values], unit) and np.any(values != 0.0):
            label = f'{label} (zero up to round-off)'
        plot_series(ax, t, values * factor, role, label)
    if is_round_off([s[0] for s in series], unit):
        ax.set_ylim(-1.0, 1.0)  # an unscaled axis, where round-off shows as the zero it is
    ax.set_ylabel(f'{quantity} ({shown})')
    legend_above(ax)
    return factor


def error_panel(
    ax: Axes, t: np.ndarray, err: np.ndarray, quantity: str, unit: str, label: str
) -> None:
    factor, shown = scaled_unit([err], unit)
    ax.axhline(0.0, color='0.4', linewidth=0.8)
    plot_series(ax, t, err * factor, 'error', label)
    ax.set_ylabel(f'{quantity} ({shown})')
    legend_above(ax)


def limit_lines(ax: Axes, values: np.ndarray, limit: float, factor: float, label: str) -> None:
    """Dotted ±limit lines when the signal uses at least half of the limit."""
    if values.size and float(np.max(np.abs(values))) >= 0.5 * limit:
        for sign in (1.0, -1.0):
            ax.axhline(
                sign * limit * factor,
                color='0.35',
                linewidth=1.0,
                linestyle=':',
                label=label if sign > 0 else None,
            )
        legend_above(ax)
