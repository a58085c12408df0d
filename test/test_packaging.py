"""The package builds with colcon as doc/quickstart.md says, and runs the way ``ros2 run``
finds it (ament index).

The workspace is made by running the quick start's colcon block itself, line by line, in a
new shell whose home is a temporary folder, with two substitutions where this machine has no
ROS 2 installation: ``. /opt/ros/jazzy/setup.bash`` becomes the pip environment's ``bin/`` on
PATH (its colcon and rclpy), and ``ros2`` a stand-in that resolves ``ros2 run PACKAGE
EXECUTABLE`` through the ament index as ``ros2 run`` does. ``REPOSITORY`` is a scratch git
repository holding the working tree as it is.
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

from tractor_hosm_ros.nodes.registry import NODES, PACKAGE  # the one list of nodes

ROOT = pathlib.Path(__file__).resolve().parent.parent
BIN = pathlib.Path(sys.executable).parent
ROS_SETUP = '/opt/ros/jazzy/setup.bash'
IGNORE = shutil.ignore_patterns(
    '.venv',
    '.git',
    'build',
    'install',
    'log',
    'out',
    '__pycache__',
    '*.egg-info',
    '.pytest_cache',
    '.mypy_cache',
    '.hypothesis',
)
ROS2_RUN = r"""#!/bin/sh
# ros2 run PACKAGE EXECUTABLE [ARGS]: the ament index names the prefix, as ros2 run finds it
[ "$1" = run ] || { echo "this stand-in of ros2 knows only: ros2 run" >&2; exit 2; }
pkg=$2; exe=$3; shift 3
for prefix in $(echo "$AMENT_PREFIX_PATH" | tr ':' ' '); do
  if [ -e "$prefix/share/ament_index/resource_index/packages/$pkg" ]; then
    exec "$prefix/lib/$pkg/$exe" "$@"
  fi
done
echo "Package '$pkg' not found" >&2; exit 1
"""


def ros2_run_path(prefixes: list[str], package: str, executable: str) -> pathlib.Path:
    """What ``ros2 run package executable`` executes: the ament index names the prefix."""
    for prefix in prefixes:
        marker = pathlib.Path(prefix) / 'share/ament_index/resource_index/packages' / package
        if marker.exists():
            return pathlib.Path(prefix) / 'lib' / package / executable
    raise LookupError(f'package {package} not found in the ament index of {prefixes}')


def recipe() -> list[str]:
    """The lines of the colcon block of doc/quickstart.md."""
    text = (ROOT / 'doc' / 'quickstart.md').read_text(encoding='utf-8')
    section = text.split('## A colcon workspace', 1)[1]
    block = re.search(r'```bash\n(.*?)```', section, re.S)
    assert block, 'doc/quickstart.md: no bash block in "A colcon workspace"'
    return block.group(1).strip().splitlines()


def new_shell_env(home: pathlib.Path, shim: pathlib.Path) -> dict[str, str]:
    """A new login-less shell: no virtual environment, no ROS, no workspace sourced."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k
        not in (
            'VIRTUAL_ENV',
            'PYTHONPATH',
            'AMENT_PREFIX_PATH',
            'COLCON_PREFIX_PATH',
            'PYTHONHOME',
            'PYTHONSAFEPATH',
        )
    }
    path = [p for p in env.get('PATH', '').split(os.pathsep) if p and pathlib.Path(p) != BIN]
    env.update(HOME=str(home), PATH=os.pathsep.join([str(shim), *path]))
    return env


def substituted(line: str, repository: pathlib.Path) -> str:
    if line.strip().startswith('. ' + ROS_SETUP) or f'&& . {ROS_SETUP}' in line:
        if not pathlib.Path(ROS_SETUP).exists():
            line = line.replace(f'. {ROS_SETUP}', f'export PATH="{BIN}:$PATH"')
    return line.replace('REPOSITORY', str(repository))


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """``(home, output of the block)`` after running the quick start's colcon block."""
    if shutil.which('colcon', path=str(BIN)) is None and not pathlib.Path(ROS_SETUP).exists():
        pytest.fail('colcon is not installed (it is part of the test extra)')
    home = tmp_path_factory.mktemp('home')
    repository = home / 'repository'
    shutil.copytree(ROOT, repository, ignore=IGNORE)
    git = ['git', '-C', str(repository), '-c', 'user.name=test', '-c', 'user.email=test@test']
    for args in (['init', '-q'], ['add', '-A'], ['commit', '-q', '-m', 'snapshot']):
        subprocess.run(git + args, check=True, capture_output=True)
    shim = home / 'shim'
    shim.mkdir()
    (shim / 'ros2').write_text(ROS2_RUN)
    (shim / 'ros2').chmod(0o755)
    lines = [substituted(line, repository) for line in recipe()]
    script = 'set -e\n' + '\n'.join(lines) + '\n'
    out = subprocess.run(
        ['bash', '-c', script],
        env=new_shell_env(home, shim),
        capture_output=True,
        text=True,
        timeout=900,
        cwd=home,
    )
    assert out.returncode == 0, (script, out.stdout[-3000:], out.stderr[-3000:])
    return home, shim, out


