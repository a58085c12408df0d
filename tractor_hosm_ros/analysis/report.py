"""The report pages of a run (Markdown and HTML): run, metrics, figures, configuration."""

from __future__ import annotations

import html
import pathlib
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from ..core.params import Config, flatten, parameter_specs, to_mapping
from .figures import FIGURES
from .metrics import DEGREE_UNITS, METRIC_LABELS
from .run import AnalysisError
from .style import RAD2DEG

# --- report --------------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    if value is None:
        return '—'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if value == 0.0:
            return '0'
        return f'{value:.4g}' if 1e-3 <= abs(value) < 1e5 else f'{value:.3e}'
    return str(value)


def metrics_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """``(quantity, value with SI unit, value in degrees or '')`` rows of the metrics table."""
    rows: list[tuple[str, str, str]] = []
    for key, (label, unit) in METRIC_LABELS.items():
        if key not in metrics:
            continue
        value = metrics[key]
        deg = ''
        if unit in DEGREE_UNITS and isinstance(value, float):
            deg = f'{_fmt(value * RAD2DEG)} {DEGREE_UNITS[unit]}'
        if value is not None:
            shown = f'{_fmt(value)} {unit}'
        else:
            shown = '— (no estimator)' if 'chi2' in key else '—'
        rows.append((label, shown, deg))
    return rows


def config_rows(cfg: Config) -> list[tuple[str, str, str, str, str]]:
    """``(parameter, value, unit, description, source)`` rows of the configuration table.

    Values are shown exactly (shortest round-trip form). ``source`` is the label of the
    package default in the parameter records (``paper`` or ``assumption``) when the run used
    the default, and ``changed (default ..., label)`` otherwise.
    """
    values = flatten(to_mapping(cfg))
    rows = []
    for name, default, meta in parameter_specs(Config):
        value = values.get(name)
        source = meta.get('source') or ''
        note = source if value == default else f'changed (default {default}, {source})'
        rows.append((name, str(value), meta.get('unit', ''), meta.get('doc', ''), note))
    return rows


