"""scripts/validation_eval.py: validation trees other than Table I's, and one real cell."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'scripts'))

from validation_eval import main, parse_cells  # noqa: E402  (scripts/ on the path above)


@pytest.mark.unit
def test_validation_cells_parse_and_never_include_table_one_trees():
    assert parse_cells('heart:1,liver:2') == [('heart', 1), ('liver', 2)]
    with pytest.raises(ValueError, match="Table I's tree"):
        parse_cells('heart:0')
    for bad in ('ybif:1', 'heart', 'liver:x'):
        with pytest.raises(ValueError, match='bad cell'):
            parse_cells(bad)


@pytest.mark.slow
def test_validation_eval_runs_a_cell_and_reports_its_outcomes(capsys):
    assert main(['rule', '--cells', 'heart:1', '--episodes', '2', '--driver', 'retry-turn']) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    cell = line['heart:1']
    assert line['driver'] == 'retry-turn' and line['of'] == 2
    assert cell['success'] + cell['failure'] + cell['timeout'] == 2 and line['successes'] == cell['success']
    with pytest.raises(SystemExit):
        main(['rule', '--cells', 'liver:0'])
