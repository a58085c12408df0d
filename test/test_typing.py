"""mypy is clean on the whole package with the configuration of pyproject.toml (strict on the
ROS-free core, every body checked elsewhere)."""

from __future__ import annotations

import pathlib

import pytest

mypy_api = pytest.importorskip('mypy.api')

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'pyproject.toml'


def run_mypy(*args: str) -> tuple[str, int]:
    """mypy with the package's configuration, from the repository root (its cache there)."""
    import os

    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        out, err, status = mypy_api.run(['--config-file', str(CONFIG), *args])
    finally:
        os.chdir(cwd)
    return out + err, status


def test_package_is_clean_under_mypy() -> None:
    out, status = run_mypy()  # the files of the configuration: tractor_hosm_ros
    assert status == 0, out
    assert 'Success: no issues found' in out and 'source files' in out, out


def test_the_configuration_catches_a_type_error(tmp_path) -> None:
    """The same configuration on a function with a wrong return type and an unannotated
    one (strict): both reported, status 1."""
    bad = tmp_path / 'bad.py'
    bad.write_text(
        'def half(x: float) -> int:\n    return x / 2\n\n\ndef untyped(x):\n    return x\n'
    )
    out, status = run_mypy(str(bad))
    assert status == 1, out
    assert 'bad.py:2: error: Incompatible return value type' in out, out
    assert 'bad.py:5: error: Function is missing a type annotation' in out, out
