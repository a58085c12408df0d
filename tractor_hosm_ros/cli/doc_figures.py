"""``tractor-hosm doc-figures``: the pictures of doc/, drawn from the code they show.

Four figures, each from one source in the code, so none can drift from what it shows:

``geometry.png``
    tractor and implement seen from above: REP 103 axes, angles, tire forces and the yaw
    moment with their positive senses (doc/model.md §1–§3), the points placed by
    :func:`~..analysis.geometry.vehicle_geometry` at the configuration's lengths;
``graph.png``
    the closed-loop node graph: every node of :data:`~..nodes.registry.GRAPH_NODES`, each
    topic from a node's ``publishes`` to the nodes that list it in ``subscribes``;
``gate.png``
    the safety gate's state machine, from its transition table in ``core/safety.py``;
``tick.png``
    the data flow of one control tick: the calls :class:`~..core.tick.ClosedLoop` makes on
    its stages, in order, recorded while it ticks, with the node that runs each stage.

Each PNG carries the data it was drawn from as a text chunk (:data:`DATA_KEY`, JSON), so
``test/test_doc_figures.py`` checks the figures in doc/ against the current code without
comparing pixels.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import pathlib
from typing import Any, Callable

from ..core import safety, topics
from ..core.errors import ExitCode, TractorHosmError
from ..core.params import Config, load_config, with_overrides
from ..core.resources import config_path

HELP = 'draw the figures of doc/ (geometry, node graph, safety gate, control tick)'
DESCRIPTION = """\
Draw the documentation's figures from the code: the tractor and implement geometry with its
sign conventions, the node graph with its topics, the safety gate's state machine and the data
flow of one control tick. Each PNG embeds the data it was drawn from; the test suite checks the
committed figures against the code.

Example: tractor-hosm doc-figures --out doc
"""

DATA_KEY = 'tractor_hosm_ros figure data'
"""The PNG text chunk holding a figure's source data (JSON)."""

NODE_COLOURS = {
    'sim_node': '#4c72b0',
    'steer_node': '#55a868',
    'reference_node': '#8172b2',
    'estimator_node': '#dd8452',
    'controller_node': '#c44e52',
}

STAGE_NODES = {
    'driver': 'steer_node',
    'sensors': 'sim_node',
    'reference': 'reference_node',
    'reference_true': 'sim_node',
    'estimator': 'estimator_node',
    'observer': 'estimator_node',
    'controller': 'controller_node',
    'plant': 'sim_node',
}
"""The node that runs each stage of :class:`~..core.tick.ClosedLoop` (``core/tick.py``)."""


class FigureError(TractorHosmError):
    """A figure cannot be drawn (no matplotlib, an unwritable folder)."""

    exit_code = ExitCode.USAGE


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        '--out',
        metavar='DIR',
        default='doc',
        help='folder to write the PNG files into (default: doc)',
    )
    p.add_argument(
        '--only',
        choices=tuple(FIGURES),
        action='append',
        help='draw only this figure (repeatable); default: all',
    )


def cmd_doc_figures(args: argparse.Namespace) -> int:
    out = pathlib.Path(args.out)
    for name in args.only or FIGURES:
        path = write_figure(name, out)
        print(f'wrote {path}')
    return int(ExitCode.OK)


def paper_config() -> Config:
    """The configuration the figures show: the paper scenario (``double_step.yaml``)."""
    return load_config(config_path('double_step.yaml'))


# --- the data each figure is drawn from -----------------------------------------------------


def geometry_data(cfg: Config | None = None) -> dict[str, Any]:
    """Points (m) of tractor and implement at an illustrative pose: heading 0, hitch angle
    ``θ`` and front-wheel angle ``δ_f`` positive (a left turn), from the configured lengths."""
    import numpy as np

    from ..analysis.geometry import vehicle_geometry

    cfg = cfg or paper_config()
    theta, delta_f = math.radians(12.0), math.radians(15.0)
    cols = {
        'heading_rad': np.array([0.0]),
        'hitch_angle_rad': np.array([theta]),
        'x_m': np.array([0.0]),
        'y_m': np.array([0.0]),
    }
    geo = vehicle_geometry(cols, cfg)
    v = cfg.vehicle
    return {
        'lengths_m': {
            'l_f_t': v.l_f_t_m,
            'l_r_t': v.l_r_t_m,
            'l_p': v.l_p_m,
            'l_f_i': v.l_f_i_m,
            'l_r_i': v.l_r_i_m,
        },
        'theta_rad': theta,
        'delta_f_rad': delta_f,
        'points_m': {
            name: [float(c) for c in getattr(geo, name)[0]]
            for name in ('cg', 'front_axle', 'rear_axle', 'hitch', 'implement_cg', 'implement_axle')
        },
        'implement_heading_rad': float(geo.implement_heading_rad[0]),
    }


