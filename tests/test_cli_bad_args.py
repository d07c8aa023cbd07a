"""Every ``gwnav`` command with bad arguments and bad files: exit code 2, a one-line error on stderr (no
traceback), and nothing half-written left behind.

The commands are enumerated from the parser itself (``gwnav``'s groups, plus ``reliability`` until its entry
point is installed), so a new subcommand is covered as soon as it registers. Every leaf gets an unknown flag, a
non-number for every numeric option, a value outside the choices of every choice option and NaN for every float
option; every argument that names a file or folder (by its name: anatomy, policy, model, data, sequence, bag, file,
...) gets a missing path, a directory or a file where the other is expected, a truncated JSON and a binary file.
Every case runs the real command function, in a forked child (so the heavy imports happen once, and a command
that accepts the input and starts working is stopped at the timeout and fails the case).

A case that fails in a CLI another engineer is editing is a strict xfail while listed in :data:`KNOWN_FAILURES`
(empty now): the owner removes the entry with the fix.
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

import pytest

from guidewire_bringup.cli import build_parser as _cli_build

pytestmark = pytest.mark.unit
TIMEOUT_S = float(os.environ.get('GWNAV_BADARGS_TIMEOUT_S', '20'))
#: argument names (dest) that take an existing file or folder, and what they expect
FILE_ARGS = {'file': 'json', 'anatomy': 'json', 'policy': 'zip', 'policies': 'zip', 'model': 'pt', 'init_from': 'pt',
             'motion_model': 'pt', 'data': 'dir', 'sequence': 'dir', 'bag': 'dir'}
FILE_CASES = ('missing', 'directory', 'truncated-json', 'binary')


class _Reliability:
    name, value = 'reliability', 'guidewire_bringup.reliability_cli:register_reliability'

    @staticmethod
    def load():
        from guidewire_bringup.reliability_cli import register_reliability
        return register_reliability


def _groups() -> list:
    from guidewire_bringup.cli import discover_groups
    groups = list(discover_groups())
    if not any(g.name == 'reliability' for g in groups):
        groups.append(_Reliability())
    return sorted(groups, key=lambda g: g.name)


def build_parser():
    return _cli_build(_groups())


def leaves(parser, prefix=()):
    """(command words, leaf parser) of every runnable command."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        if prefix:
            yield prefix, parser
        return
    for action in subs:
        for name, sub in action.choices.items():
            yield from leaves(sub, prefix + (name,))


def _positionals(parser):
    return [a for a in parser._actions if not a.option_strings and not isinstance(a, argparse._SubParsersAction)
            and a.nargs not in ('?', '*', argparse.REMAINDER)]


def _options(parser):
    return [a for a in parser._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]


def _file_kind(action) -> str | None:
    return FILE_ARGS.get(action.dest)


def _placeholder(action, tmp: Path) -> list[str]:
    """A value for a required argument that is not the one under test (a valid one where that is cheap)."""
    if action.dest in ('name', 'anatomy'):
        return ['ybif']
    if action.dest in ('topic',):
        return ['/no_such_topic']
    kind = _file_kind(action)
    if kind is not None:
        return [str(tmp / f'placeholder.{kind}')]
    n = action.nargs if isinstance(action.nargs, int) else 1
    return ['x'] * n


#: arguments that make a leaf's other arguments valid, so that the one under test is what it rejects
BASE_ARGS = {('bag', 'record'): ['-a']}
#: leaves whose required inputs cannot be made valid cheaply here (a real bag), so an error about a bad number
#: may name the missing bag first: for them the error need not name the option under test
NEEDS_REAL_INPUT = {('bag', 'play'): 'a recorded bag'}


def _required(parser, tmp: Path, skip) -> list[str]:
    argv = list(BASE_ARGS.get(tuple(parser.prog.split()[1:]), []))
    for a in _positionals(parser):
        if a is not skip:
            argv += _placeholder(a, tmp)
    for a in _options(parser):
        if a.required and a is not skip:
            argv += [a.option_strings[-1], str(tmp / 'out') if a.dest == 'out' else _placeholder(a, tmp)[0]]
    return argv


