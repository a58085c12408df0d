"""The figures of doc/ come from the code: regenerated, each carries the data it was drawn
from, that data is what the code has now, and the committed figures carry the same.

Pixels are never compared (fonts and matplotlib versions differ); the embedded source data is.
"""

from __future__ import annotations

import pathlib
import re

import pytest

pytest.importorskip('matplotlib')

from tractor_hosm_ros.cli import doc_figures  # noqa: E402
from tractor_hosm_ros.cli.main import main  # noqa: E402
from tractor_hosm_ros.core import safety  # noqa: E402
from tractor_hosm_ros.core.params import with_overrides  # noqa: E402
from tractor_hosm_ros.nodes.registry import GRAPH_NODES, NODES  # noqa: E402

DOC = pathlib.Path(__file__).resolve().parents[1] / 'doc'


@pytest.fixture(scope='module')
def drawn(tmp_path_factory):
    out = tmp_path_factory.mktemp('figures')
    assert main(['doc-figures', '--out', str(out)]) == 0
    return out


def test_every_figure_is_written_with_the_data_it_was_drawn_from(drawn):
    for name in doc_figures.FIGURES:
        data = doc_figures.embedded_data(drawn / f'{name}.png')
        assert data == doc_figures.canonical(doc_figures.FIGURE_DATA[name]()), name


def test_the_committed_figures_show_the_current_code():
    """Fails when the code changed and doc/ was not redrawn:
    ``tractor-hosm doc-figures --out doc``."""
    for name in doc_figures.FIGURES:
        data = doc_figures.embedded_data(DOC / f'{name}.png')
        assert data == doc_figures.canonical(doc_figures.FIGURE_DATA[name]()), (
            f'doc/{name}.png is out of date: run tractor-hosm doc-figures --out doc'
        )


def test_the_graph_figure_holds_every_node_and_topic_of_the_registry(drawn):
    data = doc_figures.embedded_data(drawn / 'graph.png')
    assert data['nodes'] == list(GRAPH_NODES)
    published = {(e['from'], e['topic']) for e in data['edges']}
    assert published == {(n, t) for n in GRAPH_NODES for t in NODES[n].publishes}
    for e in data['edges']:
        assert e['to'] == [n for n in GRAPH_NODES if e['topic'] in NODES[n].subscribes]
    # every topic a graph node reads has a publisher in the graph
    read = {t for n in GRAPH_NODES for t in NODES[n].subscribes}
    assert read <= {t for _, t in published}, read - {t for _, t in published}


def test_the_gate_figure_is_the_transition_table(drawn):
    data = doc_figures.embedded_data(drawn / 'gate.png')
    assert data['states'] == [s.value for s in safety.GateState]
    rows = [[r[0].value, r[1], r[2].value] for r in doc_figures.gate_transitions()]
    assert data['transitions'] == rows
    assert rows == [[r.state.value, r.condition, r.next_state.value] for r in safety.TRANSITIONS]
    # every state has a row for every condition: the machine is complete
    conditions = {r[1] for r in rows}
    for state in safety.GateState:
        assert {r[1] for r in rows if r[0] == state.value} == conditions, state


def test_the_tick_figure_is_the_order_closed_loop_calls_its_stages():
    """The recorded calls of one tick follow the stage order of core/tick.py's docstring:
    driver, sensors (of the plant's true channels), reference, estimator (or observer),
    controller, then the plant's actuators and its step."""
    cfg = doc_figures.paper_config()
    order = [
        r'driver\..*',
        r'sensors\..*',
        r'reference\..*',
        r'(estimator|observer)\.update',
        r'controller\..*',
    ]
    for mode in ('hosm', 'predictive', 'pi'):
        calls = doc_figures.tick_calls(with_overrides(cfg, {'controller.mode': mode}))
        stages = [c['stage'] for c in calls]
        names = [f'{c["stage"]}.{c["method"]}' for c in calls]
        assert all(c['node'] in GRAPH_NODES for c in calls), calls
        firsts = [
            next(i for i, s in enumerate(names) if re.fullmatch(p, s))
            for p in order
            if any(re.fullmatch(p, s) for s in names)
        ]
        assert firsts == sorted(firsts), (mode, names)
        methods = [(c['stage'], c['method']) for c in calls]
        assert stages[0] == 'driver' and methods[-1] == ('plant', 'advance')
        assert methods.index(('plant', 'actuate')) > methods.index(('controller', 'compute'))
        assert ('observer' in stages) == (mode == 'predictive')
        assert (['estimator', 'update'] in [[c['stage'], c['method']] for c in calls]) == (
            mode == 'hosm'
        )


def test_the_geometry_figure_uses_the_configured_lengths(drawn):
    data = doc_figures.embedded_data(drawn / 'geometry.png')
    v = doc_figures.paper_config().vehicle
    p = data['points_m']
    assert p['cg'] == [0.0, 0.0]
    assert p['front_axle'] == [v.l_f_t_m, 0.0] and p['rear_axle'] == [-v.l_r_t_m, 0.0]
    assert p['hitch'] == [-v.l_p_m, 0.0]
    # θ > 0 (a left turn): the implement trails to the left of the tractor's axis (y > 0)
    assert data['theta_rad'] > 0 and p['implement_axle'][1] > 0
    length = (
        (p['implement_axle'][0] - p['hitch'][0]) ** 2
        + (p['implement_axle'][1] - p['hitch'][1]) ** 2
    ) ** 0.5
    assert length == pytest.approx(v.l_f_i_m + v.l_r_i_m, rel=1e-12)


def test_doc_pages_show_the_figures():
    pages = {p.name: p.read_text(encoding='utf-8') for p in DOC.glob('*.md')}
    shown = {m for text in pages.values() for m in re.findall(r'!\[[^\]]*\]\(([^)]+)\)', text)}
    for name in (*doc_figures.FIGURES, 'study'):
        assert f'{name}.png' in shown, f'doc/{name}.png is shown on no doc page'
    assert '](study.png)' in pages['study.md']


def test_an_unwritable_folder_is_one_line(tmp_path, capsys):
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert main(['doc-figures', '--out', str(blocker / 'sub'), '--only', 'gate']) == 2
    err = capsys.readouterr().err
    assert err.startswith('error: cannot write') and 'Traceback' not in err
