"""scripts/junction_probe.py: the subtree it cuts out and the daughter angles it reports."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'scripts'))

from junction_probe import daughter_angles, main, subtree  # noqa: E402  (scripts/ on the path above)

from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree  # noqa: E402


def _line(start, direction, length_mm: float, step_mm: float = 1.0) -> np.ndarray:
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return np.asarray(start, float) + np.arange(0.0, length_mm + 1e-9, step_mm)[:, None] * d


def _y(good_deg: float, bad_deg: float, azimuth_deg: float) -> VesselTree:
    """A straight parent along z and two straight daughters at known angles off it and a known azimuth apart."""
    parent = _line([0, 0, 0], [0, 0, 1], 20.0)
    end = parent[-1]

    def daughter(off_deg: float, az_deg: float) -> np.ndarray:
        a, b = math.radians(off_deg), math.radians(az_deg)
        return _line(end, [math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)], 15.0)
    branches = (Branch(0, None, parent, 2.0), Branch(1, 0, daughter(good_deg, 0.0), 1.8),
                Branch(2, 0, daughter(bad_deg, azimuth_deg), 1.8),
                Branch(3, 1, _line(daughter(good_deg, 0.0)[-1], [1, 0, 1], 10.0), 1.5))
    return VesselTree('y', Insertion(parent[0], [0, 0, 1]), branches, (Target('T', 3, branches[3].points[-2]),))


@pytest.mark.numerical
def test_daughter_angles_of_a_known_y():
    got = daughter_angles(_y(35.0, 60.0, 140.0), 0, 1, 2)
    assert got['good_deg'] == pytest.approx(35.0, abs=0.5)
    assert got['bad_deg'] == pytest.approx(60.0, abs=0.5)
    assert got['azimuth_deg'] == pytest.approx(140.0, abs=0.5)


@pytest.mark.unit
def test_subtree_reroots_and_renumbers():
    tree = _y(35.0, 60.0, 140.0)
    sub, new = subtree(tree, 1, targets=tree.targets)
    assert new == {1: 0, 3: 1}
    assert [b.parent for b in sub.branches] == [None, 0]
    np.testing.assert_allclose(sub.insertion.point, tree.branch(1).points[0])
    assert sub.target('T').branch == 1
    only, _ = subtree(tree, 0, keep_only={0, 1, 2})
    assert len(only.branches) == 3


@pytest.mark.unit
def test_bad_arguments_are_one_line_errors(capsys):
    with pytest.raises(SystemExit) as exc:
        main(['sweep', '--anatomy', 'heart', '--parent', '1', '--good', '4', '--bad', '4'])
    assert exc.value.code == 2
    assert 'two different daughters' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(['subtree', '--anatomy', 'heart', '--target', 'T4', '--roots', '2', '--controllers', 'rule'])
    assert 'not on the path' in capsys.readouterr().err