def graph_data() -> dict[str, Any]:
    """Nodes of the closed-loop graph, per topic its publisher and readers, the tick rate of
    the paper run (every topic is published once per tick in lockstep) and the topics
    published once, latched."""
    from ..nodes.registry import GRAPH_NODES, NODES

    edges = []
    for pub in GRAPH_NODES:
        for topic in NODES[pub].publishes:
            readers = [n for n in GRAPH_NODES if topic in NODES[n].subscribes]
            edges.append(
                {
                    'topic': topic,
                    'from': pub,
                    'to': readers,
                    'type': topics.TOPIC_TYPES.get(topic, ''),
                }
            )
    period_s = paper_config().controller.period_s
    return {
        'nodes': list(GRAPH_NODES),
        'edges': edges,
        'tick_rate_hz': 1.0 / period_s,
        'latched': [topics.RUN_CONFIG],
    }


def gate_data() -> dict[str, Any]:
    """The gate's states and its transitions ``(state, condition, next state)``."""
    rows = gate_transitions()
    return {
        'states': [s.value for s in safety.GateState],
        'transitions': [
            [str(getattr(r[0], 'value', r[0])), str(r[1]), str(getattr(r[2], 'value', r[2]))]
            for r in rows
        ],
    }


def gate_transitions() -> tuple[tuple[Any, str, Any], ...]:
    """``(state, condition, next_state)`` of every row of the gate's transition table,
    ``core/safety.py``'s :data:`~..core.safety.TRANSITIONS`."""
    return tuple((r.state, r.condition, r.next_state) for r in safety.TRANSITIONS)


def tick_data(cfg: Config | None = None) -> dict[str, Any]:
    """The calls one tick of :class:`~..core.tick.ClosedLoop` makes on its stages, in order
    (recorded on the second tick of the paper run in ``hosm`` mode, and of the
    ``predictive`` mode's), with each call's parameters and the node that runs it."""
    cfg = cfg or paper_config()
    return {
        mode: tick_calls(with_overrides(cfg, {'controller.mode': mode}))
        for mode in ('hosm', 'predictive')
    }


def tick_calls(cfg: Config) -> list[dict[str, Any]]:
    """``[{stage, method, parameters, node}]`` in the order one tick calls them."""
    from ..core.tick import ClosedLoop

    loop = ClosedLoop(cfg)
    calls: list[dict[str, Any]] = []
    for attr, value in list(vars(loop).items()):
        if type(value).__module__.startswith('tractor_hosm_ros.core'):
            setattr(loop, attr, _Recorder(attr, value, calls))
    loop.tick()
    calls.clear()
    loop.tick()
    return calls


class _Recorder:
    """Stands in for a stage: passes everything through, records the methods called."""

    def __init__(self, name: str, target: Any, calls: list[dict[str, Any]]) -> None:
        self._name, self._target, self._calls = name, target, calls

    def __getattr__(self, attr: str) -> Any:
        value = getattr(self._target, attr)
        if not inspect.ismethod(value):
            return value
        name, calls = self._name, self._calls

        def recorded(*args: Any, **kwargs: Any) -> Any:
            params = [p for p in inspect.signature(value).parameters]
            calls.append(
                {
                    'stage': name,
                    'method': attr,
                    'parameters': params,
                    'node': STAGE_NODES.get(name, '?'),
                }
            )
            return value(*args, **kwargs)

        return recorded


FIGURE_DATA: dict[str, Callable[[], dict[str, Any]]] = {
    'geometry': geometry_data,
    'graph': graph_data,
    'gate': gate_data,
    'tick': tick_data,
}


# --- drawing --------------------------------------------------------------------------------


def _matplotlib() -> Any:
    try:
        from matplotlib.figure import Figure
        from matplotlib.patches import FancyArrowPatch, Polygon
    except ModuleNotFoundError as err:
        raise FigureError(
            f"figures need matplotlib: pip install '.[plot]' (missing module {err.name})"
        ) from err
    return Figure, FancyArrowPatch, Polygon