@dataclass
class AnalysisOutput:
    """What :func:`analyze` wrote, and why it left something out."""

    out_dir: pathlib.Path
    metrics_path: pathlib.Path
    figures: dict[str, pathlib.Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    reports: list[pathlib.Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)


def _describe_run(metrics: Mapping[str, Any]) -> list[tuple[str, str]]:
    r = metrics['run']
    rows = [
        ('source', f'{r["source"]} ({r.get("format")})'),
        (
            'ticks',
            f'{r["ticks"]} from {r["t_first_s"]:g} s to {r["t_last_s"]:g} s, period '
            f'{r["period_s"] * 1e3:.4g} ms',
        ),
        ('controller', _fmt(r.get('controller'))),
        ('plant', _fmt(r.get('plant'))),
        ('AFS form', _fmt(r.get('plant_form'))),
        ('maneuver', _fmt(r.get('maneuver'))),
        (
            'speed v_x',
            f'{r["v_x_kmh"]:.4g} km/h' + (' (from the recorded path)' if r.get('v_x_from') else ''),
        ),
        ('estimator', _fmt(r['estimator'])),
        ('configuration from', _fmt(r.get('config_source'))),
    ]
    summary = r.get('summary') or {}
    if summary:
        rows.append(
            (
                'outcome',
                f'{summary.get("message", "—")}; actuator limit reached on '
                f'{_fmt(summary.get("saturated_ticks"))} ticks',
            )
        )
    return rows


def _md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    def cell(s: str) -> str:
        return str(s).replace('|', '\\|')

    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(cell(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines)


def write_markdown_report(
    path: pathlib.Path, out: AnalysisOutput, cfg: Config | None, title: str
) -> pathlib.Path:
    """``report.md``: run, metrics, every figure (relative paths), notes, configuration."""
    parts = [
        f'# {title}',
        '',
        _md_table(('run', ''), _describe_run(out.metrics)),
        '',
        '## Metrics',
        '',
        _md_table(('quantity', 'value', 'in degrees'), metrics_rows(out.metrics)),
        '',
    ]
    if out.notes:
        parts += ['## Notes', ''] + [f'- {n}' for n in out.notes] + ['']
    parts += ['## Figures', '']
    for spec in FIGURES:
        if spec.name in out.figures:
            parts += [
                f'### {spec.label}: {spec.title}',
                '',
                f'![{spec.label}: {spec.title}]({out.figures[spec.name].name})',
                '',
                spec.caption,
                '',
            ]
        else:
            parts += [
                f'### {spec.label}: {spec.title}',
                '',
                f'*Not drawn: {out.skipped.get(spec.name, "")}*',
                '',
            ]
    parts += ['## Configuration', '']
    if cfg is None:
        parts += ['The run carries no configuration (give `--json` or `--config`).', '']
    else:
        parts += [
            'Every parameter of the run; *source* is the label of the package default '
            '(paper or assumption, as in doc/model.md), or says that the run changed it.',
            '',
            _md_table(('parameter', 'value', 'unit', 'description', 'source'), config_rows(cfg)),
            '',
        ]
    write_text(path, '\n'.join(parts))
    return path


_HTML_STYLE = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; max-width: 1180px;
       margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } td.num { font-variant-numeric: tabular-nums; white-space: nowrap; }
figure { margin: 1.2em 0 2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.95em; color: #444; max-width: 62em; }
.note { background: #fff8e1; border-left: 4px solid #f0b400; padding: 0.4em 0.8em; }
nav a { margin-right: 1em; }
"""


def write_html_report(
    path: pathlib.Path, out: AnalysisOutput, cfg: Config | None, title: str
) -> pathlib.Path:
    """``report.html``: the same content as the Markdown report, figures by relative path."""
    e = html.escape

    def table(header: Sequence[str], rows: Iterable[Sequence[str]], num: Sequence[int] = ()) -> str:
        head = ''.join(f'<th>{e(h)}</th>' for h in header)
        body = ''.join(
            '<tr>'
            + ''.join(
                f'<td class="num">{e(str(c))}</td>' if i in num else f'<td>{e(str(c))}</td>'
                for i, c in enumerate(row)
            )
            + '</tr>'
            for row in rows
        )
        return f'<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'

    parts = [
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{e(title)}'
        f'</title><style>{_HTML_STYLE}</style></head><body>',
        f'<h1>{e(title)}</h1>',
        '<nav>'
        + ''.join(f'<a href="#{s.name}">{e(s.label)}</a>' for s in FIGURES)
        + '<a href="#configuration">Configuration</a></nav>',
        table(('run', ''), _describe_run(out.metrics)),
        '<h2>Metrics</h2>',
        table(('quantity', 'value', 'in degrees'), metrics_rows(out.metrics), num=(1, 2)),
    ]
    if out.notes:
        parts.append('<h2>Notes</h2>' + ''.join(f'<p class="note">{e(n)}</p>' for n in out.notes))
    parts.append('<h2>Figures</h2>')
    for spec in FIGURES:
        head = f'<h3 id="{spec.name}">{e(spec.label)}: {e(spec.title)}</h3>'
        if spec.name in out.figures:
            src = e(out.figures[spec.name].name)
            parts.append(
                f'{head}<figure><img src="{src}" alt="{e(spec.label)}: '
                f'{e(spec.title)}"><figcaption>{e(spec.caption)}</figcaption>'
                '</figure>'
            )
        else:
            parts.append(
                f'{head}<p class="note">Not drawn: {e(out.skipped.get(spec.name, ""))}</p>'
            )
    parts.append('<h2 id="configuration">Configuration</h2>')
    if cfg is None:
        parts.append('<p>The run carries no configuration (give --json or --config).</p>')
    else:
        parts.append(
            '<p>Every parameter of the run; <em>source</em> is the label of the '
            'package default (paper or assumption, as in doc/model.md), or says that the '
            'run changed it.</p>'
        )
        parts.append(
            table(
                ('parameter', 'value', 'unit', 'description', 'source'), config_rows(cfg), num=(1,)
            )
        )
    parts.append('</body></html>\n')
    write_text(path, '\n'.join(parts))
    return path


def write_text(path: pathlib.Path, text: str) -> None:
    """Write ``text`` to ``path``; an OS error becomes an :class:`AnalysisError` naming it."""
    try:
        path.write_text(text, encoding='utf-8')
    except OSError as err:
        raise AnalysisError(f'cannot write {path}: {err.strerror}') from err
