"""The suite's own rules: a hung test fails with a traceback, the ``ros`` marker reaches every
test that starts ROS 2 processes, and the markers are declared."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys
import tomllib
import types

import pytest
from conftest import ROS_ORIGINS, uses_ros

ROOT = pathlib.Path(__file__).resolve().parents[1]
TESTS = ROOT / 'test'


def pytest_ini() -> dict[str, object]:
    with open(ROOT / 'pyproject.toml', 'rb') as f:
        return tomllib.load(f)['tool']['pytest']['ini_options']


def test_timeout_and_markers_are_configured() -> None:
    ini = pytest_ini()
    assert float(ini['timeout']) > 0 and ini['timeout_method'] == 'signal'
    assert float(ini['faulthandler_timeout']) > float(ini['timeout'])
    assert '--strict-markers' in str(ini['addopts'])
    declared = {str(line).split(':')[0].strip() for line in ini['markers']}
    assert declared == {'ros', 'slow', 'cluster'}


def test_a_hung_test_fails_with_a_traceback_and_the_run_goes_on(tmp_path) -> None:
    """The package's pytest configuration (timeout shortened to 2 s) on a test that never
    returns: it fails with a traceback ending at the line where it hung, the next test runs."""
    (tmp_path / 'test_hang.py').write_text(
        'import threading\n\n\n'
        'def test_hangs():\n'
        '    threading.Event().wait()  # never set\n\n\n'
        'def test_after():\n'
        '    assert True\n'
    )
    out = subprocess.run(
        [
            sys.executable,
            '-m',
            'pytest',
            '-c',
            str(ROOT / 'pyproject.toml'),
            '--rootdir',
            str(tmp_path),
            '-p',
            'no:cacheprovider',
            '-o',
            'timeout=2',
            str(tmp_path / 'test_hang.py'),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert 'Failed: Timeout' in text and '>2.0s' in text, text
    assert '    threading.Event().wait()  # never set' in text, text  # the hung line
    assert 'test_hang.py:5: ' in text, text
    assert '1 failed, 1 passed' in text, text


def module_level_origins(tree: ast.Module) -> tuple[set[str], set[str]]:
    """Top-level module names of :data:`ROS_ORIGINS` imported at module level and inside
    functions or classes of ``tree``."""
    top, nested = set(), set()
    marked = {id(n) for f in ast.walk(tree) if _marked_ros(f) for n in ast.walk(f)}
    for node in ast.walk(tree):
        if id(node) in marked:
            continue  # inside a test marked ``ros`` by hand: the marker is already there
        names = []
        if isinstance(node, ast.Import):
            names = [a.name.split('.')[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module.split('.')[0]]
        hits = {n for n in names if n in ROS_ORIGINS}
        if hits:
            (top if node in tree.body else nested).update(hits)
    return top, nested


def _marked_ros(node: ast.AST) -> bool:
    """Whether ``node`` is a function decorated ``@pytest.mark.ros``."""
    return isinstance(node, ast.FunctionDef) and any(
        ast.unparse(d) == 'pytest.mark.ros' for d in node.decorator_list
    )


def unmarked_ros_use(path: pathlib.Path) -> str | None:
    """Why ``path`` uses ROS where test/conftest.py would not see it, or None."""
    top, nested = module_level_origins(ast.parse(path.read_text(encoding='utf-8')))
    if nested and not top:
        return (
            f'{path.name} imports {", ".join(sorted(nested))} only inside a function: '
            'conftest cannot mark it ros (import it at module level)'
        )
    return None


def test_every_module_that_uses_ros_is_seen_by_the_marker_rule() -> None:
    modules = sorted(TESTS.rglob('test_*.py'))
    assert len(modules) > 20
    assert [why for p in modules if (why := unmarked_ros_use(p))] == []
    # the modules that start the graph are among those the rule marks
    uses = {p.name for p in modules if module_level_origins(ast.parse(p.read_text()))[0]}
    assert {'test_graph.py', 'test_bag.py', 'test_by_wire.py', 'test_executor.py'} <= uses


def test_the_marker_rule_and_its_check_catch_what_they_must(tmp_path) -> None:
    helper = types.ModuleType('graph_tools')
    exec('def graph_env():\n    return {}\n', helper.__dict__)
    ros_module = types.ModuleType('test_x')
    ros_module.graph_env = helper.graph_env  # type: ignore[attr-defined]
    plain = types.ModuleType('test_y')
    plain.np = pytest  # type: ignore[attr-defined]
    assert uses_ros(ros_module) and not uses_ros(plain)
    lazy = tmp_path / 'test_lazy.py'
    lazy.write_text('def test_x():\n    from graph_tools import graph_env\n    graph_env()\n')
    assert 'only inside a function' in unmarked_ros_use(lazy)
    eager = tmp_path / 'test_eager.py'
    eager.write_text('import rclpy\n\n\ndef test_x():\n    from graph_tools import graph_env\n')
    assert unmarked_ros_use(eager) is None
    by_hand = tmp_path / 'test_by_hand.py'
    by_hand.write_text(
        'import pytest\n\n\n@pytest.mark.ros\ndef test_x():\n'
        '    from graph_tools import graph_env\n'
    )
    assert unmarked_ros_use(by_hand) is None


def test_markers_select_the_subsets() -> None:
    """Through pytest itself: ``-m "not ros"`` leaves out a graph module, keeps the core."""
    files = [str(TESTS / 'test_executor.py'), str(TESTS / 'core' / 'test_tires.py')]
    out = subprocess.run(
        [
            sys.executable,
            '-m',
            'pytest',
            '--collect-only',
            '-q',
            '-p',
            'no:cacheprovider',
            '-m',
            'not ros',
            *files,
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    ids = [line for line in out.stdout.splitlines() if '::' in line]
    assert ids and all(line.startswith('test/core/test_tires.py') for line in ids), ids


@pytest.mark.ros
def test_a_domain_with_a_participant_of_any_process_is_not_chosen() -> None:
    """A participant whose environment the tests cannot read (another user's, another
    container's on the same network) still binds its domain's RTPS ports: graph_env skips
    that domain."""
    import os

    import graph_tools
    from graph_tools import wait_for

    taken = graph_tools._domains_bound() | graph_tools._domains_in_use()
    domain = next(  # one this worker could choose, so that only the port check skips it
        d
        for d in range(101, 0, -1)
        if str(d) not in taken and not graph_tools._other_workers_domain(d)
    )
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    code = (
        'import rclpy, sys\n'
        f'rclpy.init(domain_id={domain})\n'
        "node = rclpy.create_node('foreign')\n"
        'sys.stdin.read()\n'
    )
    proc = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, env=env)
    try:
        wait_for(lambda: str(domain) in graph_tools._domains_bound(), 60.0, 'its RTPS ports')
        graph_tools._DOMAIN[0] = domain - 1  # the next candidate is that domain
        assert graph_tools.graph_env()['ROS_DOMAIN_ID'] != str(domain)
    finally:
        proc.communicate(b'')
        proc.wait(timeout=30)