def _arrow(
    ax: Any,
    start: Any,
    end: Any,
    colour: str = 'k',
    lw: float = 1.5,
    rad: float = 0.0,
    style: str = '-|>',
    ms: float = 12.0,
    **kwargs: Any,
) -> None:
    _, FancyArrowPatch, _ = _matplotlib()
    ax.add_patch(
        FancyArrowPatch(
            tuple(start),
            tuple(end),
            arrowstyle=style,
            mutation_scale=ms,
            color=colour,
            lw=lw,
            connectionstyle=f'arc3,rad={rad}',
            **kwargs,
        )
    )


def _box(
    ax: Any,
    centre: Any,
    length: float,
    width: float,
    heading: float,
    colour: str,
    alpha: float = 0.25,
) -> None:
    _, _, Polygon = _matplotlib()
    c, s = math.cos(heading), math.sin(heading)
    corners = [
        (centre[0] + c * dx - s * dy, centre[1] + s * dx + c * dy)
        for dx, dy in (
            (-length / 2, -width / 2),
            (length / 2, -width / 2),
            (length / 2, width / 2),
            (-length / 2, width / 2),
        )
    ]
    ax.add_patch(Polygon(corners, closed=True, fc=colour, ec=colour, alpha=alpha))


def _edge(
    ax: Any, start: Any, end: Any, label: str, colour: str, rad: float, shrink: float
) -> None:
    """A curved arrow from ``start`` to ``end`` with ``label`` at its bulge (arc3: the control
    point is offset by ``rad`` times the length, to the left of the direction)."""
    (xa, ya), (xb, yb) = start, end
    _arrow(ax, start, end, colour, lw=1.2, rad=rad, shrinkA=shrink, shrinkB=shrink)
    mx, my = (xa + xb) / 2 + rad * (yb - ya) * 0.5, (ya + yb) / 2 - rad * (xb - xa) * 0.5
    ax.text(
        mx,
        my,
        label,
        fontsize=7,
        ha='center',
        va='center',
        color=colour,
        bbox={'fc': 'white', 'ec': 'none', 'alpha': 0.85, 'pad': 0.5},
    )


def _canvas(width_in: float, height_in: float) -> tuple[Any, Any]:
    """A figure of that size (inches) and its one axes."""
    Figure, _, _ = _matplotlib()
    fig = Figure(figsize=(width_in, height_in))
    return fig, fig.add_subplot()


def _diagram(ax: Any, xlim: tuple[float, float], ylim: tuple[float, float], title: str) -> None:
    """Limits, no axes, the title."""
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.axis('off')
    ax.set_title(title, fontsize=10)


