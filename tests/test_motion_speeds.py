"""scripts/motion_speeds.py: point speeds by finite differences, checked on motions of known speed."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'scripts'))

from motion_speeds import main, point_speeds_mm_s  # noqa: E402  (scripts/ on the path above)


class _Rotating:
    """Points on a circle of radius r_mm turning at omega_rad_s about z: speed omega * r exactly (a chord
    underestimates it by 1 - (omega dt)^2 / 24)."""

    def __init__(self, r_mm: float, omega_rad_s: float) -> None:
        self.r, self.w = r_mm, omega_rad_s
        self.phase = np.linspace(0.0, 2 * np.pi, 7, endpoint=False)

    def points_at(self, t_s: float) -> np.ndarray:
        a = self.phase + self.w * t_s
        return np.stack([self.r * np.cos(a), self.r * np.sin(a), np.full_like(a, 5.0)], axis=1)


@pytest.mark.numerical
def test_point_speeds_of_a_rigid_rotation_are_omega_r():
    v = point_speeds_mm_s(_Rotating(10.0, 2 * np.pi), duration_s=1.0, step_s=0.005)
    assert v.shape == (200, 7)
    dt_angle = 2 * np.pi * 0.005
    exact_chord = 10.0 * 2 * np.sin(dt_angle / 2) / 0.005
    np.testing.assert_allclose(v, exact_chord, rtol=1e-9)
    assert abs(v.mean() - 20 * np.pi) / (20 * np.pi) < 1e-3


@pytest.mark.unit
@pytest.mark.parametrize('argv', [['--subsets', '0'], ['--step-s', '0'], ['--periods', '-1'],
                                  ['--step-s', '5', '--duration-s', '4']])
def test_motion_speeds_rejects_bad_arguments(argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2


@pytest.mark.numerical
def test_training_y_speeds_scale_as_one_over_the_period():
    from guidewire_sim.core.anatomy.procedural import ShapeVariation, ShapeVariationConfig
    from nav_policy.core.scenarios import ProceduralScenarios
    subset = ProceduralScenarios().shapes.sample_subset(np.random.default_rng(5))
    fast, slow = (point_speeds_mm_s(ShapeVariation(subset, ShapeVariationConfig(period_s=p, seed=11)), p, p / 100)
                  for p in (1.0, 3.0))
    assert fast.max() > 0.1
    np.testing.assert_allclose(slow, fast / 3.0, rtol=1e-9, atol=1e-9)
