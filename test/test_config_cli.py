"""tractor-hosm config: check a parameter file in one line, write the generated schema and
tables."""

from __future__ import annotations

import json
import pathlib

from tractor_hosm_ros.cli.main import main
from tractor_hosm_ros.core.param_docs import (
    GENERATED_END,
    GENERATED_START,
    config_schema,
    parameter_tables,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_check_accepts_the_shipped_file(capsys) -> None:
    assert main(['config', 'check', '--scenario', 'transport_40kmh']) == 0
    out = capsys.readouterr().out
    assert out.startswith('double_step.yaml with scenario transport_40kmh: valid (')


def test_check_names_file_parameter_value_and_range(tmp_path, capsys) -> None:
    text = (ROOT / 'config' / 'double_step.yaml').read_text(encoding='utf-8')
    bad = tmp_path / 'mine.yaml'
    bad.write_text(text.replace('k_p_y: 10.0', 'k_p_y: -3.0', 1), encoding='utf-8')
    assert 'k_p_y: -3.0' in bad.read_text(encoding='utf-8')
    assert main(['config', 'check', '--config', str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f'error: {bad}: controller.k_p_y = -3.0 is outside the allowed range (0, inf] 1/s'
    )


def test_schema_and_doc_write_what_the_records_generate(tmp_path, capsys) -> None:
    assert main(['config', 'schema']) == 0
    assert json.loads(capsys.readouterr().out) == config_schema()
    page = tmp_path / 'page.md'
    page.write_text(f'# title\n\n{GENERATED_START}\nold\n{GENERATED_END}\n\nafter\n')
    assert main(['config', 'doc', '--out', str(page)]) == 0
    assert page.read_text() == f'# title\n\n{parameter_tables()}\nafter\n'
    (tmp_path / 'plain.md').write_text('no markers\n')
    assert main(['config', 'doc', '--out', str(tmp_path / 'plain.md')]) == 2
    assert 'markers of the generated tables are missing' in capsys.readouterr().err
