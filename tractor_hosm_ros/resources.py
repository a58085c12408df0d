"""Where the package's shipped files are: source checkout, pip prefix or ROS install space."""

from __future__ import annotations

import os
import pathlib
import sys

PACKAGE = 'tractor_hosm_ros'
DEFAULT_CONFIG = 'double_step.yaml'


def config_dirs() -> list[pathlib.Path]:
    """Candidate ``config`` directories, most specific first."""
    dirs = [pathlib.Path(__file__).resolve().parent.parent / 'config']  # source checkout
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(pathlib.Path(prefix) / 'share' / PACKAGE / 'config')
    dirs.append(pathlib.Path(sys.prefix) / 'share' / PACKAGE / 'config')
    return dirs


def config_path(name: str = DEFAULT_CONFIG) -> pathlib.Path:
    """Path of shipped config file ``name``; a path that exists is returned unchanged."""
    given = pathlib.Path(name)
    if given.exists():
        return given
    for d in config_dirs():
        if (d / name).exists():
            return d / name
    return given  # the loader then reports the missing file by name
