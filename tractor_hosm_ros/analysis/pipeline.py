"""The whole analysis of a run: metrics, figures and report pages into one folder."""

from __future__ import annotations

import json
import pathlib
from typing import Callable, Sequence

from .figures import DRAW, FIGURES
from .metrics import run_metrics
from .report import AnalysisOutput, write_html_report, write_markdown_report, write_text
from .run import AnalysisError, Run, check_columns, config_of
from .style import RC_PARAMS, load_matplotlib, plot_context

# --- the whole analysis -----------------------------------------------------------------------

REPORT_FORMATS = ('md', 'html')


def default_out_dir(source: str | pathlib.Path) -> pathlib.Path:
    """``<dir>/<name>_analysis`` next to a run file or bag directory."""
    p = pathlib.Path(source)
    stem = p.name if p.is_dir() else p.stem
    return p.parent / f'{stem}_analysis'


def analyze(
    run: Run,
    out_dir: str | pathlib.Path,
    *,
    dpi: float = 110.0,
    reports: Sequence[str] = REPORT_FORMATS,
    progress: Callable[[str], None] | None = None,
) -> AnalysisOutput:
    """Write the metrics, the figures and the report page of ``run`` into ``out_dir``.

    Parameters
    ----------
    run
        The run; its columns are checked first.
    out_dir
        Output directory, created if needed; existing files of the same names are replaced.
    dpi
        Resolution of the PNG figures.
    reports
        Which report pages to write: any of ``'md'``, ``'html'``.
    progress
        Called with a short message before each step (figures take a moment each).

    Raises
    ------
    RunDataError
        If the run's columns or configuration are invalid.
    AnalysisError
        If matplotlib is missing or the output cannot be written.
    """
    say = progress or (lambda _msg: None)
    run.columns = check_columns(run.columns, run.source)
    cfg = config_of(run)
    if not all(r in REPORT_FORMATS for r in reports):
        raise AnalysisError(
            f'unknown report format in {list(reports)}; choose from {", ".join(REPORT_FORMATS)}'
        )
    out_path = pathlib.Path(out_dir)
    try:
        out_path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AnalysisError(
            f'cannot create the output directory {out_path}: {err.strerror}'
        ) from err
    metrics = run_metrics(run, cfg)
    result = AnalysisOutput(out_path, out_path / 'metrics.json', metrics=metrics)
    estimator = bool(metrics['run']['estimator'])
    if cfg is None:
        result.notes.append(
            'The run carries no configuration: the speed was recovered from '
            'the recorded path, the implement is not drawn in the field view '
            'and no parameters are listed (give --json or --config).'
        )
    if not estimator:
        mode = cfg.controller.mode if cfg is not None else 'unknown'
        reason = f'this run had no estimator (controller mode {mode}; the χ columns are zero)'
        for spec in FIGURES:
            if spec.needs_estimator:
                result.skipped[spec.name] = reason
        result.notes.append(
            f'Figures 8 and 9 (estimator outputs) are not drawn: {reason}. The '
            'true lumped uncertainty δ is still summarised in the metrics.'
        )
    write_text(result.metrics_path, json.dumps(metrics, indent=2, allow_nan=False) + '\n')

    matplotlib = load_matplotlib()
    ctx = plot_context(run, cfg)
    todo = [s for s in FIGURES if s.name not in result.skipped]
    with matplotlib.rc_context(RC_PARAMS):
        for i, spec in enumerate(todo, 1):
            say(f'[{i}/{len(todo)}] {spec.label}: {spec.title}')
            fig = DRAW[spec.name](ctx, spec)
            path = out_path / spec.filename
            try:
                fig.savefig(path, dpi=dpi)
            except OSError as err:
                raise AnalysisError(f'cannot write {path}: {err.strerror}') from err
            result.figures[spec.name] = path
    title = f'Run analysis: {ctx.run_label}'
    if 'md' in reports:
        result.reports.append(write_markdown_report(out_path / 'report.md', result, cfg, title))
    if 'html' in reports:
        result.reports.append(write_html_report(out_path / 'report.html', result, cfg, title))
    return result