def _bad_file(kind: str, case: str, tmp: Path) -> Path:
    ext = {'dir': ''}.get(kind, f'.{kind}')
    if case == 'missing':
        return tmp / f'missing{ext}'
    if case == 'directory':
        if kind == 'dir':          # a file where a folder is expected
            p = tmp / 'a_file'
            p.write_text('not a folder\n')
            return p
        p = tmp / f'a_dir{ext}'
        p.mkdir()
        return p
    p = tmp / (f'bad{ext}' if kind != 'dir' else 'bad_dir')
    if kind == 'dir':
        p.mkdir()
        target = p / ('metadata.yaml' if case == 'binary' else 'manifest.json')
    else:
        target = p
    if case == 'truncated-json':
        target.write_text('{"format": "guidewire-anatomy/1", "name": "t", "branches": [{"id": 0, "par')
    else:
        target.write_bytes(b'\x89PNG\r\n\x1a\n\x00\x00\xff\xfe garbage \x00' * 20)
    return p


def cases():
    """(id, command words, builder(tmp) -> argv, expected text in the error or None)."""
    parser = build_parser()
    out = []
    for words, leaf in leaves(parser):
        name = ' '.join(words)
        out.append((f'{name}: unknown flag', words, lambda tmp, leaf=leaf: _required(leaf, tmp, None)
                    + ['--no-such-flag-xyz'], 'no-such-flag-xyz'))
        for a in _options(leaf):
            flag = a.option_strings[-1]
            if a.nargs == 0:
                continue
            n = a.nargs if isinstance(a.nargs, int) else 1
            if a.type is not None and a.type is not str and getattr(a.type, '__name__', '') != 'Path':
                out.append((f'{name}: {flag} abc', words, lambda tmp, leaf=leaf, a=a, flag=flag, n=n:
                            _required(leaf, tmp, a) + [flag] + ['abc'] * n, flag))
            if a.choices:
                out.append((f'{name}: {flag} not a choice', words, lambda tmp, leaf=leaf, a=a, flag=flag, n=n:
                            _required(leaf, tmp, a) + [flag] + ['no-such-choice'] * n, flag))
            if a.type is float:
                out.append((f'{name}: {flag} nan', words, lambda tmp, leaf=leaf, a=a, flag=flag, n=n:
                            _required(leaf, tmp, a) + [flag] + ['nan'] * n,
                            None if tuple(words) in NEEDS_REAL_INPUT else flag))
        for a in _positionals(leaf) + _options(leaf):
            kind = _file_kind(a)
            if kind is None:
                continue
            label = a.option_strings[-1] if a.option_strings else a.dest.upper()
            for case in FILE_CASES:
                def build(tmp, leaf=leaf, a=a, kind=kind, case=case):
                    bad = str(_bad_file(kind, case, tmp))
                    rest = _required(leaf, tmp, a)
                    return ([a.option_strings[-1], bad] + rest) if a.option_strings else (rest + [bad])
                out.append((f'{name}: {label} {case}', words, build, None))
    return out


CASES = cases()

_RUNS = 'accepts the bad input and starts working (killed at the timeout)'
#: case id -> why it fails today, in a CLI someone else owns (a strict xfail until they fix it; the entry goes with
#: the fix; a reason starting with _RUNS also marks the case slow). Empty: every case passes (the last entries, the
#: NaN and file cases of policy train, policy eval and sim run, went with their fixes)
KNOWN_FAILURES: dict[str, str] = {}
#: the known failures that run until the timeout
KNOWN_SLOW = {k for k, why in KNOWN_FAILURES.items() if why.startswith(_RUNS)}


