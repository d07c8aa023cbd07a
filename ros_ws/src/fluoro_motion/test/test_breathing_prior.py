"""The breathing prior's training fields (issue 40) against the simulator's own respiratory model."""
import dataclasses

import numpy as np
import pytest
import torch

from fluoro_motion.core.breathing_prior import BreathingPrior, BreathingPriorConfig
from guidewire_sim.core.anatomy.motion_models import BreathingConfig, BreathingField
from guidewire_sim.core.imaging.drr import GridSpec

torch.set_num_threads(1)
FLOAT32_MM = 1e-4           # the field is stored float32 (mm)


@pytest.fixture(scope='module')
def grid():
    # 16 mm nodes over the liver and the ribs around it
    return GridSpec((-120.0, -140.0, -360.0), (16.0, 16.0, 16.0), (16, 16, 16))


def _collapsed(**over):
    """A prior whose spatial draws are the simulator's defaults (falloffs 15, anisotropy (1, 0.8, 0.4))."""
    d = BreathingConfig()
    kwargs = dict(probability=1.0, weight_maps=1, bone_falloff_mm=(d.bone_falloff_mm,) * 2,
                  skin_falloff_mm=(d.skin_falloff_mm,) * 2, anisotropy_lr=(1.0, 1.0),
                  inferior_gain=(d.inferior_gain,) * 2, superior_gain=(d.superior_gain,) * 2,
                  superior_falloff_mm=(d.superior_falloff_mm,) * 2, perturbation_probability=0.0,
                  lag_fraction=(0.0, 0.0), lujan_n=(2,))
    return BreathingPriorConfig(**{**kwargs, **over})


@pytest.mark.numerical
def test_a_prior_field_is_the_simulators_breathing_field(grid):
    prior = BreathingPrior(grid, _collapsed(), seed=0)
    rng = np.random.default_rng(0)
    points = grid.points_mm().reshape(-1, 3)
    for _ in range(3):
        dvf, rec = prior.sample(rng)
        amp = np.asarray(rec['amplitude_mm'])
        d = np.asarray(rec['dome_displacement_mm'])
        # the simulator's field with these amplitudes, at the time whose weights give d (no lag: one level)
        field = BreathingField.from_ct(config=BreathingConfig(amplitude_mm=tuple(amp)))
        level = d / amp + field.config.ct_level
        assert np.allclose(level, level[2], atol=1e-9) and 0.0 <= level[2] <= 1.0
        expected = np.einsum('k,knj->nj', d / amp, field.modes(points))
        got = dvf.values.numpy().reshape(3, -1).T
        assert np.abs(got - expected).max() < FLOAT32_MM
        assert np.abs(expected).max() > 1.0          # the liver does move
        # the bones stay: the largest motion is inferior at the dome, none far below the liver
        assert np.abs(got[:, 2]).max() >= 0.5 * abs(d[2])


def test_draws_cover_the_ranges_and_lags_decouple_the_axes(grid):
    prior = BreathingPrior(grid, _collapsed(lag_fraction=(-0.2, 0.2)), seed=1)
    rng = np.random.default_rng(1)
    recs = [prior.sample(rng)[1] for _ in range(200)]
    amp = np.array([r['amplitude_mm'] for r in recs])
    d = np.array([r['dome_displacement_mm'] for r in recs])
    assert (amp[:, 0] < 0).any() and (amp[:, 0] > 0).any() and np.all(np.abs(amp[:, 0]) <= 5.0)
    assert np.all((amp[:, 2] <= -4.0) & (amp[:, 2] >= -30.0))
    # with lags the axes' breathing levels differ (hysteresis); the CT is beyond inhale: every axis displaced
    levels = d / amp + BreathingConfig().ct_level
    assert np.abs(levels[:, 1] - levels[:, 2]).max() > 0.1
    assert np.all(np.abs(d[:, 2]) >= 0.55 * np.abs(amp[:, 2]) - 1e-9)


def test_perturbation_adds_a_scaled_field_and_a_folding_one_is_dropped(grid):
    base = _collapsed()
    bump = torch.zeros(3, *grid.shape_zyx)
    bump[0] = 1.0
    calls = []

    def perturb(rng):
        calls.append(1)
        from guidewire_sim.core.imaging.drr import DisplacementGrid
        return DisplacementGrid(bump, grid)

    plain, _ = BreathingPrior(grid, base, seed=2).sample(np.random.default_rng(5))
    kept, rec = BreathingPrior(grid, dataclasses.replace(base, perturbation_probability=1.0), seed=2,
                               perturb=perturb, jacobian=lambda u: 1.0).sample(np.random.default_rng(5))
    assert calls and 0.1 <= rec['perturbed'] <= 0.3
    # the same breathing draw (the perturbation's draws come after it) plus scale * the bump
    assert torch.allclose(kept.values - plain.values, rec['perturbed'] * bump, atol=FLOAT32_MM)
    dropped, rec = BreathingPrior(grid, dataclasses.replace(base, perturbation_probability=1.0), seed=2,
                                  perturb=perturb, jacobian=lambda u: -1.0).sample(np.random.default_rng(5))
    assert rec['perturbed'] == 0.0 and torch.equal(dropped.values, plain.values)


@pytest.mark.parametrize('kwargs', [dict(probability=1.5), dict(amplitude_is_mm=(10.0, 5.0)), dict(lujan_n=()),
                                    dict(weight_maps=0), dict(lag_fraction=(0.0, float('nan'))),
                                    dict(min_jacobian=0.0)])
def test_config_rejects(kwargs):
    with pytest.raises(ValueError):
        BreathingPriorConfig(**kwargs)
