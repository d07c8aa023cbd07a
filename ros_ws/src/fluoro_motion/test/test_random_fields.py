"""Random diffeomorphic fields (paper II-B.2): scaling and squaring against analytic and ODE flows, Jacobians,
the sampling distribution, the positivity check and its counters."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.linalg import expm

from fluoro_motion.core.random_fields import (
    GridFlow,
    KernelParameters,
    RandomFieldConfig,
    RandomFieldGenerator,
    kernel_sum,
    place_control_points,
    random_rotation,
    sample_kernel_parameters,
)
from guidewire_sim.core.imaging.drr import GridSpec

# ---- tolerances
LINEAR_REL = 2e-3      #: scaling and squaring (7 squarings) vs expm for a linear field, relative to max |u|
ODE_REL = 0.02         #: vs RK4 integration of the analytic Gaussian velocity, relative to max |u| (4 mm grid)
JACOBIAN_ABS = 2e-3    #: central-difference Jacobian of a linear map vs exp(trace A)

torch.set_num_threads(1)


@pytest.fixture(scope='module')
def grid():
    return GridSpec((-100.0, -100.0, -100.0), (4.0, 4.0, 4.0), (51, 51, 51))


def interior(grid: GridSpec, margin_mm: float) -> torch.Tensor:
    p = torch.tensor(grid.points_mm())
    lo = torch.tensor(grid.origin_mm) + margin_mm
    hi = torch.tensor(grid.origin_mm) + torch.tensor([(n - 1) * s for n, s in zip(grid.shape_xyz, grid.spacing_mm)]
                                                     ) - margin_mm
    return ((p >= lo) & (p <= hi)).all(-1)


@pytest.mark.numerical
def test_scaling_and_squaring_of_a_linear_field(grid):
    """v(x) = A x has the flow exp(A) x: u = (expm(A) - I) x exactly (trilinear reproduces linear fields)."""
    a = np.array([[0.10, -0.25, 0.05], [0.20, -0.05, 0.10], [-0.05, 0.15, 0.08]])
    flow = GridFlow(grid)
    x = flow.points_mm.double()
    v = (x @ torch.tensor(a).T).permute(3, 0, 1, 2).float()
    u = flow.exp(v, 7).permute(1, 2, 3, 0).double()
    want = x @ torch.tensor(expm(a) - np.eye(3)).T
    inside = interior(grid, 40.0)                  # beyond |u| of the border, where padding clamps
    err = float((u - want)[inside].norm(dim=-1).max())
    assert err < LINEAR_REL * float(want[inside].norm(dim=-1).max()), err
    # one Euler step (no squaring) is measurably worse: the test can tell
    assert float((flow.exp(v, 0).permute(1, 2, 3, 0).double() - want)[inside].norm(dim=-1).max()) > 20 * err
    jac = flow.jacobian_determinant(u.permute(3, 0, 1, 2).float())
    assert float((jac[inside] - np.exp(np.trace(a))).abs().max()) < JACOBIAN_ABS


@pytest.mark.numerical
def test_scaling_and_squaring_matches_ode_integration(grid):
    """Gaussian-kernel velocity: the grid flow vs RK4 of the analytic velocity, point by point."""
    params = KernelParameters(np.array([[10.0, -5.0, 0.0], [-30.0, 20.0, 15.0]]),
                              np.array([[1.0, 0.5, -0.8], [-0.6, 1.0, 0.4]]),
                              np.stack([np.diag([30.0, 25.0, 35.0]) ** 2, np.diag([28.0, 40.0, 30.0]) ** 2]), 1.0)
    flow = GridFlow(grid)
    scale = 12.0                                   # mm
    v = (kernel_sum(params, flow.points_mm) * scale).permute(3, 0, 1, 2).contiguous()
    u = flow.exp(v, 7).permute(1, 2, 3, 0)
    rng = np.random.default_rng(3)
    idx = rng.integers(8, 43, size=(60, 3))
    x0 = flow.points_mm[idx[:, 0], idx[:, 1], idx[:, 2]].double()

    def vel(x):
        return kernel_sum(params, x) * scale
    x = x0.clone()
    n = 200
    for _ in range(n):                             # RK4 on dx/dt = v(x), t in [0, 1]
        k1 = vel(x)
        k2 = vel(x + 0.5 / n * k1)
        k3 = vel(x + 0.5 / n * k2)
        k4 = vel(x + 1.0 / n * k3)
        x = x + (k1 + 2 * k2 + 2 * k3 + k4) / (6 * n)
    want = x - x0
    got = u[idx[:, 0], idx[:, 1], idx[:, 2]].double()
    umax = float(want.norm(dim=1).max())
    assert umax > 5.0
    assert float((got - want).norm(dim=1).max()) < ODE_REL * umax


@pytest.mark.unit
def test_sampling_distribution_and_reproducibility():
    cfg = RandomFieldConfig(control_points=(4, 8), min_distance_mm=35.0, sigma_mm=(20.0, 60.0))
    lo, hi = np.array([-90.0, -80.0, -70.0]), np.array([90.0, 80.0, 70.0])
    scales = []
    for seed in range(40):
        p = sample_kernel_parameters(cfg, lo, hi, np.random.default_rng(seed))
        q = sample_kernel_parameters(cfg, lo, hi, np.random.default_rng(seed))
        assert np.array_equal(p.centers_mm, q.centers_mm) and p.scale == q.scale
        n = len(p.centers_mm)
        assert 1 <= n <= 8 and np.all(p.centers_mm >= lo) and np.all(p.centers_mm <= hi)
        d = np.linalg.norm(p.centers_mm[:, None] - p.centers_mm[None], axis=-1)
        assert np.all(d[~np.eye(n, dtype=bool)] >= 35.0)
        for cov in p.covariances_mm2:
            np.testing.assert_allclose(cov, cov.T, atol=1e-9)
            ev = np.linalg.eigvalsh(cov)
            assert ev.min() >= 20.0 ** 2 - 1e-6 and ev.max() <= 60.0 ** 2 + 1e-6
        scales.append(p.scale)
    assert min(scales) < -0.5 and max(scales) > 0.5 and all(-1 <= s <= 1 for s in scales)
    r = random_rotation(np.random.default_rng(0))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # min-distance rejection gives up after its tries instead of looping
    pts = place_control_points(50, lo, hi, 150.0, np.random.default_rng(1), tries=500)
    assert 1 <= len(pts) < 50


@pytest.mark.numerical
def test_generated_fields_are_diffeomorphic_and_scaled():
    grid = GridSpec((-120.0, -120.0, -120.0), (8.0, 8.0, 8.0), (31, 31, 31))
    lo, hi = np.full(3, -60.0), np.full(3, 60.0)
    cfg = RandomFieldConfig(max_amplitude_mm=20.0)
    gen = RandomFieldGenerator(grid, lo, hi, cfg)
    rng = np.random.default_rng(11)
    for _ in range(6):
        f = gen.sample(rng)
        assert f.min_jacobian >= cfg.min_jacobian
        assert float(gen.flow.jacobian_determinant(f.dvf.values).min()) == pytest.approx(f.min_jacobian)
        v = gen.velocity(f.params)
        vmax = float(v.permute(1, 2, 3, 0)[gen._in_region].norm(dim=-1).max())
        assert vmax == pytest.approx(abs(f.params.scale) * 20.0, rel=1e-4)      # max |v| over the box = |s| A
        assert f.max_displacement_mm < 1.5 * 20.0
    again = RandomFieldGenerator(grid, lo, hi, cfg).sample(np.random.default_rng(11))
    first = RandomFieldGenerator(grid, lo, hi, cfg).sample(np.random.default_rng(11))
    assert torch.equal(again.dvf.values, first.dvf.values)


@pytest.mark.numerical
def test_folding_fields_are_redrawn_or_scaled_down_and_counted():
    """Narrow kernels with a large amplitude, integrated by one Euler step (no squaring), fold: the generator must
    not return them."""
    grid = GridSpec((-60.0, -60.0, -60.0), (4.0, 4.0, 4.0), (31, 31, 31))
    cfg = RandomFieldConfig(control_points=(6, 6), min_distance_mm=10.0, sigma_mm=(5.0, 6.0),
                            max_amplitude_mm=30.0, max_attempts=2, min_jacobian=0.1, squaring_steps=0)
    gen = RandomFieldGenerator(grid, np.full(3, -30.0), np.full(3, 30.0), cfg)
    rng = np.random.default_rng(0)
    fields = [gen.sample(rng) for _ in range(4)]
    assert gen.stats['redraws'] + gen.stats['halvings'] > 0
    assert gen.stats['redraws'] == sum(f.redraws for f in fields)
    for f in fields:
        assert f.min_jacobian >= 0.1
        assert float(gen.flow.jacobian_determinant(f.dvf.values).min()) >= 0.1


@pytest.mark.unit
@pytest.mark.parametrize('kwargs', [dict(control_points=(0, 3)), dict(control_points=(5, 2)), dict(sigma_mm=(0, 1)),
                                    dict(max_amplitude_mm=-1.0), dict(min_jacobian=0.0), dict(squaring_steps=40)])
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError):
        dataclasses.replace(RandomFieldConfig(), **kwargs)


@pytest.mark.unit
def test_bad_region_raises():
    grid = GridSpec((0.0, 0.0, 0.0), (8.0, 8.0, 8.0), (4, 4, 4))
    with pytest.raises(ValueError):
        RandomFieldGenerator(grid, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        RandomFieldGenerator(grid, np.full(3, 100.0), np.full(3, 200.0))


@pytest.mark.numerical
def test_velocity_weight_keeps_static_tissue_still():
    """Zero weight on the x < 0 half: no motion there beyond the flow's reach, motion on the other half, the
    normalisation taken after the weighting."""
    grid = GridSpec((-120.0, -120.0, -120.0), (8.0, 8.0, 8.0), (31, 31, 31))
    x = grid.points_mm()[..., 0]
    weight = np.clip((x - 0.0) / 24.0, 0.0, 1.0)                      # 0 for x <= 0, 1 beyond 24 mm
    cfg = RandomFieldConfig(max_amplitude_mm=20.0)
    gen = RandomFieldGenerator(grid, np.full(3, -60.0), np.full(3, 60.0), cfg, velocity_weight=weight)
    rng = np.random.default_rng(4)
    for _ in range(3):
        f = gen.sample(rng)
        u = f.dvf.values.norm(dim=0).numpy()
        reach = f.max_displacement_mm + 8.0
        assert u[x < -reach].max() < 1e-4
        assert u[x > 30.0].max() > 0.2 * abs(f.params.scale) * 20.0
        v = gen.velocity(f.params).permute(1, 2, 3, 0)[gen._in_region].norm(dim=-1).max()
        assert float(v) == pytest.approx(abs(f.params.scale) * 20.0, rel=1e-4)
    with pytest.raises(ValueError, match='velocity_weight'):
        RandomFieldGenerator(grid, np.full(3, -60.0), np.full(3, 60.0), cfg, velocity_weight=weight[:, :, :5])
    with pytest.raises(ValueError, match='velocity_weight'):
        RandomFieldGenerator(grid, np.full(3, -60.0), np.full(3, 60.0), cfg, velocity_weight=2.0 * weight)
