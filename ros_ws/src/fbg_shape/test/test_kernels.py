"""The compiled kernels of the reconstruction (fbg_shape.core.kernels) against their numpy twins, on the inputs a
reconstruction gives them: a 'mechanics' field of the heart wire (rest profile, stiffness step) and the
lumen's Jacobian on a bent wire."""
import numpy as np
import pytest

from fbg_shape.core import kernels
from fbg_shape.core.lumen import lumen_jacobian_numpy
from fbg_shape.core.mechanics import WIRES, MechanicsField, hat_integrals_numpy
from fbg_shape.core.reconstruct import ReferencePose, integrate_darboux, integrate_darboux_numpy
from fbg_shape.core.so3 import exp_map

TIP_ARC_MM = 120.0


def _field() -> MechanicsField:
    rng = np.random.default_rng(3)
    centres = TIP_ARC_MM - 2.5 - 5.0 * np.arange(20)[::-1]
    kappa = rng.normal(0.0, 0.05, (20, 2))
    kappa[-1] += (0.3, 0.1)                     # the tip grating reads the J
    return MechanicsField(centres, kappa, 4.0, TIP_ARC_MM, WIRES['heart'], start_mm=10.0)


@pytest.mark.unit
def test_compiled_mechanics_curvature_matches_numpy():
    field = _field()
    s = np.concatenate([np.linspace(0.0, TIP_ARC_MM + 1.0, 5001), field.breakpoints, [TIP_ARC_MM]])
    assert np.allclose(field.curvature(s), field.curvature_numpy(s), atol=1e-13)
    # the rest profile is in it: at the tip's last cell the curvature is the J's 0.38 /mm plus the moment
    assert np.linalg.norm(field.curvature([TIP_ARC_MM - 1.0])) > 0.3


@pytest.mark.unit
def test_compiled_integration_matches_numpy():
    field = _field()
    ref = ReferencePose(10.0, np.array([1.0, 2.0, 3.0]), exp_map(np.array([[0.2, -0.4, 0.9]]))[0])
    grid = np.unique(np.concatenate([np.linspace(10.0, TIP_ARC_MM, 221), field.breakpoints[
        (field.breakpoints > 10.0) & (field.breakpoints < TIP_ARC_MM)]]))
    pos, frames = integrate_darboux(field, grid, ref)
    pos0, frames0 = integrate_darboux_numpy(field, grid, ref)
    assert np.allclose(pos, pos0, atol=1e-10) and np.allclose(frames, frames0, atol=1e-12)


@pytest.mark.unit
def test_compiled_hat_integrals_match_numpy():
    rng = np.random.default_rng(5)
    knots = np.sort(rng.uniform(0.0, 100.0, 31))
    x = rng.uniform(-10.0, 110.0, 300)
    assert np.allclose(kernels.hat_integrals(knots, x), hat_integrals_numpy(knots, x), atol=1e-12)


@pytest.mark.unit
def test_compiled_lumen_jacobian_matches_numpy():
    rng = np.random.default_rng(11)
    n, nz = 90, 17
    frames = exp_map(np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0))
    pos = np.cumsum(frames[:, :, 2], axis=0)
    b = rng.normal(0.0, 1.0, (n - 1, nz))
    rows = np.sort(rng.choice(np.arange(1, n), 40, replace=False))
    normal = rng.normal(0.0, 1.0, (40, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    got = kernels.lumen_jacobian(b, frames, pos, rows, normal)
    assert got.shape == (40, 2 * nz)
    assert np.allclose(got, lumen_jacobian_numpy(b, frames, pos, rows, normal), atol=1e-10)
