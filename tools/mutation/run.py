#!/usr/bin/env python3
"""On-demand mutation check: plant each one-line bug of :mod:`mutants` in a scratch copy, run its tests there.

    .venv/bin/python tools/mutation/run.py                      # every mutant, table on stdout
    .venv/bin/python tools/mutation/run.py --packages physics episode --json out.json
    .venv/bin/python tools/mutation/run.py --ids rod_solver.wall_slip_sign --keep

The working tree is never touched: ros_ws/src, tests and pyproject.toml are copied into a scratch folder, each
mutant is planted there (its exact original text must occur once in the file, else the list is stale and the run
stops), and pytest runs in that folder with PYTHONPATH set to the copy's package roots, ahead of the editable
installs (checked once: the copy is what gets imported). Numba caches compiled kernels; a mutant of a kernel file
(``guidewire_sim/core/physics/{rod_kernels,rod_solver,step_kernels}.py``) gets a NUMBA_CACHE_DIR of its own: a copy
of the baseline's cache without the mutated file's compiled functions and those of every kernel file calling into it
(numba only notices a change of a function's own file, and would otherwise keep stale compiled callers); every other
mutant shares the baseline's cache (kernel sources unchanged; a restored file gets its mtime back, which numba's
cache index is keyed by).

A mutant is *killed* when its tests fail (or error, or time out: reported as such), *survives* when they pass.
Mutants marked ``equivalent`` (no behaviour change; the reason is in the list) are not run and not counted. Before
the mutants, a baseline run of the union of their tests on the unmutated copy must pass.

Output: a table per package (mutants, killed, survivors and why) and, with ``--json``, the full report (``-`` for
stdout). Exit status 0 when the kill rate is at least ``--min-kill-rate`` (default 0.9), 1 otherwise, 2 on a stale
list or a failing baseline.
"""
from __future__ import annotations

import argparse
import difflib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))

from mutants import DESELECT, KERNEL_DEPENDENTS, KERNEL_FILES, MUTANTS, PACKAGE_ROOTS, Mutant  # noqa: E402

COPY_ITEMS = ('ros_ws/src', 'tests', 'pyproject.toml')
IGNORE = shutil.ignore_patterns('__pycache__', '*.pyc', '.pytest_cache', '*.egg-info', 'build', 'install', 'log')


def make_scratch(root: Path) -> Path:
    """Copy what the tests need into ``root`` (the scratch copy)."""
    for item in COPY_ITEMS:
        src, dst = REPO / item, root / item
        if src.is_dir():
            shutil.copytree(src, dst, ignore=IGNORE, symlinks=True)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    return root


def env_for(scratch: Path, numba_cache: Path) -> dict:
    env = dict(os.environ)
    roots = [str(scratch / r) for r in PACKAGE_ROOTS]
    env['PYTHONPATH'] = os.pathsep.join(roots + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    env['NUMBA_CACHE_DIR'] = str(numba_cache)
    env['PYTHONDONTWRITEBYTECODE'] = '1'
    env.pop('PYTEST_ADDOPTS', None)
    return env


def check_imports(scratch: Path, env: dict) -> None:
    """The copy, not the editable installs, must be what the tests import."""
    code = ('import importlib, json, sys\n'
            'mods = ["guidewire_sim", "nav_policy", "fbg_shape", "fluoro_motion", "guidewire_bringup"]\n'
            'print(json.dumps({m: importlib.import_module(m).__file__ for m in mods}))\n')
    out = subprocess.run([sys.executable, '-c', code], env=env, cwd=scratch, capture_output=True, text=True,
                         check=True)
    files = json.loads(out.stdout.strip().splitlines()[-1])
    for mod, path in files.items():
        if not Path(path).resolve().is_relative_to(scratch.resolve()):
            raise SystemExit(f'mutation: {mod} is imported from {path}, not from the scratch copy {scratch}')


def one_line_change(original: str, replacement: str) -> bool:
    """The replacement changes (or deletes) one line of the original; other lines are context for uniqueness."""
    removed = [ln for ln in difflib.ndiff(original.splitlines(), replacement.splitlines()) if ln.startswith('- ')]
    added = [ln for ln in difflib.ndiff(original.splitlines(), replacement.splitlines()) if ln.startswith('+ ')]
    return len(removed) == 1 and len(added) <= 1


def validate(mutants: list[Mutant], repo: Path = REPO) -> list[str]:
    """Problems of the list against the files in ``repo`` (empty: valid)."""
    problems, seen = [], set()
    for m in mutants:
        if m.id in seen:
            problems.append(f'{m.id}: duplicate id')
        seen.add(m.id)
        path = repo / m.file
        if not path.is_file():
            problems.append(f'{m.id}: {m.file} does not exist')
            continue
        n = path.read_text().count(m.original)
        if n != 1:
            problems.append(f'{m.id}: original text occurs {n} times in {m.file} (must be exactly once): '
                            f'{m.original!r}')
        if m.original == m.replacement:
            problems.append(f'{m.id}: replacement equals the original')
        if not one_line_change(m.original, m.replacement):
            problems.append(f'{m.id}: changes more than one line (lines around it may only be context)')
        for t in m.tests:
            if not (repo / t.split('::')[0]).is_file():
                problems.append(f'{m.id}: test file {t.split("::")[0]} does not exist')
        if not m.equivalent and not m.tests:
            problems.append(f'{m.id}: no tests to run')
    return problems


def run_pytest(scratch: Path, env: dict, tests: tuple[str, ...], timeout_s: float, first_failure: bool = True):
    cmd = [sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-m', 'not slow', '--no-header',
           '-o', 'addopts=-ra --strict-markers --import-mode=importlib']
    if first_failure:
        cmd.append('-x')
    cmd += [f'--deselect={t}' for t in DESELECT]
    cmd += list(tests)
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, env=env, cwd=scratch, capture_output=True, text=True, timeout=timeout_s)
        rc, out = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out = None, (exc.stdout or b'').decode(errors='replace') if isinstance(exc.stdout, bytes) else (
            exc.stdout or '')
    return rc, out, time.monotonic() - t0


