"""ruff, configured in pyproject.toml, is clean on the tree and catches what it is set to catch
(the lint step of ``make test`` runs the same checks)."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RUFF = pathlib.Path(sys.executable).parent / 'ruff'

pytestmark = pytest.mark.skipif(not RUFF.exists(), reason='ruff is not installed')


def ruff(*args: str, cwd: pathlib.Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(RUFF), *args], cwd=cwd, capture_output=True, text=True, timeout=120)


def test_tree_is_clean() -> None:
    for args in (('check', '.'), ('format', '--check', '.')):
        out = ruff(*args)
        assert out.returncode == 0, out.stdout + out.stderr


def test_the_configuration_catches_unused_and_misordered_imports(tmp_path) -> None:
    bad = tmp_path / 'bad.py'
    bad.write_text('import sys\nimport os\n\nprint(os.sep)\n')
    out = ruff(
        'check', '--config', str(ROOT / 'pyproject.toml'), '--no-cache', str(bad), cwd=tmp_path
    )
    assert out.returncode == 1
    assert 'F401' in out.stdout and 'I001' in out.stdout, out.stdout


def test_the_format_check_refuses_double_quotes(tmp_path) -> None:
    bad = tmp_path / 'quotes.py'
    bad.write_text('NAME = "tractor"\n')
    out = ruff(
        'format',
        '--check',
        '--config',
        str(ROOT / 'pyproject.toml'),
        '--no-cache',
        str(bad),
        cwd=tmp_path,
    )
    assert out.returncode == 1, out.stdout + out.stderr
