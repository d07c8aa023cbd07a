"""In-process tests of the gwnav dispatcher with fake command groups (no entry points, no subprocess)."""
import json

import pytest

from guidewire_bringup import cli


class FakeEntryPoint:
    def __init__(self, name, register=None, error=None):
        self.name = name
        self.value = f'fake.{name}:register'
        self._register = register
        self._error = error

    def load(self):
        if self._error is not None:
            raise self._error
        return self._register


def register_demo(subparsers):
    group = subparsers.add_parser('demo', help='a demo group')
    sub = group.add_subparsers()
    echo = sub.add_parser('echo', help='echo a number')
    echo.add_argument('n', type=int)
    echo.add_argument('--json', action='store_true')
    echo.set_defaults(func=_echo)
    fail = sub.add_parser('fail')
    fail.set_defaults(func=lambda args: 3)


def _echo(args):
    if args.n < 0:
        print('gwnav: error: n must be >= 0', flush=True)
        return 2
    print(json.dumps({'n': args.n}) if args.json else args.n)
    return None


def register_broken(subparsers):
    subparsers.add_parser('broken')
    raise RuntimeError('boom\nsecond line')


def run(monkeypatch, argv, groups):
    monkeypatch.setattr(cli, 'discover_groups', lambda: groups)
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse exits for --help and usage errors
        return exc.code


GROUPS = [FakeEntryPoint('demo', register_demo)]


@pytest.mark.unit
def test_leaf_runs_and_none_means_zero(monkeypatch, capsys):
    assert run(monkeypatch, ['demo', 'echo', '4', '--json'], GROUPS) == 0
    assert json.loads(capsys.readouterr().out) == {'n': 4}


@pytest.mark.unit
def test_exit_code_is_propagated(monkeypatch):
    assert run(monkeypatch, ['demo', 'fail'], GROUPS) == 3


@pytest.mark.unit
def test_no_command_prints_help_of_deepest_parser_and_exits_2(monkeypatch, capsys):
    assert run(monkeypatch, [], GROUPS) == 2
    assert 'usage: gwnav ' in capsys.readouterr().err
    assert run(monkeypatch, ['demo'], GROUPS) == 2
    assert 'usage: gwnav demo ' in capsys.readouterr().err


@pytest.mark.unit
def test_usage_error_is_one_line_exit_2(monkeypatch, capsys):
    assert run(monkeypatch, ['demo', 'echo', 'notanint'], GROUPS) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('gwnav: error: ')
    assert run(monkeypatch, ['nosuchgroup'], GROUPS) == 2
    assert capsys.readouterr().err.startswith('gwnav: error: ')


@pytest.mark.unit
@pytest.mark.parametrize('argv', [['--help'], ['demo', '--help'], ['demo', 'echo', '--help']])
def test_help_on_every_level(monkeypatch, capsys, argv):
    assert run(monkeypatch, argv, GROUPS) == 0
    assert capsys.readouterr().out.startswith('usage: gwnav')


@pytest.mark.unit
def test_broken_groups_are_skipped_with_a_warning(monkeypatch, capsys):
    groups = [FakeEntryPoint('bad', error=ModuleNotFoundError("No module named 'fake'")),
              FakeEntryPoint('broken', register_broken)] + GROUPS
    assert run(monkeypatch, ['demo', 'echo', '1'], groups) == 0
    out, err = capsys.readouterr()
    assert out.strip() == '1'
    warnings = err.strip().splitlines()
    assert len(warnings) == 2 and all(w.startswith('gwnav: warning: ') for w in warnings)
    assert "'bad'" in warnings[0] and "'broken'" in warnings[1]
    # the half-registered group is not offered
    assert run(monkeypatch, ['broken'], groups) == 2
    assert 'invalid choice' in capsys.readouterr().err
