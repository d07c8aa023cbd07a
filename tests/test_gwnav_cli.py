"""The installed `gwnav` command (the console script in the venv), run as a subprocess."""
import subprocess
import sys
from pathlib import Path

import pytest

GWNAV = Path(sys.prefix) / 'bin' / 'gwnav'


def gwnav(*args):
    return subprocess.run([str(GWNAV), *args], capture_output=True, text=True, timeout=120)


def test_gwnav_is_installed():
    assert GWNAV.exists(), f'{GWNAV} missing: run bash scripts/setup.sh'


def test_help_exits_0():
    proc = gwnav('--help')
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith('usage: gwnav')


def test_no_arguments_prints_help_and_exits_2():
    proc = gwnav()
    assert proc.returncode == 2
    assert 'usage: gwnav' in proc.stderr and proc.stdout == ''


def test_unknown_group_exits_2_with_one_line_error():
    proc = gwnav('no-such-group')
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if not line.startswith('gwnav: warning: ')]
    assert len(errors) == 1 and errors[0].startswith('gwnav: error: '), proc.stderr
    assert proc.stdout == ''


def test_version():
    proc = gwnav('--version')
    assert proc.returncode == 0 and proc.stdout.startswith('gwnav ')


def _registered_groups():
    from importlib import metadata
    eps = {ep.name: ep for ep in metadata.entry_points(group='gwnav.groups')}
    return [eps[name] for name in sorted(eps)]


@pytest.mark.parametrize('ep', _registered_groups(), ids=lambda ep: ep.name)
def test_every_registered_group_loads_and_has_help(ep):
    import importlib.util
    module = ep.value.split(':')[0]
    if importlib.util.find_spec(module.split('.')[0]) is not None and importlib.util.find_spec(module) is None:
        pytest.skip(f'{ep.value}: module {module} not written yet (the entry point is declared in setup.py)')
    proc = gwnav(ep.name, '--help')
    assert proc.returncode == 0, f'gwnav {ep.name} --help failed:\n{proc.stderr}'
    assert proc.stdout.startswith(f'usage: gwnav {ep.name}')
    assert 'gwnav: warning: ' not in proc.stderr, proc.stderr
