"""The numerical core imports no ROS client library and no message packages (STYLE.md)."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

CORE_DIR = pathlib.Path(__file__).resolve().parents[2] / 'tractor_hosm_ros' / 'core'
FORBIDDEN = frozenset(
    {
        'rclpy',
        'std_msgs',
        'geometry_msgs',
        'nav_msgs',
        'rosgraph_msgs',
        'diagnostic_msgs',
        'builtin_interfaces',
        'rosbags',
        'mcap',
        'sensor_msgs',
        'rcl_interfaces',
        'rosbag2_py',
        'launch',
        'launch_ros',
    }
)


def _core_files() -> list[pathlib.Path]:
    return sorted(CORE_DIR.rglob('*.py'))


def _core_modules() -> list[str]:
    names = []
    for path in _core_files():
        rel = path.relative_to(CORE_DIR.parent.parent).with_suffix('')
        parts = list(rel.parts)
        if parts[-1] == '__init__':
            parts.pop()
        names.append('.'.join(parts))
    return names


def _imported_top_levels(tree: ast.AST) -> set[str]:
    """Top-level package names of every absolute import in ``tree`` (any nesting depth)."""
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split('.')[0])
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (isinstance(node.func, ast.Name) and node.func.id == '__import__')
                or (isinstance(node.func, ast.Attribute) and node.func.attr == 'import_module')
            )
        ):
            found.add(node.args[0].value.split('.')[0])
    return found


def test_core_has_the_expected_modules() -> None:
    # Guards against scanning an empty or wrong directory.
    modules = set(_core_modules())
    for name in (
        'tires',
        'params',
        'plant',
        'reference',
        'maneuvers',
        'estimator',
        'control',
        'tick',
        'simulate',
        'errors',
        'safety',
    ):
        assert f'tractor_hosm_ros.core.{name}' in modules


def test_scanner_detects_forbidden_imports() -> None:
    # The checker itself must be able to fail.
    src = (
        'import os\nimport rclpy.node\nfrom std_msgs.msg import Header\n'
        'def f():\n    from geometry_msgs import msg\n'
        '    importlib.import_module("mcap.reader")\n    __import__("rosbags")\n'
        'from . import tires\n'
    )
    assert _imported_top_levels(ast.parse(src)) & FORBIDDEN == {
        'rclpy',
        'std_msgs',
        'geometry_msgs',
        'mcap',
        'rosbags',
    }


def test_no_forbidden_import_in_core_sources() -> None:
    offenders = {}
    for path in _core_files():
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        bad = _imported_top_levels(tree) & FORBIDDEN
        if bad:
            offenders[str(path.relative_to(CORE_DIR))] = sorted(bad)
    assert not offenders, f'core modules import ROS packages: {offenders}'


def _import_check(extra: str = '') -> subprocess.CompletedProcess[str]:
    """Import every core module in a fresh interpreter, then look at ``sys.modules``."""
    code = (
        'import sys\n'
        + ''.join(f'import {m}\n' for m in _core_modules())
        + extra
        + f'bad = sorted(m for m in sys.modules if m.split(".")[0] in {sorted(FORBIDDEN)!r})\n'
        + 'assert not bad, bad\n'
        + "assert 'rclpy' not in sys.modules\n"
        + 'print("ok")\n'
    )
    return subprocess.run(
        [sys.executable, '-c', code],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=str(CORE_DIR.parent.parent),
    )


def test_importing_the_whole_core_loads_no_ros_package() -> None:
    proc = _import_check()
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'ok'


def test_import_check_detects_a_ros_import() -> None:
    # The same check with a message package pulled in must fail (a stand-in module is used
    # where the real one is not installed).
    extra = (
        'import types\n'
        'try:\n    import std_msgs.msg\nexcept ImportError:\n'
        '    sys.modules["std_msgs"] = types.ModuleType("std_msgs")\n'
    )
    proc = _import_check(extra)
    assert proc.returncode != 0
    assert 'std_msgs' in proc.stderr
