"""A newcomer's first hour, as a user types it: the quick start's commands as written in
doc/quickstart.md, help texts in plain text, every node's parameters in its --help, override
errors that name where the mistake is, and launch options that do not apply refused.

Every test runs the installed commands (``tractor-hosm``, ``sim_node``, ...) as subprocesses
and checks what they print. Graph runs use an isolated DDS domain (graph_tools.graph_env).
"""

from __future__ import annotations

import pathlib
import re
import shlex
import subprocess
import sys

import pytest
from graph_tools import assert_no_orphans, graph_env

from tractor_hosm_ros.cli.main import COMMANDS
from tractor_hosm_ros.core.params import parameter_specs
from tractor_hosm_ros.nodes.registry import NODES, node_class

ROOT = pathlib.Path(__file__).resolve().parents[1]
BIN = pathlib.Path(sys.executable).parent


def command(name: str) -> list[str]:
    """An installed console script, as a user with the environment active runs it."""
    exe = BIN / name
    assert exe.exists(), f'{exe}: not installed (make env)'
    return [str(exe)]


def run(
    *args: str,
    env: dict[str, str] | None = None,
    cwd: pathlib.Path | None = None,
    timeout: float = 600,
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*command('tractor-hosm'), *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=timeout,
    )


# --- plain-text help -----------------------------------------------------------------------

RST = re.compile(r'``|:(?:class|func|mod|meth|attr|data|ref|doc):`|`[^`\n]+`_|^\.\. \w+::', re.M)


def rst_markup(text: str) -> list[str]:
    """reStructuredText markup left in ``text`` (double backquotes, roles, links,
    directives)."""
    return RST.findall(text)


def test_the_markup_check_catches_restructuredtext():
    assert rst_markup('``tractor-hosm paper``: the main job') == ['``', '``']
    assert rst_markup('see :class:`Launch` and `the docs`_\n.. note:: x') == [
        ':class:`',
        '`the docs`_',
        '.. note::',
    ]
    assert rst_markup('plain: tractor-hosm paper, --set NAME=VALUE, 0.5 s, "quoted"') == []


def _help_pages() -> list[tuple[str, ...]]:
    pages = [('--help',)] + [(name, '--help') for name in COMMANDS]
    return pages + [('bag', action, '--help') for action in ('info', 'check', 'recover')]


@pytest.mark.parametrize('args', _help_pages(), ids=lambda a: ' '.join(a))
def test_every_help_page_is_plain_text(args, capsys):
    """In the test process (the pages are argparse's, the same in the installed command:
    the next test runs that one)."""
    from tractor_hosm_ros.cli.main import main

    with pytest.raises(SystemExit) as done:
        main(list(args))
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith('usage: tractor-hosm')
    assert rst_markup(out) == [], out


def test_every_command_is_listed_with_its_help_line():
    out = run('--help')
    for name, module in COMMANDS.items():
        assert name in out.stdout
        assert ' '.join(module.HELP.split()[:3]) in ' '.join(out.stdout.split()), name


# --- every node's --help lists its own parameters -------------------------------------------


