"""The ROS 2 launch file against the node registry and the launcher, so they cannot drift.

``launch/tractor_hosm.launch.xml`` is read here without ROS: its arguments, ``$(var)``,
``$(find-pkg-share)`` and ``$(eval)`` substitutions and ``if``/``unless`` conditions are
evaluated by a small reader of the same XML frontend, for each mode, and the nodes it starts
(names, executables, parameter files, parameters, remappings) are compared with the registry
and with the commands :class:`~tractor_hosm_ros.launcher.launch.Launch` builds for the same
mode (without the launcher's own row logger, which ``ros2 launch`` does not have). Where
``launch_ros`` imports (a ROS 2 installation; it is not on PyPI) the file is also parsed by
the real frontend and run.
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from typing import Any

import pytest

from tractor_hosm_ros.core.resources import BY_WIRE_CONFIG, DEFAULT_CONFIG
from tractor_hosm_ros.core.topics import TRACTOR_ACCEL
from tractor_hosm_ros.launcher.launch import BY_WIRE_INPUTS, Launch, LaunchOptions
from tractor_hosm_ros.nodes.registry import BY_WIRE_NODES, GRAPH_NODES, NODES, PACKAGE

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAUNCH_FILE = ROOT / 'launch' / 'tractor_hosm.launch.xml'
SHARE = '/opt/share/' + PACKAGE  # what $(find-pkg-share) stands for here


def _substitute(text: str, args: dict[str, str]) -> str:
    """``$(var)``, ``$(find-pkg-share)`` and ``$(eval)`` of the launch frontend."""
    text = re.sub(r'\$\(var ([a-z_]+)\)', lambda m: args[m.group(1)], text)
    text = re.sub(r'\$\(find-pkg-share ([a-z_]+)\)', lambda m: f'/opt/share/{m.group(1)}', text)
    m = re.fullmatch(r'\$\(eval "(.*)"\)', text)
    return str(eval(m.group(1), {}, {})) if m else text  # the file's own, trusted text


def _true(value: str) -> bool:
    assert value.lower() in ('true', 'false', '1', '0'), value
    return value.lower() in ('true', '1')


def _enabled(el: ET.Element, args: dict[str, str]) -> bool:
    if 'if' in el.attrib and not _true(_substitute(el.attrib['if'], args)):
        return False
    return not ('unless' in el.attrib and _true(_substitute(el.attrib['unless'], args)))


def read_launch(overrides: dict[str, str] | None = None) -> dict[str, dict[str, Any]]:
    """The nodes the file starts with these argument values: name -> description."""
    root = ET.parse(LAUNCH_FILE).getroot()
    args = {a.attrib['name']: a.attrib.get('default', '') for a in root.iter('arg')}
    unknown = set(overrides or {}) - set(args)
    assert not unknown, f'no such launch argument: {unknown}'
    args = {k: _substitute(v, args) for k, v in args.items()}
    args.update(overrides or {})
    nodes: dict[str, dict[str, Any]] = {}

    def walk(el: ET.Element) -> None:
        for child in el:
            if not _enabled(child, args):
                continue
            if child.tag == 'group':
                walk(child)
            elif child.tag == 'node':
                params = {
                    p.attrib['name']: _substitute(p.attrib['value'], args)
                    for p in child.iter('param')
                    if 'name' in p.attrib
                }
                files = [
                    _substitute(p.attrib['from'], args)
                    for p in child.iter('param')
                    if 'from' in p.attrib
                ]
                remaps = {
                    r.attrib['from']: _substitute(r.attrib['to'], args) for r in child.iter('remap')
                }
                name = child.attrib['name']
                assert name not in nodes, f'{name} started twice'
                nodes[name] = {
                    'pkg': child.attrib['pkg'],
                    'exec': child.attrib['exec'],
                    'files': files,
                    'params': params,
                    'remaps': remaps,
                }

    walk(root)
    return nodes


def _normal(value: Any) -> str:
    """A parameter value as ROS reads it from YAML text (true/True, 1.0/1.00)."""
    text = str(value)
    if text.lower() in ('true', 'false'):
        return text.lower()
    try:
        return repr(float(text)) if '.' in text else str(int(text))
    except ValueError:
        return text


def launcher_nodes(opt: LaunchOptions) -> dict[str, dict[str, Any]]:
    """What ``tractor-hosm launch`` starts for ``opt``, in the same form."""
    launch = Launch(opt)
    module_to_node = {info.module: name for name, info in NODES.items()}
    out = {}
    if opt.foxglove:  # in the launcher's own process, with these options
        out['foxglove_node'] = {
            'exec': 'foxglove_node',
            'files': [],
            'remaps': {},
            'params': launch.foxglove_parameters(),
            'config': launch.opt.config,
        }
    for name, argv in launch.commands():
        module = argv[argv.index('-m') + 1]
        ros = argv[argv.index('--ros-args') + 1 :]
        files = [ros[i + 1] for i, a in enumerate(ros) if a == '--params-file']
        params = dict(ros[i + 1].split(':=', 1) for i, a in enumerate(ros) if a == '-p')
        remaps = dict(ros[i + 1].split(':=', 1) for i, a in enumerate(ros) if a == '-r')
        out[name] = {
            'exec': module_to_node[module],
            'files': files,
            'params': params,
            'remaps': remaps,
            'config': launch.opt.config,
        }
    return out


MODES = {
    'simulated': ({}, {}),
    'simulated, no estimator': ({'estimator': 'false'}, {'controller': 'pi'}),
    'simulated, foxglove': (
        {'foxglove': 'true', 'foxglove_port': '9001'},
        {'foxglove': True, 'foxglove_port': 9001},
    ),
    'by wire': ({'by_wire': 'true'}, {'by_wire': True}),
    'by wire, remapped, foxglove': (
        {
            'by_wire': 'true',
            'tractor_twist': '/bus/twist',
            'hitch_angle': '/bus/hitch',
            'foxglove': 'true',
            'foxglove_host': '0.0.0.0',
        },
        {
            'by_wire': True,
            'remap': ['tractor/twist:=/bus/twist', 'hitch_angle:=/bus/hitch'],
            'foxglove': True,
            'foxglove_host': '0.0.0.0',
        },
    ),
}


@pytest.mark.parametrize('mode', list(MODES))
def test_launch_file_starts_what_the_launcher_starts(mode, tmp_path, monkeypatch):
    import tractor_hosm_ros.bag.foxglove as fx

    monkeypatch.setattr(fx, 'check_view', lambda host, port: None)  # no server is started
    xml_args, opts = MODES[mode]
    xml = read_launch(xml_args)
    ours = launcher_nodes(LaunchOptions(record_rows=False, log_dir=str(tmp_path), **opts))
    assert set(xml) == set(ours), mode
    for name, node in xml.items():
        mine = ours[name]
        # Registry: node name = executable, of this package.
        assert node['pkg'] == PACKAGE and node['exec'] == name == mine['exec'], name
        assert name in NODES
        # Parameter file: the shipped one the launcher resolves for this mode.
        if name in GRAPH_NODES:
            assert [pathlib.Path(f).name for f in node['files']] == [mine['config']], name
            assert node['files'] == [f'{SHARE}/config/{mine["config"]}'], name
        # Node options, value for value.
        assert {k: _normal(v) for k, v in node['params'].items()} == {
            k: _normal(v) for k, v in mine['params'].items()
        }, name
        # Remappings: the launcher passes its own to every node; the file maps the by-wire
        # inputs (identity by default).
        if name in BY_WIRE_NODES and xml_args.get('by_wire') == 'true':
            moved = {k: v for k, v in node['remaps'].items() if k != v}
            assert moved == mine['remaps'], name
            assert set(node['remaps']) == {*BY_WIRE_INPUTS, TRACTOR_ACCEL}, name
        elif name != 'foxglove_node':
            assert node['remaps'] == mine['remaps'] == {}, name


def test_launch_file_modes_cover_the_registry():
    assert tuple(n for n in GRAPH_NODES if n in read_launch()) == GRAPH_NODES
    assert set(read_launch({'by_wire': 'true'})) == set(BY_WIRE_NODES)
    assert {'foxglove_node'} == set(read_launch({'foxglove': 'true'})) - set(read_launch())
    assert read_launch({'foxglove': 'true'})['foxglove_node']['params']['sim_time'] == 'True'
    assert (
        read_launch({'foxglove': 'true', 'by_wire': 'true'})['foxglove_node']['params']['sim_time']
        == 'False'
    )
    # The shipped defaults are the launcher's.
    assert read_launch()['sim_node']['files'] == [f'{SHARE}/config/{DEFAULT_CONFIG}']
    assert read_launch({'by_wire': 'true'})['controller_node']['files'] == [
        f'{SHARE}/config/{BY_WIRE_CONFIG}'
    ]


def test_setup_installs_the_launch_file_and_the_layout(monkeypatch):
    import runpy

    import setuptools

    given: dict[str, Any] = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kw: given.update(kw))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / 'setup.py'))
    files = dict(given['data_files'])
    assert 'launch/tractor_hosm.launch.xml' in files[f'share/{PACKAGE}/launch']
    assert 'config/foxglove/tractor_hosm.json' in files[f'share/{PACKAGE}/config/foxglove']


@pytest.mark.ros
def test_launch_file_runs_with_launch_ros(tmp_path):
    """The real frontend parses it; ``ros2 launch`` runs the simulated graph until sim_node
    has ticked, then everything is stopped."""
    pytest.importorskip('launch_ros', reason='launch_ros comes with ROS 2 (not on PyPI)')
    from launch.frontend import Parser

    with LAUNCH_FILE.open() as f:
        root_entity, parser = Parser.load(f)
    assert parser.parse_description(root_entity) is not None
    ros2 = shutil.which('ros2')
    if ros2 is None:
        pytest.skip('no ros2 command on PATH')
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        get_package_share_directory(PACKAGE)
    except PackageNotFoundError:
        pytest.skip(f'{PACKAGE} is not in the ament index (colcon build, then source it)')
    from graph_tools import assert_no_orphans, graph_env, wait_for

    env = graph_env()
    log = tmp_path / 'launch.log'
    with log.open('w') as out:
        proc = subprocess.Popen(
            [ros2, 'launch', str(LAUNCH_FILE)],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        wait_for(
            lambda: 'scenario done' in log.read_text() or proc.poll() is not None,
            600.0,
            'sim_node to end the scenario',
        )
        assert 'scenario done' in log.read_text(), log.read_text()[-3000:]
    finally:
        os.killpg(proc.pid, 2)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            proc.wait()
    assert_no_orphans(env)
