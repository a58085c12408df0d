"""What the test suite adds to pytest: the ``ros`` marker, set by what a module uses, and a
report of the test modules that took longer than their budget.

A test module that uses the graph helpers (``graph_tools``, ``by_wire_tools``) or rclpy
starts ROS 2 processes or joins a DDS domain: every test in it is marked ``ros``, so
``pytest -m "not ros"`` leaves the graph out without a list to keep up to date; so is every
test that uses a shared graph run (:data:`ROS_FIXTURES`). ``slow`` is set by hand on the
tests it fits (pyproject.toml; doc/testing.md gives both definitions).

Graph runs that several modules read are session fixtures here (:func:`paper_run`), so the
graph starts once for all of them.

Each module's wall time and CPU time (the test process and every child process it waited
for: launchers, nodes, command-line tools) are summed over its tests, set-up and tear-down
included; at the end of a run the modules whose CPU time is over their budget in
doc/testing.md (the table between the ``budgets`` markers), and the modules without one, are
listed. CPU time, because wall time on a shared machine says more about the machine than
about the tests. A report, never a failure: timings are not pass/fail.
"""

from __future__ import annotations

import fcntl
import inspect
import json
import os
import pathlib
import re
import resource
import subprocess
from types import ModuleType
from typing import Any, NamedTuple

import pytest

ROS_ORIGINS = ('graph_tools', 'by_wire_tools', 'rclpy')
"""Top-level modules whose use makes a test module a ``ros`` one."""

ROS_FIXTURES = frozenset({'paper_run'})
"""Shared graph runs (below): a test that uses one is a ``ros`` test wherever it is."""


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
        if verdict[module.__name__] or ROS_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.ros)
    # The costliest modules first (their budgets, doc/testing.md), each module's tests in their
    # order: pytest-xdist's --dist loadscope hands out modules in this order, and the longest
    # first leaves no long module running alone at the end. Every worker sorts alike.
    try:
        cost = budgets(BUDGETS.read_text(encoding='utf-8'))
    except OSError:
        return
    items.sort(key=lambda item: -cost.get(item.nodeid.split('::')[0], 0.0))


# --- graph runs shared by several test modules ------------------------------------------------


class PaperRun(NamedTuple):
    """One recorded lockstep run of the paper graph and what it left behind."""

    root: pathlib.Path
    bag: pathlib.Path
    logs: pathlib.Path
    csv: pathlib.Path
    out: subprocess.CompletedProcess
    duration_s: float

    @property
    def ticks(self) -> int:
        return round(self.duration_s / 1e-3)


@pytest.fixture(scope='session')
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> PaperRun:
    """``tractor-hosm launch --duration 2 --record --log-dir --csv``: the paper graph (HOSM,
    1 kHz lockstep, perturbed plant) for 2 s, the driver's double step starting at 1 s. Read,
    never changed, by the bag, graph and console tests (copy what a test alters); started once
    per session on its own DDS domain, checked to leave no process behind. Under pytest-xdist
    the first worker that needs it runs it and the others read the same run."""
    from graph_tools import assert_no_orphans, graph_env, launch

    shared = os.environ.get('PYTEST_XDIST_WORKER') is not None
    root = (
        tmp_path_factory.getbasetemp().parent / 'paper_run'
        if shared
        else tmp_path_factory.mktemp('paper_run')
    )
    root.mkdir(exist_ok=True)
    bag, logs, csv, duration_s = root / 'bag', root / 'logs', root / 'run.csv', 2.0
    done = root / 'launch.json'
    with (root / 'lock').open('w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the other workers wait here for the first
        if not done.exists():
            env = graph_env()
            out = launch(
                '--duration',
                f'{duration_s:g}',
                '--record',
                str(bag),
                '--log-dir',
                str(logs),
                '--csv',
                str(csv),
                env=env,
            )
            assert_no_orphans(env)
            done.write_text(json.dumps([out.args, out.returncode, out.stdout, out.stderr]))
    out = subprocess.CompletedProcess(*json.loads(done.read_text()))
    assert out.returncode == 0, out.stdout + out.stderr
    return PaperRun(root, bag, logs, csv, out, duration_s)


BUDGETS = pathlib.Path(__file__).resolve().parents[1] / 'doc' / 'testing.md'
"""The page whose table between ``<!-- budgets:begin -->`` and ``<!-- budgets:end -->`` gives
each test module its budget: ``| `test/test_bag.py` | 60 | ... |``, CPU seconds."""


def budgets(text: str) -> dict[str, float]:
    """``{module path: budget in CPU seconds}`` from the budget table of ``text``."""
    m = re.search(r'<!-- budgets:begin -->(.*?)<!-- budgets:end -->', text, re.S)
    out: dict[str, float] = {}
    for line in m.group(1).splitlines() if m else ():
        cells = [c.strip().strip('`') for c in line.strip().strip('|').split('|')]
        if len(cells) >= 2 and cells[0].startswith('test/'):
            out[cells[0]] = float(cells[1])
    return out


def cpu_s() -> float:
    """CPU seconds of this process and of every child process it has waited for."""
    own, children = (
        resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    )
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


_SPENT: dict[str, list[float]] = {}
"""``{module path: [wall s, CPU s]}`` of this run."""

_CPU_MARK = pytest.StashKey[float]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    item.stash[_CPU_MARK] = cpu_s()
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: Any) -> Any:
    report = (yield).get_result()
    now = cpu_s()
    # CPU seconds of this phase travel with its report (to the controller under xdist)
    report.user_properties = [
        *report.user_properties,
        ('cpu_s', now - item.stash.get(_CPU_MARK, now)),
    ]
    item.stash[_CPU_MARK] = now


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    spent = _SPENT.setdefault(report.nodeid.split('::')[0], [0.0, 0.0])
    spent[0] += report.duration
    spent[1] += dict(report.user_properties).get('cpu_s', 0.0)


def over_budget(
    spent: dict[str, list[float]], budget: dict[str, float]
) -> list[tuple[str, float, float, float | None]]:
    """``(module, wall s, CPU s, budget s or None)`` of every module whose CPU time is over
    its budget or that has none, the most CPU first."""
    rows = [
        (m, w, c, budget.get(m)) for m, (w, c) in spent.items() if m not in budget or c > budget[m]
    ]
    return sorted(rows, key=lambda r: -r[2])


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not _SPENT:
        return
    try:
        budget = budgets(BUDGETS.read_text(encoding='utf-8'))
    except OSError:
        return
    rows = over_budget(_SPENT, budget)
    if not rows:
        return
    load = os.getloadavg()[0]
    tr = terminalreporter
    tr.section('test modules over their CPU budget (doc/testing.md; a report, not a failure)')
    tr.write_line(
        f'load average {load:.1f} on {os.cpu_count()} cores; CPU s of the test '
        'process and its children'
    )
    width = max(len(r[0]) for r in rows)
    for module, wall, cpu, limit in rows:
        tr.write_line(
            f'  {module:{width}}  {cpu:7.1f} s CPU ({wall:6.1f} s wall), budget '
            + (f'{limit:g} s' if limit is not None else 'none: add it')
        )