def _first_failure(out: str) -> str:
    for line in out.splitlines():
        if line.startswith(('FAILED ', 'ERROR ')):
            return line[:300]
    for line in out.splitlines():
        if line.startswith('E '):
            return line[:300]
    return out.strip().splitlines()[-1][:300] if out.strip() else ''


def kernel_cache(kernel_file: str, cache: Path, shared_cache: Path) -> Path:
    """A mutant's own numba cache: the shared (unmutated) one without the compiled functions of the mutated kernel
    file and of every kernel file that calls into it (numba would keep those stale callers)."""
    shutil.rmtree(cache, ignore_errors=True)
    if shared_cache.is_dir():
        shutil.copytree(shared_cache, cache)
    else:
        cache.mkdir(parents=True)
    stale = KERNEL_DEPENDENTS[Path(kernel_file).stem]
    for f in cache.rglob('*'):
        if f.is_file() and f.name.split('.')[0] in stale:
            f.unlink()
    return cache


def run_mutant(m: Mutant, scratch: Path, shared_cache: Path, timeout_s: float, tests: tuple[str, ...] | None = None,
               first_failure: bool = True, show: bool = False) -> dict:
    path = scratch / m.file
    text = path.read_text()
    if text.count(m.original) != 1:
        raise SystemExit(f'mutation: {m.id}: original text not found exactly once in the copy of {m.file}')
    cache = shared_cache
    if m.file in KERNEL_FILES:
        cache = kernel_cache(m.file, scratch / '.numba' / m.id, shared_cache)
    stat = path.stat()
    path.write_text(text.replace(m.original, m.replacement))
    try:
        rc, out, wall = run_pytest(scratch, env_for(scratch, cache), tests or m.tests, timeout_s, first_failure)
        if show:
            print(f'----- {m.id}\n{out[-6000:]}', file=sys.stderr)
    finally:
        path.write_text(text)
        # numba keys its cache index by the source's mtime: the restored file keeps the shared cache valid
        os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
        if cache is not shared_cache:
            shutil.rmtree(cache, ignore_errors=True)
    if rc is None:
        status, detail = 'killed', f'timeout after {timeout_s:.0f} s'
    elif rc == 0:
        status, detail = 'survived', m.survivor_reason or 'no test failed'
    elif rc == 1:
        status, detail = 'killed', _first_failure(out)
    else:
        status, detail = 'killed', f'pytest exit {rc} (error): {_first_failure(out)}'
    return {'id': m.id, 'package': m.package, 'file': m.file, 'original': m.original.strip(),
            'replacement': m.replacement.strip(), 'tests': list(m.tests), 'status': status, 'detail': detail,
            'wall_s': round(wall, 1)}


def summarize(results: list[dict], equivalent: list[Mutant]) -> dict:
    packages: dict[str, dict] = {}
    for r in results:
        p = packages.setdefault(r['package'], {'mutants': 0, 'killed': 0, 'survivors': [], 'equivalent': 0})
        p['mutants'] += 1
        if r['status'] == 'killed':
            p['killed'] += 1
        else:
            p['survivors'].append({'id': r['id'], 'why': r['detail']})
    for m in equivalent:
        packages.setdefault(m.package, {'mutants': 0, 'killed': 0, 'survivors': [], 'equivalent': 0})
        packages[m.package]['equivalent'] += 1
    total = sum(p['mutants'] for p in packages.values())
    killed = sum(p['killed'] for p in packages.values())
    return {'packages': packages, 'mutants': total, 'killed': killed,
            'kill_rate': killed / total if total else float('nan'),
            'equivalent': [{'id': m.id, 'package': m.package, 'why': m.equivalent} for m in equivalent]}


