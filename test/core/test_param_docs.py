"""The schemas in config/ and the tables of doc/parameters.md are what the records generate,
and the schemas accept every shipped parameter and scenario file and refuse what the loaders
refuse."""

from __future__ import annotations

import copy
import pathlib

import jsonschema
import pytest

from tractor_hosm_ros.core.param_docs import (
    DOC_FILE,
    SCENARIO_SCHEMA_FILE,
    SCHEMA_FILE,
    config_schema,
    parameter_tables,
    scenario_schema,
    schema_text,
    with_tables,
)
from tractor_hosm_ros.core.params import load_yaml, parameter_specs
from tractor_hosm_ros.core.scenarios import KEYS

ROOT = pathlib.Path(__file__).resolve().parents[2]
PARAMETER_FILES = sorted((ROOT / 'config').glob('*.yaml'))
SCENARIO_FILES = sorted((ROOT / 'config' / 'scenarios').glob('*.yaml'))


@pytest.mark.parametrize(
    'path, scenario, flag', [(SCHEMA_FILE, False, ''), (SCENARIO_SCHEMA_FILE, True, ' --scenario')]
)
def test_shipped_schemas_are_generated_from_the_records(
    path: str, scenario: bool, flag: str
) -> None:
    shipped = (ROOT / path).read_text(encoding='utf-8')
    assert shipped == schema_text(scenario), (
        f'{path} differs from the records: run tractor-hosm config schema{flag} --out {path}'
    )


@pytest.mark.parametrize('path', SCENARIO_FILES, ids=lambda p: p.name)
def test_shipped_scenarios_name_and_satisfy_their_schema(path: pathlib.Path) -> None:
    text = path.read_text(encoding='utf-8')
    assert text.splitlines()[0] == '# yaml-language-server: $schema=../scenario.schema.json'
    jsonschema.validate(load_yaml(text), scenario_schema())


def test_scenario_schema_knows_what_the_loader_knows() -> None:
    schema = scenario_schema()
    assert set(schema['properties']) == set(KEYS)
    good = {
        'sensors': 'rtk_ins',
        'parameters': {'terrain.slope_deg': 5.0, 'scenario': {'v_x_kmh': 20.0}},
    }
    jsonschema.validate(good, schema)
    for bad in (
        {'sensor': 'rtk_ins'},
        {'sensors': 'rtk'},
        {'parameters': {'terrain.slope_deg': 45.0}},
        {'parameters': {'terrain.slope_dg': 5.0}},
        {'parameters': {'scenario': {'v_x_kmh': 0.0}}},
    ):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)


def test_doc_tables_are_generated_from_the_records() -> None:
    page = (ROOT / DOC_FILE).read_text(encoding='utf-8')
    assert with_tables(page) == page, (
        f'{DOC_FILE} differs from the records: run tractor-hosm config doc --out {DOC_FILE}'
    )
    for name, _, _ in parameter_specs():
        assert f'| `{name}` |' in page


def test_drift_is_detected() -> None:
    page = (ROOT / DOC_FILE).read_text(encoding='utf-8')
    edited = page.replace('| `vehicle.m_t_kg` | 8639.7 |', '| `vehicle.m_t_kg` | 8000.0 |')
    assert edited != page and with_tables(edited) != edited
    with pytest.raises(ValueError, match='markers'):
        with_tables('no generated part here')


@pytest.mark.parametrize('path', PARAMETER_FILES, ids=lambda p: p.name)
def test_shipped_files_name_and_satisfy_the_schema(path: pathlib.Path) -> None:
    text = path.read_text(encoding='utf-8')
    assert text.splitlines()[0] == '# yaml-language-server: $schema=schema.json'
    jsonschema.validate(load_yaml(text), config_schema())


@pytest.mark.parametrize(
    'name, value',
    [
        ('controller.k_p_y', -1.0),  # below an open lower bound
        ('controller.mode', 'pid'),  # not a choice
        ('controller.k_p_yy', 1.0),  # unknown name
        ('sensors.seed', 1.5),  # not an integer
        ('vehicle.front_tire.c', 2.5),  # above the upper bound, nested record
        ('scenario.name', 3),  # not a string
    ],
)
def test_schema_refuses_what_the_loader_refuses(name: str, value: object) -> None:
    doc = load_yaml((ROOT / 'config' / 'double_step.yaml').read_text(encoding='utf-8'))
    bad = copy.deepcopy(doc)
    node = bad['/**']['ros__parameters']
    *parents, leaf = name.split('.')
    for key in parents:
        node = node.setdefault(key, {})
    node[leaf] = value
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, config_schema())


def test_schema_leaf_carries_range_default_and_unit() -> None:
    props = config_schema()['properties']['/**']['properties']['ros__parameters']['properties']
    rear_c = props['vehicle']['properties']['rear_tire']['properties']['c']
    assert rear_c['default'] == 1.5  # the rear tire's default, not TireParams's
    assert rear_c['exclusiveMinimum'] == 1.0 and rear_c['maximum'] == 1.999
    k_p_y = props['controller']['properties']['k_p_y']
    assert '[1/s]' in k_p_y['description'] and k_p_y['exclusiveMinimum'] == 0.0


def test_tables_list_each_parameter_once() -> None:
    tables = parameter_tables()
    for name, _, _ in parameter_specs():
        assert tables.count(f'| `{name}` |') == 1
