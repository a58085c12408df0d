"""What the test suite adds to pytest: the ``ros`` marker, set by what a module uses.

A test module that uses the graph helpers (``graph_tools``, ``by_wire_tools``) or rclpy
starts ROS 2 processes or joins a DDS domain: every test in it is marked ``ros``, so
``pytest -m "not ros"`` leaves the graph out without a list to keep up to date. ``slow`` is
set by hand on the tests it fits (pyproject.toml; doc/testing.md gives both definitions).
"""

from __future__ import annotations

import inspect
from types import ModuleType
from typing import Any

import pytest

ROS_ORIGINS = ('graph_tools', 'by_wire_tools', 'rclpy')
"""Top-level modules whose use makes a test module a ``ros`` one."""


def uses_ros(module: ModuleType) -> bool:
    """Whether ``module`` imported (from) one of :data:`ROS_ORIGINS`."""
    for value in vars(module).values():
        origin = value.__name__ if inspect.ismodule(value) else getattr(value, '__module__', None)
        if isinstance(origin, str) and origin.split('.')[0] in ROS_ORIGINS:
            return True
    return False


def pytest_collection_modifyitems(config: Any, items: list[pytest.Item]) -> None:
    verdict: dict[str, bool] = {}
    for item in items:
        module = getattr(item, 'module', None)
        if module is None:
            continue
        if module.__name__ not in verdict:
            verdict[module.__name__] = uses_ros(module)
        if verdict[module.__name__]:
            item.add_marker(pytest.mark.ros)
