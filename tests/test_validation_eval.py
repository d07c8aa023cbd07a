"""``gwnav policy validate`` and ``gwnav policy heldout`` (nav_policy.core.validation): the figures that choose
what ships, on validation trees other than Table I's and on the training's held-out Ys."""
import json
import subprocess
import sys

import pytest

from nav_policy.core.policies import load_policy
from nav_policy.core.validation import heldout, parse_cells, validate


def gwnav(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'guidewire_bringup.cli', 'policy', *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.unit
def test_validation_cells_parse_and_never_include_table_one_trees():
    assert parse_cells('heart:1,liver:2') == [('heart', 1), ('liver', 2)]
    with pytest.raises(ValueError, match="Table I's tree"):
        parse_cells('heart:0')
    for bad in ('ybif:1', 'heart', 'liver:x'):
        with pytest.raises(ValueError, match='bad cell'):
            parse_cells(bad)
    with pytest.raises(ValueError, match='validation condition'):
        validate(load_policy('rule'), [('heart', 1)], 1, condition='dynamic')


@pytest.mark.unit
def test_heldout_counts_the_outcomes_of_its_episodes():
    res = heldout(load_policy('rule'), 2)
    assert set(res) == {'successes', 'timeouts', 'mean_return'} and 0 <= res['successes'] + res['timeouts'] <= 2


@pytest.mark.unit
def test_bad_input_is_one_line_and_exit_2():
    for args in (('validate', 'rule', '--cells', 'liver:0'), ('validate', 'rule:x'), ('heldout', '/no/policy.zip')):
        p = gwnav(*args, timeout=120)
        assert p.returncode == 2 and p.stderr.startswith('gwnav: error: ') and p.stderr.count('\n') == 1, p.stderr


@pytest.mark.slow
def test_validate_runs_a_cell_and_reports_its_outcomes():
    p = gwnav('validate', 'rule', '--cells', 'heart:1', '--episodes', '2', '--driver', 'retry-turn')
    assert p.returncode == 0, p.stderr
    line = json.loads(p.stdout.strip().splitlines()[-1])
    cell = line['heart:1']
    assert line['driver'] == 'retry-turn' and line['of'] == 2 and line['policy'] == 'rule'
    assert cell['success'] + cell['failure'] + cell['timeout'] == 2 and line['successes'] == cell['success']


@pytest.mark.slow
def test_heldout_command_prints_one_line_per_policy_with_the_default_driver():
    p = gwnav('heldout', 'rule', 'rule:-0.5', '--episodes', '2')
    assert p.returncode == 0, p.stderr
    lines = [json.loads(x) for x in p.stdout.strip().splitlines()]
    assert [x['policy'] for x in lines] == ['rule', 'rule:-0.5']
    assert all(x['driver'] == 'retry-search-short-transit' and x['episodes'] == 2 for x in lines)