def draw_geometry(data: dict[str, Any]) -> Any:
    fig, ax = _canvas(10, 5.0)
    p = {k: tuple(v) for k, v in data['points_m'].items()}
    psi_i, delta = data['implement_heading_rad'], data['delta_f_rad']
    L = data['lengths_m']
    # bodies
    _box(
        ax,
        ((p['front_axle'][0] + p['rear_axle'][0]) / 2, 0.0),
        L['l_f_t'] + L['l_r_t'] + 0.9,
        1.9,
        0.0,
        '#4c72b0',
    )
    imp_centre = (
        (p['hitch'][0] + p['implement_axle'][0]) / 2 + 0.0,
        (p['hitch'][1] + p['implement_axle'][1]) / 2,
    )
    _box(ax, imp_centre, L['l_f_i'] + L['l_r_i'] + 0.6, 2.2, psi_i, '#dd8452')
    ax.plot([p['hitch'][0], p['rear_axle'][0]], [p['hitch'][1], p['rear_axle'][1]], 'k-', lw=2)
    ax.plot(
        [p['hitch'][0], p['implement_axle'][0]],
        [p['hitch'][1], p['implement_axle'][1]],
        '-',
        color='#8c4b1f',
        lw=2,
    )
    # wheels: front turned by δ_f, rear and implement along their bodies
    for name, heading in (('front_axle', delta), ('rear_axle', 0.0), ('implement_axle', psi_i)):
        x, y = p[name]
        c, s = math.cos(heading), math.sin(heading)
        ax.plot(
            [x - 0.45 * c, x + 0.45 * c],
            [y - 0.45 * s, y + 0.45 * s],
            '-',
            color='0.15',
            lw=6,
            solid_capstyle='butt',
        )
    for name, label in (('cg', 'CG$_t$'), ('hitch', 'hitch'), ('implement_cg', '')):
        ax.plot(*p[name], 'ko', ms=5)
        ax.annotate(label, p[name], xytext=(4, -14), textcoords='offset points', fontsize=9)
    # body frame at the tractor CG (REP 103: x forward, y left, z up out of the page)
    cg = p['cg']
    _arrow(ax, cg, (cg[0] + 1.3, cg[1]), 'tab:red', lw=2)
    _arrow(ax, cg, (cg[0], cg[1] + 1.3), 'tab:green', lw=2)
    ax.text(
        cg[0] + 0.7,
        cg[1] - 0.3,
        '$x$ forward, $v_x > 0$',
        color='tab:red',
        fontsize=9,
        va='top',
        ha='center',
    )
    ax.text(cg[0] + 0.05, cg[1] + 1.35, '$y$ left, $v_y$', color='tab:green', fontsize=9)
    ax.plot(*cg, marker='o', ms=11, mfc='none', mec='tab:blue')
    ax.plot(*cg, marker='.', ms=4, color='tab:blue')
    ax.text(cg[0] - 0.25, cg[1] + 0.25, '$z$ up', color='tab:blue', fontsize=9, ha='right')
    # yaw rate and yaw moment: positive counter-clockwise
    _arrow(ax, (cg[0] + 0.55, cg[1] - 0.55), (cg[0] + 0.55, cg[1] + 0.55), 'tab:purple', rad=0.9)
    ax.text(
        cg[0] + 0.95, cg[1] + 0.5, r'$\omega_t$, $M_z$ > 0 (CCW)', color='tab:purple', fontsize=9
    )
    # front wheel angle δ_f = δ_d + δ_c
    fa = p['front_axle']
    ax.plot([fa[0], fa[0] + 1.6], [fa[1], fa[1]], ':', color='0.4')
    ax.plot(
        [fa[0], fa[0] + 1.6 * math.cos(delta)],
        [fa[1], fa[1] + 1.6 * math.sin(delta)],
        '-',
        color='0.3',
        lw=1,
    )
    _arrow(
        ax,
        (fa[0] + 1.4, fa[1]),
        (fa[0] + 1.4 * math.cos(delta), fa[1] + 1.4 * math.sin(delta)),
        '0.2',
        lw=1,
        rad=0.3,
        ms=8,
    )
    ax.text(fa[0] + 1.65, fa[1] + 0.12, r'$\delta_f = \delta_d + \delta_c > 0$ (left)', fontsize=9)
    # hitch angle θ = ψ_t − ψ_i between the tractor axis and the implement's
    h = p['hitch']
    ax.plot([h[0], h[0] - 2.4], [h[1], h[1]], ':', color='0.4')
    _arrow(
        ax,
        (h[0] - 2.2 * math.cos(psi_i), h[1] - 2.2 * math.sin(psi_i)),
        (h[0] - 2.2, h[1]),
        '0.2',
        lw=1,
        rad=0.25,
        ms=8,
    )
    ax.text(
        h[0] - 1.2, h[1] - 0.3, r'$\theta = \psi_t - \psi_i > 0$', fontsize=9, ha='center', va='top'
    )
    # lateral tire forces, positive to the left of each wheel
    for name, heading, label in (
        ('front_axle', delta, '$F_f$'),
        ('rear_axle', 0.0, '$F_r$'),
        ('implement_axle', psi_i, '$F_i$'),
    ):
        x, y = p[name]
        n = (-math.sin(heading), math.cos(heading))
        _arrow(ax, (x, y), (x + 1.0 * n[0], y + 1.0 * n[1]), 'tab:olive', lw=2)
        ax.text(
            x + 1.05 * n[0] + 0.05,
            y + 1.05 * n[1],
            label + ' (α > 0)',
            color='tab:olive',
            fontsize=9,
        )
    # dimensions along the bodies
    y_dim = -1.55
    marks = [
        ('front_axle', 'cg', 'l_f_t', r'$l_{f,t}$'),
        ('cg', 'rear_axle', 'l_r_t', r'$l_{r,t}$'),
    ]
    for a, b, key, symbol in marks:
        xa, xb = p[a][0], p[b][0]
        ax.annotate('', (xa, y_dim), (xb, y_dim), arrowprops={'arrowstyle': '<->', 'lw': 0.8})
        ax.text(
            (xa + xb) / 2, y_dim - 0.1, f'{symbol} {L[key]:g} m', ha='center', va='top', fontsize=8
        )
    y2 = -2.25
    ax.annotate('', (cg[0], y2), (h[0], y2), arrowprops={'arrowstyle': '<->', 'lw': 0.8})
    ax.text(
        (cg[0] + h[0]) / 2, y2 - 0.1, rf'$l_p$ {L["l_p"]:g} m', ha='center', va='top', fontsize=8
    )
    ia, ic = p['implement_axle'], p['implement_cg']
    nx, ny = math.sin(psi_i), -math.cos(psi_i)  # right of the implement's axis
    ax.text(
        (h[0] + ic[0]) / 2 + 0.45 * nx,
        (h[1] + ic[1]) / 2 + 0.45 * ny,
        rf'$l_{{f,i}}$ {L["l_f_i"]:g} m',
        fontsize=8,
        ha='center',
        va='center',
        rotation=math.degrees(psi_i),
    )
    ax.text(
        ia[0] + 0.9 * nx,
        ia[1] + 0.9 * ny,
        rf'axle $l_{{r,i}}$ {L["l_r_i"]:g} m behind'
        '\nCG$_i$',
        fontsize=8,
        ha='center',
        va='center',
    )
    ax.set_aspect('equal')
    ax.set_xlim(ia[0] - 1.6, fa[0] + 4.4)
    ax.set_ylim(-2.8, 2.4)
    ax.set_xlabel('x (m), tractor body frame at the CG')
    ax.set_ylabel('y (m)')
    ax.set_title(
        'Tractor and implement from above: REP 103 axes and positive senses (doc/model.md §1–§3)',
        fontsize=10,
    )
    ax.grid(alpha=0.2)
    return fig


