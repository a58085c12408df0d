"""The per-module CPU budgets of doc/testing.md and the report test/conftest.py prints."""

from __future__ import annotations

import pathlib

from conftest import BUDGETS, budgets, over_budget

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_budget_table_is_read_from_between_its_markers():
    text = (
        '| `test/outside.py` | 1 |\n<!-- budgets:begin -->\n| module | CPU s |\n|---|---|\n'
        '| `test/test_a.py` | 60 | 41.2 |\n| `test/core/test_b.py` | 2.5 | 1 |\n'
        '<!-- budgets:end -->\n| `test/after.py` | 3 |\n'
    )
    assert budgets(text) == {'test/test_a.py': 60.0, 'test/core/test_b.py': 2.5}
    assert budgets('no table here') == {}


def test_every_budgeted_module_exists_and_the_table_is_not_empty():
    table = budgets(BUDGETS.read_text(encoding='utf-8'))
    assert len(table) > 20
    assert [m for m in table if not (ROOT / m).is_file()] == []


def test_the_report_lists_modules_over_budget_or_without_one_most_cpu_first():
    spent = {
        'test/a.py': [100.0, 10.0],
        'test/b.py': [5.0, 30.0],
        'test/c.py': [1.0, 2.0],
        'test/new.py': [1.0, 1.0],
    }
    limits = {'test/a.py': 20.0, 'test/b.py': 20.0, 'test/c.py': 20.0}
    # a.py took long on the wall but within its CPU budget: not listed
    assert over_budget(spent, limits) == [
        ('test/b.py', 5.0, 30.0, 20.0),
        ('test/new.py', 1.0, 1.0, None),
    ]