def _declared(name: str, tmp_path: pathlib.Path) -> set[str]:
    """The parameters the node really declares (instantiated in-process, never spun)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    overrides = []
    if name == 'recorder_node':
        overrides = [Parameter('bag_path', value=str(tmp_path / 'bag'))]
    elif name == 'replay_node':
        overrides = [Parameter('bag_path', value=str(_tiny_bag(tmp_path / 'tiny')))]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(graph_env()['ROS_DOMAIN_ID']))
    try:
        node = node_class(name)(context=ctx, parameter_overrides=overrides)
        try:
            return set(node.list_parameters([], 0).names)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def _tiny_bag(path: pathlib.Path) -> pathlib.Path:
    from tractor_hosm_ros.bag.io import typestore
    from tractor_hosm_ros.bag.msgdefs import message_definition, type_hash
    from tractor_hosm_ros.bag.writer import BagWriter, qos_dict

    store = typestore()
    kind = 'std_msgs/msg/Float64'
    with BagWriter(path) as w:
        text, _ = message_definition(kind, store)
        topic = w.add_topic(
            '/hitch_angle',
            kind,
            text,
            type_hash(kind, store),
            [qos_dict('keep_last', 10, 'reliable', 'volatile', 0, 0, 'automatic', 0, False)],
        )
        data = store.serialize_cdr(store.types[kind](data=0.0), kind)
        w.write(topic, 0, bytes(data), publish_time_ns=0)
    return path


def option_entries(text: str) -> dict[str, tuple[str, str]]:
    """``{name: (default, description)}`` of the ``  name:=default  description`` lines of a
    node's --help (a description may go on over indented lines)."""
    out: dict[str, tuple[str, str]] = {}
    key = None
    for line in text.splitlines():
        m = re.match(r'  (\w+):=(\S+)\s+(.*)$', line)
        if m:
            key = m.group(1)
            out[key] = (m.group(2), m.group(3).strip())
        elif key and line.startswith('    ') and line.strip():
            out[key] = (out[key][0], out[key][1] + ' ' + line.strip())
        else:
            key = None
    return out


CORE = {name for name, _, _ in parameter_specs()}
ROS_OWN = {'use_sim_time', 'start_type_description_service'}