def draw_graph(data: dict[str, Any]) -> Any:
    fig, ax = _canvas(12, 8.5)
    nodes = data['nodes']
    pos = {
        n: (
            math.cos(math.pi / 2 + 2 * math.pi * i / len(nodes)) * 4.0,
            math.sin(math.pi / 2 + 2 * math.pi * i / len(nodes)) * 3.0,
        )
        for i, n in enumerate(nodes)
    }
    pairs: dict[tuple[str, str], list[str]] = {}
    unread: dict[str, list[str]] = {n: [] for n in nodes}
    for e in data['edges']:
        if e['topic'] == topics.CLOCK:
            continue
        for r in e['to']:
            pairs.setdefault((e['from'], r), []).append(e['topic'])
        if not e['to']:
            unread[e['from']].append(e['topic'])
    for (a, b), names in pairs.items():
        _edge(ax, pos[a], pos[b], '\n'.join(names), NODE_COLOURS.get(a, 'k'), 0.18, 40)
    for n, (x, y) in pos.items():
        ax.text(
            x,
            y,
            n,
            ha='center',
            va='center',
            fontsize=11,
            color='white',
            weight='bold',
            bbox={'boxstyle': 'round,pad=0.5', 'fc': NODE_COLOURS.get(n, 'k')},
        )
    lines = ['Read by no node of the graph (the recorder and the run logger take them):']
    for n, names in unread.items():
        for i in range(0, len(names), 4):
            lines.append(('    ' if i else f'  {n}: ') + ', '.join(names[i : i + 4]))
    lines.append(
        f'sim_node publishes /clock after each tick; every topic is published once per '
        f'control tick (lockstep: {data["tick_rate_hz"]:g} Hz in the paper run), '
        f'{", ".join(data["latched"])} once, latched.'
    )
    ax.text(-6.0, -3.75, '\n'.join(lines), ha='left', va='top', fontsize=7.5, color='0.3')
    _diagram(
        ax,
        (-6.2, 6.2),
        (-5.6, 3.6),
        'The closed-loop node graph: who publishes which topic to whom (nodes/registry.py)',
    )
    return fig