def table(summary: dict) -> str:
    rows = [f'{"package":<22} {"mutants":>7} {"killed":>6} {"rate":>6}  survivors']
    for name, p in sorted(summary['packages'].items()):
        rate = f'{p["killed"] / p["mutants"]:.0%}' if p['mutants'] else '-'
        surv = ', '.join(s['id'] for s in p['survivors']) or '-'
        eq = f' (+{p["equivalent"]} equivalent, not counted)' if p['equivalent'] else ''
        rows.append(f'{name:<22} {p["mutants"]:>7} {p["killed"]:>6} {rate:>6}  {surv}{eq}')
    rows.append(f'{"total":<22} {summary["mutants"]:>7} {summary["killed"]:>6} {summary["kill_rate"]:>6.0%}')
    for _, p in sorted(summary['packages'].items()):
        for s in p['survivors']:
            rows.append(f'  survivor {s["id"]}: {s["why"]}')
    return '\n'.join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--packages', '--modules', nargs='*', default=None,
                    help='only these packages of the list (e.g. physics episode observation drr fbg motion)')
    ap.add_argument('--ids', nargs='*', default=None, help='only these mutant ids')
    ap.add_argument('--json', default=None, help='write the JSON report here ("-": stdout)')
    ap.add_argument('--timeout', type=float, default=300.0, help='seconds per mutant test run (default 300)')
    ap.add_argument('--min-kill-rate', type=float, default=0.9)
    ap.add_argument('--keep', action='store_true', help='keep the scratch copy (its path is printed)')
    ap.add_argument('--no-baseline', action='store_true', help='skip the unmutated baseline run')
    ap.add_argument('--list', action='store_true', help='print the mutant list and exit')
    ap.add_argument('--tests', nargs='*', default=None, help='run these tests instead of each mutant\'s own')
    ap.add_argument('--all-failures', action='store_true', help='do not stop a mutant\'s run at its first failure')
    ap.add_argument('--show', action='store_true', help='print the tail of each mutant\'s pytest output')
    args = ap.parse_args(argv)

    problems = validate(MUTANTS)
    if problems:
        print('mutation: the mutant list is stale:\n  ' + '\n  '.join(problems), file=sys.stderr)
        return 2
    chosen = [m for m in MUTANTS if (args.packages is None or m.package in args.packages)
              and (args.ids is None or m.id in args.ids)]
    if args.list:
        for m in chosen:
            print(f'{m.id:<40} {m.package:<12} {m.file}' + (f'  [equivalent: {m.equivalent}]' if m.equivalent else ''))
        return 0
    live = [m for m in chosen if not m.equivalent]
    equivalent = [m for m in chosen if m.equivalent]
    if not live:
        print('mutation: no mutant selected', file=sys.stderr)
        return 2
    t_start = time.monotonic()
    scratch = Path(tempfile.mkdtemp(prefix='gwnav-mutation-'))
    try:
        make_scratch(scratch)
        shared_cache = scratch / '.numba' / 'shared'
        env = env_for(scratch, shared_cache)
        check_imports(scratch, env)
        baseline = None
        if not args.no_baseline:
            tests = tuple(args.tests) if args.tests else tuple(dict.fromkeys(t for m in live for t in m.tests))
            rc, out, wall = run_pytest(scratch, env, tests, max(args.timeout, 900.0), first_failure=False)
            baseline = {'rc': rc, 'wall_s': round(wall, 1), 'tests': list(tests)}
            print(f'baseline: {len(tests)} test selections, exit {rc}, {wall:.0f} s', file=sys.stderr)
            if rc != 0:
                print(out[-4000:], file=sys.stderr)
                print('mutation: the baseline (no mutant) fails: fix the tests first', file=sys.stderr)
                return 2
        results = []
        for k, m in enumerate(live, 1):
            r = run_mutant(m, scratch, shared_cache, args.timeout, tuple(args.tests) if args.tests else None,
                           not args.all_failures, args.show)
            results.append(r)
            print(f'[{k}/{len(live)}] {r["status"]:<8} {m.id} ({r["wall_s"]:.0f} s) {r["detail"][:150]}',
                  file=sys.stderr)
        summary = summarize(results, equivalent)
        report = {'command': ' '.join([Path(sys.executable).name, 'tools/mutation/run.py'] + (argv or sys.argv[1:])),
                  'baseline': baseline, 'results': results, **summary,
                  'wall_s': round(time.monotonic() - t_start, 1)}
        print(table(summary))
        print(f'runtime {report["wall_s"]:.0f} s')
        if args.json:
            text = json.dumps(report, indent=2)
            if args.json == '-':
                print(text)
            else:
                Path(args.json).write_text(text + '\n')
        return 0 if summary['kill_rate'] >= args.min_kill_rate else 1
    finally:
        if args.keep:
            print(f'scratch copy kept: {scratch}', file=sys.stderr)
        else:
            shutil.rmtree(scratch, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