@pytest.mark.parametrize('name', list(NODES))
def test_node_help_lists_every_parameter_it_declares(name, tmp_path):
    out = subprocess.run([*command(name), '--help'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert rst_markup(text) == [], text
    declared = _declared(name, tmp_path)
    own = declared - CORE - ROS_OWN
    assert own, name
    cls = node_class(name)
    entries = option_entries(text)
    for key in own:
        assert key in cls.OPTIONS, f'{name} declares {key}, which its OPTIONS (--help) lack'
        default = cls.OPTIONS[key][0]
        shown = (
            str(default).lower()
            if isinstance(default, bool)
            else (default if default != '' else "''")
        )
        assert key in entries, (key, text)
        assert entries[key][0] == str(shown), (key, entries[key])  # with its default
        assert len(entries[key][1]) > 10, key  # and what it means
        if key.endswith('_s'):  # seconds: the unit is shown
            assert entries[key][1].endswith('[s]'), (key, entries[key])
    assert 'use_sim_time' in entries
    takes_core = bool(declared & CORE)
    assert takes_core == cls.CORE_PARAMETERS, name
    if takes_core:
        assert declared >= CORE
        assert f'{len(CORE)} of them' in text and '--help-parameters' in text
        assert 'doc/model.md' in text and 'doc/graph.md' in text
        listed = subprocess.run(
            [*command(name), '--help-parameters'], capture_output=True, text=True, timeout=120
        )
        assert listed.returncode == 0, listed.stderr
        lines = listed.stdout.splitlines()
        for key, default, meta in parameter_specs():
            line = next(
                (
                    line
                    for line in lines
                    if line.split()[:1] and line.split()[0].startswith(f'{key}:=')
                ),
                None,
            )
            assert line is not None, key
            assert f' {meta["unit"] or "-"} ' in line, (key, line)


# --- override errors name where the mistake is ---------------------------------------------


@pytest.mark.parametrize(
    'cmd',
    [
        ('simulate', '--quiet'),
        ('montecarlo', '--samples', '2'),
        ('launch',),
        ('launch', '--by-wire'),
    ],
    ids=['simulate', 'montecarlo', 'launch', 'launch-by-wire'],
)
def test_a_set_typo_names_the_command_line_and_the_closest_parameter(cmd, tmp_path):
    env = graph_env()
    out = run(*cmd, '--set', 'estimator.lamda2_z=5', env=env, cwd=tmp_path, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert lines == [
        'error: command line (--set): unknown parameter estimator.lamda2_z; did '
        'you mean estimator.lambda2_z?'
    ], out.stderr
    assert out.stdout == ''  # nothing ran
    assert_no_orphans(env)


def test_a_bad_set_value_names_the_command_line_not_the_file(tmp_path):
    out = run('simulate', '--set', 'estimator.lambda2_z=-5', '--quiet', cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.startswith('error: command line (--set): estimator.lambda2_z = -5')
    assert 'double_step.yaml' not in out.stderr and 'Traceback' not in out.stderr


def test_a_yaml_key_typo_names_the_file_and_the_closest_parameter(tmp_path):
    bad = tmp_path / 'mine.yaml'
    text = (ROOT / 'config' / 'double_step.yaml').read_text()
    assert '    lambda2_z:' in text
    bad.write_text(text.replace('    lambda2_z:', '    lamda2_z:', 1))
    out = run('simulate', '--config', str(bad), '--quiet', cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.startswith(
        f'error: {bad}: unknown parameter(s) estimator.lamda2_z; did you mean estimator.lambda2_z?'
    ), out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    scenario = tmp_path / 'mine_scenario.yaml'
    scenario.write_text('description: a typo\nparameters:\n  estimator.lamda2_z: 5\n')
    out = run('simulate', '--scenario', str(scenario), '--quiet', cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip() == (
        f'error: {scenario}: unknown parameter estimator.lamda2_z; '
        'did you mean estimator.lambda2_z?'
    ), out.stderr


# --- launch options that do not apply are refused, never ignored ---------------------------


@pytest.mark.parametrize(
    'args, needle',
    [
        (('--stand-in', '--mode', 'lockstep'), '--mode: --stand-in fixes the mode'),
        (('--by-wire', '--duration', '5'), '--duration: simulated time, but --by-wire'),
        (('--by-wire', '--csv', 'x.csv'), '--csv/--json: --by-wire assembles no per-tick rows'),
        (('--stand-in', '--single-process'), '--single-process: not with --stand-in'),
        (('--by-wire', '--plant', 'nominal'), '--plant: --by-wire runs no simulated plant'),
        (('--rate-factor', '2'), '--rate-factor: applies to --mode realtime only'),
        (('--record-topics', '/odom'), '--record-topics: needs --record DIR'),
        (('--record-flush', '0.5'), '--record-flush: needs --record DIR'),
        (('--no-rows', '--csv', 'x.csv'), '--csv/--json: --no-rows assembles no rows'),
    ],
    ids=lambda v: ' '.join(v) if isinstance(v, tuple) else None,
)
def test_an_option_that_does_not_apply_is_refused_before_anything_starts(args, needle, tmp_path):
    env = graph_env()
    out = run('launch', *args, env=env, cwd=tmp_path, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stderr.startswith('error: ') and needle in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and out.stdout == ''
    assert_no_orphans(env)


# --- the quick start, as written -----------------------------------------------------------


def quickstart_steps() -> list[tuple[str, str]]:
    """``(command, what you get)`` of the step table of doc/quickstart.md, in order."""
    text = (ROOT / 'doc' / 'quickstart.md').read_text(encoding='utf-8')
    steps = re.findall(r'^\| \d+ \| `([^`]+)` \| ([^|]+) \| ([^|]+) \|$', text, re.M)
    return [(cmd, got) for cmd, _, got in steps]


def test_the_quick_start_steps_run_as_written(tmp_path):
    """Every command of the step table, in order, in a fresh folder: each succeeds and makes
    what the table says."""
    steps = quickstart_steps()
    assert [c.split()[1] for c, _ in steps] == [
        'simulate',
        'analyze',
        'launch',
        'bag',
        'analyze',
        'shadow',
    ]
    env = graph_env()
    for cmd, got in steps:
        argv = shlex.split(cmd)
        assert argv[0] == 'tractor-hosm'
        out = run(*argv[1:], env=env, cwd=tmp_path)
        assert out.returncode == 0, (cmd, out.stdout[-2000:], out.stderr[-2000:])
        assert 'Traceback' not in out.stderr
        for path in re.findall(r'`([\w./-]+/|[\w./-]+\.(?:csv|html|png))`', got):
            assert (tmp_path / path).exists(), (cmd, path)
        if argv[1] == 'shadow':
            assert out.stdout.count('identical, bit for bit') == 2, out.stdout
    assert_no_orphans(env)