def draw_gate(data: dict[str, Any]) -> Any:
    fig, ax = _canvas(10, 7)
    states = data['states']
    layout = {
        'FAULT': (0.0, 2.2),
        'DISENGAGED': (-3.0, 0.0),
        'ARMING': (0.0, -2.2),
        'ENGAGED': (3.0, 0.0),
    }
    pos = {s: layout.get(s, (2.0 * i - 3.0, -3.5)) for i, s in enumerate(states)}
    by_pair: dict[tuple[str, str], list[str]] = {}
    for src, cond, dst in data['transitions']:
        by_pair.setdefault((src, dst), []).append(cond)
    for (src, dst), conds in by_pair.items():
        label = '\n'.join(conds)
        if src == dst:
            x, y = pos[src]
            ax.text(
                x,
                y + 0.42 if y >= 0 else y - 0.42,
                'stays: ' + ', '.join(conds),
                ha='center',
                va='bottom' if y >= 0 else 'top',
                fontsize=7,
                color='0.35',
            )
            continue
        _edge(ax, pos[src], pos[dst], label, 'tab:blue', 0.2, 35)
    colours = {'FAULT': '#c44e52', 'DISENGAGED': '0.45', 'ARMING': '#dd8452', 'ENGAGED': '#55a868'}
    for s, (x, y) in pos.items():
        ax.text(
            x,
            y,
            s,
            ha='center',
            va='center',
            fontsize=11,
            color='white',
            weight='bold',
            bbox={'boxstyle': 'round,pad=0.6', 'fc': colours.get(s, 'k')},
        )
    ax.text(
        0,
        -3.6,
        'Evaluated at every command; the first true condition decides '
        "(core/safety.py). Output: the law's request, clipped, only in ENGAGED;\n"
        'elsewhere a ramp to zero at the rate limits.',
        ha='center',
        fontsize=8,
        color='0.3',
    )
    _diagram(
        ax,
        (-4.5, 4.5),
        (-4.0, 3.2),
        "The safety gate's state machine (first true condition -> next state)",
    )
    return fig


def draw_tick(data: dict[str, Any]) -> Any:
    Figure, _, _ = _matplotlib()
    modes = list(data)
    n = max(len(calls) for calls in data.values())
    fig = Figure(figsize=(8.5 * len(modes), 0.5 * n + 1.2))
    for i, mode in enumerate(modes):
        ax = fig.add_subplot(1, len(modes), i + 1)
        calls = data[mode]
        for k, c in enumerate(calls):
            y = -k
            colour = NODE_COLOURS.get(c['node'], '0.5')
            params = ', '.join(p for p in c['parameters'])
            ax.text(
                0.25,
                y,
                f'{c["stage"]}.{c["method"]}({params})',
                ha='left',
                va='center',
                fontsize=7.5,
                family='monospace',
                transform=ax.get_yaxis_transform(),
                bbox={'boxstyle': 'round,pad=0.35', 'fc': colour, 'alpha': 0.25, 'ec': colour},
            )
            ax.text(
                0.0,
                y,
                c['node'],
                ha='left',
                va='center',
                fontsize=8,
                color=colour,
                transform=ax.get_yaxis_transform(),
            )
            if k:
                _arrow(ax, (-0.35, y + 0.72), (-0.35, y + 0.28), '0.4', lw=0.8, ms=7)
        _diagram(ax, (-1.0, 1.0), (-n + 0.4, 0.8), f'one tick, controller.mode = {mode}')
    fig.suptitle(
        'Data flow of one control tick: the calls ClosedLoop.tick makes, in order '
        '(core/tick.py), and the node that runs each',
        fontsize=10,
    )
    fig.subplots_adjust(left=0.02, right=0.98, top=0.9, bottom=0.02, wspace=0.3)
    return fig


DRAW: dict[str, Callable[[dict[str, Any]], Any]] = {
    'geometry': draw_geometry,
    'graph': draw_graph,
    'gate': draw_gate,
    'tick': draw_tick,
}

FIGURES = tuple(FIGURE_DATA)
"""Every figure's name; the file is ``<name>.png``."""


def canonical(data: Any) -> Any:
    """``data`` as JSON gives it back (tuples as lists), for comparisons."""
    return json.loads(json.dumps(data))


def write_figure(name: str, out: pathlib.Path) -> pathlib.Path:
    """Draw figure ``name`` from the code's data into ``out/<name>.png``, the data embedded."""
    data = canonical(FIGURE_DATA[name]())
    fig = DRAW[name](data)
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    path = out / f'{name}.png'
    try:
        out.mkdir(parents=True, exist_ok=True)
        fig.savefig(
            path,
            dpi=100,
            bbox_inches='tight',
            metadata={DATA_KEY: json.dumps(data, sort_keys=True), 'Software': None},
        )
    except OSError as err:
        raise FigureError(f'cannot write {path}: {err.strerror}') from err
    return path


def embedded_data(path: pathlib.Path) -> Any:
    """The source data a figure written by :func:`write_figure` carries (None: none)."""
    from PIL import Image

    with Image.open(path) as img:
        text = getattr(img, 'text', {}).get(DATA_KEY)
    return None if text is None else json.loads(text)
