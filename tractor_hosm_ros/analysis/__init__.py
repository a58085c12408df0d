"""Analysis of a closed-loop run: metrics, the paper's Figures 3–9, a field view, a report page.

:func:`analyze` writes into one directory ``metrics.json`` (the metrics of
:mod:`..core.metrics` and a ``run`` entry saying where the run came from), the figures of the
paper (Acosta Lúa et al. 2024, Figures 3–9) and a field view as PNG, and ``report.md`` /
``report.html``. Plots are in degrees and deg/s for angles and yaw rates (what a person reads),
SI otherwise. This package imports no ROS.

Modules: :mod:`.run` (reading and checking a run), :mod:`.geometry`, :mod:`.metrics`,
:mod:`.style` (plot building blocks), :mod:`.figures`, :mod:`.report`, :mod:`.pipeline`.
Studies over many runs: :mod:`.study` (the grid, its cells, the ratio and the verdicts),
:mod:`.study_engine` (the cells on Dask), :mod:`.grids` (the named grids),
:mod:`.study_figures` (their figures); :mod:`.compare` and :mod:`.slope_bound` behind their
commands.
"""

from .figures import FIGURES
from .geometry import (
    VehicleGeometry,
    ideal_path,
    lateral_offset_m,
    speed_from_path_mps,
    vehicle_geometry,
)
from .metrics import run_metrics
from .pipeline import REPORT_FORMATS, analyze, default_out_dir
from .report import AnalysisOutput
from .run import (
    AnalysisError,
    Run,
    RunDataError,
    check_columns,
    config_of,
    has_estimator,
    load_run,
    read_run_csv,
    read_summary,
)
from .style import FigureSpec, scaled_unit

__all__ = [
    'AnalysisError',
    'AnalysisOutput',
    'FIGURES',
    'FigureSpec',
    'REPORT_FORMATS',
    'Run',
    'RunDataError',
    'VehicleGeometry',
    'analyze',
    'check_columns',
    'config_of',
    'default_out_dir',
    'has_estimator',
    'ideal_path',
    'lateral_offset_m',
    'load_run',
    'read_run_csv',
    'read_summary',
    'run_metrics',
    'scaled_unit',
    'speed_from_path_mps',
    'vehicle_geometry',
]
