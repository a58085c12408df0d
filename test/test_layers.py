"""The folder tree is the architecture: imports only point down, never in a circle.

Layers, bottom to top (``doc/architecture.md``)::

    core        ROS-free: physics, estimator, control, safety, parameters, topics and rows
    bag, ros    bag files (no rclpy) | ROS adapters: QoS, conversions, parameters, node base
    analysis, nodes     run analysis and figures (no rclpy) | one module per node
    launcher    starting, watching and stopping the graph
    cli         the tractor-hosm commands

A module may import its own package and the packages of lower layers only. The rules are
checked on the import statements of every module (at any nesting depth: a lazy import inside a
function is an import too), and each rule is shown to fail on a planted violation first.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / 'tractor_hosm_ros'
PACKAGE = 'tractor_hosm_ros'

LAYER = {'core': 0, 'bag': 1, 'ros': 1, 'analysis': 2, 'nodes': 2, 'launcher': 3, 'cli': 4}
ROS_FREE = ('core', 'bag', 'analysis', 'cli')
ROS_PACKAGES = frozenset(
    {
        'rclpy',
        'std_msgs',
        'geometry_msgs',
        'nav_msgs',
        'rosgraph_msgs',
        'diagnostic_msgs',
        'builtin_interfaces',
        'rcl_interfaces',
        'std_srvs',
        'sensor_msgs',
    }
)


def _module_name(path: pathlib.Path, root: pathlib.Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _imports(
    tree: ast.AST, module: str, is_package: bool
) -> list[tuple[str, tuple[str, ...], int]]:
    """``(imported module, names taken from it, line)`` of every import in ``tree``."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, (), node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split('.') if is_package else module.split('.')[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ''
            out.append((target, tuple(a.name for a in node.names), node.lineno))
    return out


def scan(root: pathlib.Path) -> dict[str, list[tuple[str, tuple[str, ...], int]]]:
    """Every module of the package under ``root`` with its imports."""
    mods = {}
    for path in sorted(root.rglob('*.py')):
        name = _module_name(path, root)
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        mods[name] = _imports(tree, name, path.name == '__init__.py')
    return mods


def _package_of(module: str) -> str | None:
    parts = module.split('.')
    return parts[1] if len(parts) > 1 and parts[0] == PACKAGE else None


def violations(mods: dict[str, list[tuple[str, tuple[str, ...], int]]]) -> list[str]:
    """Every broken rule, as one readable line each."""
    found = []
    modules = set(mods)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, imports in mods.items():
        here = _package_of(mod)
        if here is not None and here not in LAYER:
            found.append(f'{mod}: module outside the layers {sorted(LAYER)}')
            continue
        for target, names, line in imports:
            top = target.split('.')[0]
            if here in ROS_FREE and top in ROS_PACKAGES:
                found.append(f'{mod}:{line}: the {here} layer imports {target} (ROS)')
            if here == 'core' and top not in (PACKAGE,) and top in {'rosbags', 'mcap'}:
                found.append(f'{mod}:{line}: core imports {target}')
            if top != PACKAGE:
                continue
            there = _package_of(target)
            if there is None:  # the package itself
                continue
            if there not in LAYER:
                found.append(f'{mod}:{line}: imports {target}, outside the layers')
                continue
            if there == 'cli' and here != 'cli':
                found.append(f'{mod}:{line}: imports the CLI layer ({target})')
            elif there != here and LAYER[there] >= LAYER[here]:
                found.append(
                    f'{mod}:{line}: {here} (layer {LAYER[here]}) imports {target} '
                    f'({there}, layer {LAYER[there]}): not a lower layer'
                )
            for n in names:
                if n.startswith('_') and not n.startswith('__'):
                    found.append(f'{mod}:{line}: imports the private name {n} from {target}')
            # The module imported: the target itself, or a submodule named in the import.
            hits = {target} | {f'{target}.{n}' for n in names}
            graph[mod] |= {h for h in hits if h in modules and h != mod}
    found += [f'import cycle: {" -> ".join(c)}' for c in _cycles(graph)]
    return found


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_package_has_the_layers():
    packages = {p.name for p in ROOT.iterdir() if (p / '__init__.py').exists()}
    assert packages == set(LAYER)
    stray = [p.name for p in ROOT.glob('*.py') if p.name != '__init__.py']
    assert not stray, f'modules outside the layers: {stray}'


def test_imports_only_point_down():
    assert violations(scan(ROOT)) == []


def _plant(tmp_path: pathlib.Path, files: dict[str, str]) -> pathlib.Path:
    root = tmp_path / PACKAGE
    for rel, text in {
        '__init__.py': '',
        **{f'{p}/__init__.py': '' for p in LAYER},
        **files,
    }.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.mark.parametrize(
    'files, expected',
    [
        (
            {'core/plant.py': 'from ..nodes import sim_node\n', 'nodes/sim_node.py': ''},
            'core (layer 0) imports tractor_hosm_ros.nodes (nodes, layer 2)',
        ),
        ({'core/plant.py': 'def f():\n    import rclpy\n'}, 'imports rclpy (ROS)'),
        (
            {'analysis/figures.py': 'from geometry_msgs.msg import Twist\n'},
            'the analysis layer imports geometry_msgs.msg',
        ),
        (
            {'launcher/launch.py': 'from ..cli import args\n', 'cli/args.py': ''},
            'imports the CLI layer',
        ),
        (
            {'nodes/a.py': 'from ..analysis import figures\n', 'analysis/figures.py': ''},
            'nodes (layer 2) imports tractor_hosm_ros.analysis (analysis, layer 2)',
        ),
        (
            {'core/a.py': 'from .b import _helper\n', 'core/b.py': 'def _helper(): pass\n'},
            'private name _helper',
        ),
        (
            {'core/a.py': 'from . import b\n', 'core/b.py': 'def f():\n    from . import a\n'},
            'import cycle: tractor_hosm_ros.core.a -> tractor_hosm_ros.core.b',
        ),
        (
            {'extra/tools.py': 'import os\n', 'extra/__init__.py': ''},
            'tractor_hosm_ros.extra.tools: module outside the layers',
        ),
    ],
)
def test_the_rules_catch_a_planted_violation(tmp_path, files, expected):
    root = _plant(tmp_path, files)
    found = violations(scan(root))
    assert any(expected in v for v in found), found


def test_a_clean_tree_has_no_violation(tmp_path):
    root = _plant(
        tmp_path,
        {
            'core/a.py': 'import math\nfrom . import b\n',
            'core/b.py': '',
            'nodes/n.py': 'import rclpy\nfrom ..core import a\n',
            'cli/main.py': 'from ..launcher import launch\n',
            'launcher/launch.py': 'from ..nodes import n\n',
        },
    )
    assert violations(scan(root)) == []
