"""The random smooth motion of procedural trees (issue 38): smooth, bounded, pinned at the introducer, no fold."""
import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.motion import jacobian_determinant
from guidewire_sim.core.anatomy.random_motion import RandomMotionConfig, RandomSmoothField, random_motion
from guidewire_sim.core.anatomy.random_trees import tree_for_split


@pytest.mark.numerical
@pytest.mark.parametrize('index', range(6))
def test_the_field_is_bounded_pinned_and_does_not_fold(index):
    tree = tree_for_split('train', index)
    rng = np.random.default_rng(index)
    field = RandomSmoothField(tree, rng)
    pts = tree.all_points()
    times = np.linspace(0.0, 2.0 * field.period_s, 41)
    disp = np.array([np.linalg.norm(field.displacement(pts, t), axis=1).max() for t in times])
    bound = field.bound_on(pts)
    assert disp.max() <= bound + 1e-9 <= field.max_displacement_mm + 1e-9
    assert disp.max() > 0.05 * field.amplitudes_mm.min()        # it moves
    ins = np.asarray(tree.insertion.point, float)[None]
    assert max(np.linalg.norm(field.displacement(ins, t)) for t in times) < 1e-12      # the sheath is still
    for t in times[::5]:
        assert jacobian_determinant(field, pts, t).min() > 0.5
    # periodic in the drawn period
    np.testing.assert_allclose(field.displacement(pts, 0.3), field.displacement(pts, 0.3 + field.period_s),
                               atol=1e-9)


@pytest.mark.unit
def test_draws_are_seeded_and_both_waveforms_occur():
    tree = tree_for_split('train', 0)
    a = RandomSmoothField(tree, np.random.default_rng(5))
    b = RandomSmoothField(tree, np.random.default_rng(5))
    np.testing.assert_array_equal(a.centres_mm, b.centres_mm)
    assert a.period_s == b.period_s and a.waveform == b.waveform
    kinds = {RandomSmoothField(tree, np.random.default_rng(s)).waveform for s in range(30)}
    assert kinds == {'sine', 'cardiac'}
    cardiac = next(f for f in (RandomSmoothField(tree, np.random.default_rng(s)) for s in range(30))
                   if f.waveform == 'cardiac')
    w = np.array([cardiac.weights(t) for t in np.linspace(0, cardiac.period_s, 50)])
    assert w.min() >= -1 - 1e-12 and w.max() <= 1 + 1e-12 and w.max() - w.min() > 1.5
    motion = random_motion(tree, np.random.default_rng(1))
    assert motion.points_at(0.0).shape == tree.all_points().shape


@pytest.mark.unit
def test_config_validation():
    for kwargs in ({'modes': (0, 2)}, {'modes': (3, 2)}, {'amplitude_mm': (2.0, 1.0)},
                   {'amplitude_mm': (1.0, 20.0)}, {'period_s': (0.0, 1.0)}, {'pin_radius_mm': -1.0},
                   {'cardiac_probability': 1.5}, {'width_mm': (math.nan, 10.0)}):
        with pytest.raises(ValueError):
            RandomMotionConfig(**kwargs)
