"""The mutant list of the on-demand mutation check (tools/mutation) is valid against the code as it is now.

Every mutant's original text must occur exactly once in its file: when the code changes under a mutant, this test
fails and the list is updated, instead of the check silently planting nothing (or planting in the wrong place).
"""
import importlib.util
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / 'tools' / 'mutation'

#: what issue 42 asks the check to cover, and how much
REQUIRED_PACKAGES = {'physics', 'episode', 'observation', 'imaging', 'fbg', 'motion'}
MIN_MUTANTS = 30


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='module')
def tool():
    sys.path.insert(0, str(TOOLS))
    try:
        mutants = _load('mutants')
        run = _load('run')
        yield mutants, run
    finally:
        sys.path.remove(str(TOOLS))
        for name in ('mutants', 'run'):
            sys.modules.pop(name, None)


@pytest.mark.unit
def test_every_mutant_plants_exactly_one_line_that_exists_once(tool):
    mutants, run = tool
    assert run.validate(mutants.MUTANTS) == []


@pytest.mark.unit
def test_the_list_covers_the_core_modules(tool):
    mutants, _ = tool
    live = [m for m in mutants.MUTANTS if not m.equivalent]
    assert len(live) >= MIN_MUTANTS
    assert {m.package for m in live} >= REQUIRED_PACKAGES
    assert all(m.package in REQUIRED_PACKAGES for m in mutants.MUTANTS)
    # fbg covers both the simulated sensor and the reconstruction
    fbg_files = {m.file for m in live if m.package == 'fbg'}
    assert any('sensors/fbg.py' in f for f in fbg_files) and any('fbg_shape/core/' in f for f in fbg_files)


@pytest.mark.unit
def test_validation_catches_a_stale_or_ambiguous_mutant(tool):
    mutants, run = tool
    good = mutants.MUTANTS[0]
    stale = mutants.Mutant('x.stale', 'physics', good.file, 'this text is not in the file', 'y', good.tests)
    twice = mutants.Mutant('x.twice', 'physics', good.file, 'import', 'imp0rt', good.tests)
    two_lines = mutants.Mutant('x.two', good.package, good.file, good.original, 'a\nb', good.tests)
    missing = mutants.Mutant('x.file', 'physics', 'no/such/file.py', 'a', 'b', good.tests)
    problems = run.validate([stale, twice, two_lines, missing])
    assert len(problems) == 4, problems
    assert problems[0].startswith('x.stale: original text occurs 0 times')
    assert problems[1].startswith('x.twice: original text occurs') and 'occurs 1 times' not in problems[1]
    assert problems[2].startswith('x.two: changes more than one line')
    assert problems[3].startswith('x.file: no/such/file.py does not exist')


@pytest.mark.unit
def test_kernel_dependents_follow_the_kernel_imports(tool):
    """A kernel mutant's numba cache drops the compiled functions of every kernel file importing the mutated one."""
    mutants, _ = tool
    stems = {Path(f).stem: f for f in mutants.KERNEL_FILES}
    for stem in stems:
        importers = {other for other, p in stems.items()
                     if re.search(rf'^from guidewire_sim\.core\.physics\.{stem} import', (REPO / p).read_text(),
                                  re.M)}
        assert set(mutants.KERNEL_DEPENDENTS[stem]) == importers | {stem}
    core = REPO / 'ros_ws/src/guidewire_sim/guidewire_sim/core'
    njit_files = {str(p.relative_to(REPO)) for p in core.rglob('*.py') if '@njit' in p.read_text()}
    assert njit_files == set(mutants.KERNEL_FILES)