def in_workspace(home: pathlib.Path, shim: pathlib.Path, command: str, cwd: str = '~/ws') -> str:
    """Run ``command`` in a new shell with the workspace sourced (the recipe's own ``cd ~/ws
    && . /opt/ros/...`` line, then ``. install/setup.bash``), from ``cwd``; its output."""
    setup = next(line for line in recipe() if ROS_SETUP in line)
    script = (
        f'set -e\n{substituted(setup, home / "repository")}\n'
        f'. install/setup.bash\ncd {cwd}\n{command}\n'
    )
    out = subprocess.run(
        ['bash', '-c', script],
        env=new_shell_env(home, shim),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=home,
    )
    assert out.returncode == 0, (script, out.stdout, out.stderr)
    return out.stdout.strip()


def test_the_recipe_builds_and_ros2_run_finds_every_node(workspace):
    home, _, out = workspace
    install_space = home / 'ws' / 'install' / PACKAGE
    assert 'usage: sim_node' in out.stdout and 'lockstep' in out.stdout  # ros2 run ... --help
    # its last line, the import check, names the install space, not a source tree
    assert out.stdout.strip().splitlines()[-1].startswith(str(install_space / 'lib')), out.stdout
    exe = ros2_run_path([str(install_space)], PACKAGE, 'sim_node')
    assert exe.exists()
    for node in NODES:
        assert (install_space / 'lib' / PACKAGE / node).exists(), node
    share = install_space / 'share' / PACKAGE
    assert (share / 'package.xml').exists()
    assert (share / 'config' / 'double_step.yaml').exists()
    shipped = sorted(p.name for p in (ROOT / 'config' / 'scenarios').glob('*.yaml'))
    assert (
        shipped
        and sorted(p.name for p in (share / 'config' / 'scenarios').glob('*.yaml')) == shipped
    )


IMPORT = 'import tractor_hosm_ros; print(tractor_hosm_ros.__file__)'
PROBE = f"python3 -c '{IMPORT}'"


def test_what_shadows_the_install_space_and_what_does_not(workspace):
    """The two cases of doc/quickstart.md: inside a source checkout ``python3 -c`` imports
    the source tree (the current directory comes first), PYTHONSAFEPATH=1 or another
    directory gives the install space; the pip environment's editable install of this
    checkout does not shadow it once the workspace is sourced."""
    home, shim, _ = workspace
    install = str(home / 'ws' / 'install' / PACKAGE / 'lib')
    checkout = home / 'ws' / 'src' / PACKAGE
    # the problem: from the checkout, the checkout's own tree
    assert in_workspace(home, shim, PROBE, cwd=str(checkout)) == str(
        checkout / PACKAGE / '__init__.py'
    )
    # the fixes
    assert in_workspace(home, shim, 'PYTHONSAFEPATH=1 ' + PROBE, cwd=str(checkout)).startswith(
        install
    )
    assert in_workspace(home, shim, PROBE, cwd='/').startswith(install)
    # python3 here is the pip environment's, whose editable install is this repository:
    # sourced, the install space comes first; not sourced, the editable install answers
    assert in_workspace(home, shim, 'command -v python3', cwd='/') == str(BIN / 'python3')
    plain = subprocess.run(
        [str(BIN / 'python3'), '-c', IMPORT], capture_output=True, text=True, timeout=60, cwd='/'
    )
    assert plain.stdout.strip() == str(ROOT / PACKAGE / '__init__.py')


def test_installed_executables_name_the_python_that_built_them(workspace):
    """Built with the pip environment's colcon (no ROS here), the executables start with its
    Python: why the quick start builds outside the .venv on a ROS machine."""
    home, _, _ = workspace
    first = (
        (home / 'ws' / 'install' / PACKAGE / 'lib' / PACKAGE / 'sim_node')
        .read_text()
        .splitlines()[0]
    )
    if pathlib.Path(ROS_SETUP).exists():
        assert str(BIN) not in first, first
    else:
        assert first.startswith(f'#!{BIN}'), first


def test_installed_sim_node_runs(workspace):
    home, _, _ = workspace
    install_space = home / 'ws' / 'install' / PACKAGE
    exe = ros2_run_path([str(install_space)], PACKAGE, 'sim_node')
    site = next((install_space / 'lib').glob('python3*/site-packages'))
    env = {
        **os.environ,
        'AMENT_PREFIX_PATH': str(install_space),
        'PYTHONPATH': f'{site}{os.pathsep}{os.environ.get("PYTHONPATH", "")}',
    }
    out = subprocess.run(
        [sys.executable, str(exe), '--help'],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd='/',
    )
    assert out.returncode == 0, out.stderr
    assert 'lockstep' in out.stdout and 'realtime' in out.stdout
    # The installed module is the one that ran, not the source tree.
    probe = subprocess.run(
        [sys.executable, '-c', 'import tractor_hosm_ros, sys; print(tractor_hosm_ros.__file__)'],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd='/',
    )
    assert str(install_space) in probe.stdout
    # The shipped config is found through the ament prefix.
    probe = subprocess.run(
        [
            sys.executable,
            '-c',
            'from tractor_hosm_ros.core.resources import config_path; print(config_path())',
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd='/',
    )
    assert probe.stdout.strip().startswith(str(install_space))