def run_in_child(argv: list[str], tmp: Path, timeout_s: float = TIMEOUT_S) -> tuple[int, str, str, float]:
    """``gwnav ARGV`` through :func:`guidewire_bringup.cli.main` (with the reliability group) in a forked child:
    (exit code, stdout, stderr, seconds); exit code -9 when it ran past the timeout."""
    out_f, err_f = tmp / '.stdout', tmp / '.stderr'
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:   # child
        code = 1
        try:
            fo, fe = os.open(out_f, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), os.open(err_f, os.O_WRONLY | os.O_CREAT)
            os.dup2(fo, 1)
            os.dup2(fe, 2)
            # pytest's capture replaces sys.stdout/sys.stderr with its own files: write to fds 1 and 2 again
            sys.stdout = open(1, 'w', buffering=1, closefd=False)
            sys.stderr = open(2, 'w', buffering=1, closefd=False)
            os.chdir(tmp / 'cwd')
            sys.argv = ['gwnav', *argv]
            from guidewire_bringup import cli
            cli.build_parser = lambda groups=None: build_parser()
            code = cli.main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:   # noqa: BLE001 - what the interpreter would do: a traceback, exit 1
            import traceback
            traceback.print_exc()
            code = 1
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code if isinstance(code, int) else 1)
    deadline = t0 + timeout_s
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            break
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            code = -9
            break
        time.sleep(0.02)
    return code, out_f.read_text(errors='replace'), err_f.read_text(errors='replace'), time.monotonic() - t0


@pytest.fixture(scope='module')
def parser_loaded():
    return build_parser()     # import the group modules once in the parent (the children inherit them)


@pytest.mark.parametrize('case_id, words, build, expect', [
    pytest.param(*c, id=c[0], marks=([pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[c[0]])]
                                     if c[0] in KNOWN_FAILURES else [])
                 + ([pytest.mark.slow] if c[0] in KNOWN_SLOW else [])) for c in CASES])
def test_bad_arguments_exit_2_with_one_line_error(parser_loaded, case_id, words, build, expect):
    with tempfile.TemporaryDirectory(prefix='gwnav-badargs-') as d:
        tmp = Path(d)
        (tmp / 'cwd').mkdir()
        argv = list(words) + build(tmp)
        before = {p for p in tmp.rglob('*')}
        code, stdout, stderr, seconds = run_in_child(argv, tmp)
        after = {p for p in tmp.rglob('*') if p.name not in ('.stdout', '.stderr')}
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip() and not _noise(ln)]
        detail = f'gwnav {" ".join(argv)} -> exit {code} in {seconds:.1f} s\nstderr:\n{stderr[-2000:]}'
        assert code != -9, f'accepted the bad input and ran past {TIMEOUT_S:.0f} s: ' + detail
        assert 'Traceback' not in stderr, detail
        assert code == 2, detail
        assert len(lines) == 1 and lines[0].startswith('gwnav: error:'), detail
        if expect:
            assert _norm(expect) in _norm(lines[0]), f'the error does not name {expect}: ' + detail
        left = sorted(str(p.relative_to(tmp)) for p in after - before)
        assert not left, f'left behind {left}: ' + detail


def _norm(text: str) -> str:
    """An option name as the messages write it: ``--max-amplitude``, ``max_amplitude`` and ``max-amplitude`` alike."""
    return text.replace('_', '-').lstrip('-') if text.startswith('-') else text.replace('_', '-')


def _noise(line: str) -> bool:
    """Lines a library prints on stderr that are not the command's (warnings of imported packages)."""
    return bool(re.search(r'(Warning|warnings\.warn|^\s+warnings?\.|^\s*$)', line))


def test_the_enumeration_covers_every_group_and_the_file_arguments():
    """A guard on the enumeration itself: every group of `gwnav --help` appears, with unknown-flag cases for
    every leaf and file cases for the commands that take files."""
    parser = build_parser()
    groups = {a for act in parser._actions if isinstance(act, argparse._SubParsersAction) for a in act.choices}
    assert {'anatomy', 'sim', 'fluoro', 'motion', 'reliability'} <= groups
    ids = [c[0] for c in CASES]
    for words, _ in leaves(parser):
        assert f'{" ".join(words)}: unknown flag' in ids
    assert 'anatomy show: FILE missing' in ids and 'motion eval: --model binary' in ids
