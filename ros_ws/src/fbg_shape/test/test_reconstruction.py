"""Shape reconstruction from FBG readings against analytic curves (independent of the simulator): round trips
(circle, helix, torsion-free helix), the integrator's order, the least-squares noise, malformed input and
dropped gratings."""
import math

import numpy as np
import pytest

from fbg_shape.core.fibre import FibreCalibration, fit_gratings
from fbg_shape.core.reconstruct import (
    ReconstructionConfig,
    ReferencePose,
    integrate_darboux,
    reconstruct_shape,
)
from fbg_shape.core.so3 import angle_between, exp_map, log_map
from guidewire_sim.core.sensors.fbg import FibreLayout, bragg_shift_pm, core_strain

TOL = {
    'exact_mm': 1e-8,          # constant curvature / constant Darboux vector: exact up to round-off
    'exact_rad': 1e-9,
    'magnus_h025_mm': 1e-6,    # analytic varying field, 0.25 mm steps (4th order)
    'linear_1mm_mm': 0.03,     # torsion-free helix over 120 mm, 1 mm gratings, linear interpolation
    'cubic_1mm_mm': 1e-3,
    'kappa_noise_rel': 0.03,   # least-squares curvature noise vs its analytic value (20,000 gratings)
}


def _helix(a, b, s):
    """Circular helix (radius a, pitch 2 pi b) by arc length: positions, Frenet T, N, B, curvature, torsion."""
    c = math.hypot(a, b)
    u = np.asarray(s, float) / c
    x = np.column_stack([a * np.cos(u), a * np.sin(u), b * u])
    t = np.column_stack([-a * np.sin(u), a * np.cos(u), np.full_like(u, b)]) / c
    n = np.column_stack([-np.cos(u), -np.sin(u), 0 * u])
    return x, t, n, np.cross(t, n), a / c ** 2, b / c ** 2


def _shifts(layout, kappa, twist, tip_mm, arc, axial=2e-4, temperature_k=12.0):
    """Bragg shifts of the gratings at ``arc`` from curvature (G, 2) and twist (G,), with common mode added."""
    d = tip_mm - arc
    eps = core_strain(kappa, twist, np.full(len(arc), axial), d, layout)
    return bragg_shift_pm(eps, np.full(len(arc), temperature_k) + 0.01 * arc, layout)


def _layout(spacing_mm, length_mm, **kw):
    return FibreLayout(tuple(np.arange(0.0, length_mm + 1e-9, spacing_mm)), grating_length_mm=0.0, **kw)


def _arc(layout, length_mm):
    return length_mm - np.asarray(layout.grating_tip_distance_mm)[::-1]


# --------------------------------------------------------------------------- round trips
@pytest.mark.numerical
@pytest.mark.parametrize('direction_deg', [0.0, 75.0, 200.0])
def test_circle_arc_round_trip_is_exact(direction_deg):
    """A planar arc bending towards cos(a) f1 + sin(a) f2, with axial strain and a temperature gradient."""
    kappa, length = 0.05, 100.0
    lay = _layout(5.0, length)
    arc = _arc(lay, length)
    phi = math.radians(direction_deg)
    k = np.tile([kappa * math.cos(phi), kappa * math.sin(phi)], (len(arc), 1))
    shift = _shifts(lay, k, np.zeros(len(arc)), length, arc)
    frame0 = exp_map(np.array([[0.3, -0.2, 0.9]]))[0]
    ref = ReferencePose(0.0, np.array([1.0, 2.0, 3.0]), frame0)
    s_out = np.linspace(0.0, length, 41)
    est = reconstruct_shape(shift, arc, FibreCalibration.from_layout(lay), ref, length, output_arc_mm=s_out)
    # the arc in the reference frame: bends in the (t, n) plane, n = cos(a) f1 + sin(a) f2
    nrm = frame0 @ np.array([math.cos(phi), math.sin(phi), 0.0])
    t0 = frame0[:, 2]
    expect = (ref.position_mm + np.sin(kappa * s_out)[:, None] / kappa * t0
              + (1 - np.cos(kappa * s_out))[:, None] / kappa * nrm)
    assert np.abs(est.position_at(s_out) - expect).max() < TOL['exact_mm']
    tip_t = math.cos(kappa * length) * t0 + math.sin(kappa * length) * nrm
    assert angle_between(est.tip_tangent, tip_t) < TOL['exact_rad']
    assert np.allclose(est.tip_curvature_vector_per_mm, kappa * (math.cos(kappa * length) * nrm
                                                                 - math.sin(kappa * length) * t0), atol=1e-9)
    # the common mode (axial strain + temperature in strain units) is found and removed exactly
    common = 2e-4 + lay.kelvin_to_pm / lay.strain_to_pm * (12.0 + 0.01 * arc)
    assert np.allclose(est.fit.common_mode, common, rtol=1e-10)
    assert np.abs(est.fit.curvature_per_mm - k).max() < 1e-12
    assert est.dropped_gratings == () and est.max_gap_mm == pytest.approx(5.0)


@pytest.mark.numerical
def test_twisted_helix_round_trip_with_spun_cores_is_exact():
    """Fibre frame = Frenet frame (N, B, T): constant body rate (0, kappa, tau); the twist is measured by the
    helical cores and the centre core, and integrated."""
    length = 120.0
    lay = _layout(2.0, length, spin_rad_per_mm=0.5)
    arc = _arc(lay, length)
    x, t, n, b, kappa, tau = _helix(8.0, 5.0, np.concatenate([[0.0], arc, [length]]))
    shift = _shifts(lay, np.tile([kappa, 0.0], (len(arc), 1)), np.full(len(arc), tau), length, arc)
    ref = ReferencePose(0.0, x[0], np.column_stack([n[0], b[0], t[0]]))
    est = reconstruct_shape(shift, arc, FibreCalibration.from_layout(lay), ref, length,
                            ReconstructionConfig(twist=True), output_arc_mm=arc)
    assert np.abs(est.position_at(arc) - x[1:-1]).max() < TOL['exact_mm']
    assert angle_between(est.tip_tangent, t[-1]) < TOL['exact_rad']
    assert angle_between(est.frames[-1][:, 0], n[-1]) < TOL['exact_rad']          # the roll too
    assert np.allclose(est.fit.twist_per_mm, tau, atol=1e-10)
    # without the twist the bending direction drifts: a real error
    wrong = reconstruct_shape(shift, arc, FibreCalibration.from_layout(lay), ref, length)
    assert np.linalg.norm(wrong.tip_position_mm - x[-1]) > 10.0


@pytest.mark.numerical
def test_torsion_free_helix_converges_with_grating_spacing():
    """A torsion-free fibre on a helix sees its curvature vector turn: (kappa cos(tau s), kappa sin(tau s)).
    Linear interpolation converges at second order, the natural cubic spline faster."""
    length = 120.0
    errors = {}
    for kind in ('linear', 'cubic'):
        for spacing in (4.0, 2.0, 1.0):
            lay = _layout(spacing, length)
            arc = _arc(lay, length)
            x, t, n, b, kappa, tau = _helix(8.0, 5.0, np.array([0.0, length]))
            k = np.column_stack([kappa * np.cos(tau * arc), kappa * np.sin(tau * arc)])
            shift = _shifts(lay, k, np.zeros(len(arc)), length, arc)
            ref = ReferencePose(0.0, x[0], np.column_stack([n[0], b[0], t[0]]))
            est = reconstruct_shape(shift, arc, FibreCalibration.from_layout(lay), ref, length,
                                    ReconstructionConfig(interpolation=kind))
            errors[kind, spacing] = float(np.linalg.norm(est.tip_position_mm - x[-1]))
    for spacing in (2.0, 1.0):
        assert 3.0 < errors['linear', 2 * spacing] / errors['linear', spacing] < 5.0      # O(h^2)
        assert errors['cubic', 2 * spacing] / errors['cubic', spacing] > 6.0               # O(h^3) or better
    assert errors['linear', 1.0] < TOL['linear_1mm_mm'] and errors['cubic', 1.0] < TOL['cubic_1mm_mm']


@pytest.mark.numerical
def test_magnus_integrator_is_fourth_order_on_an_analytic_field():
    """integrate_darboux with the exact body rate of a torsion-free helix: error / 16 per halving."""
    length = 120.0
    x, t, n, b, kappa, tau = _helix(8.0, 5.0, np.array([0.0, length]))

    def darboux(s):
        s = np.asarray(s, float)
        return np.column_stack([-kappa * np.sin(tau * s), kappa * np.cos(tau * s), 0 * s])

    ref = ReferencePose(0.0, x[0], np.column_stack([n[0], b[0], t[0]]))
    err = []
    for h in (1.0, 0.5, 0.25):
        pos, frames = integrate_darboux(darboux, np.linspace(0.0, length, int(length / h) + 1), ref)
        err.append(np.linalg.norm(pos[-1] - x[-1]))
        assert np.abs(frames[-1].T @ frames[-1] - np.eye(3)).max() < 1e-12             # stays a rotation
    assert 12.0 < err[0] / err[1] < 20.0 and 12.0 < err[1] / err[2] < 20.0
    assert err[2] < TOL['magnus_h025_mm']


@pytest.mark.unit
def test_so3_exp_and_log_invert_each_other():
    rng = np.random.default_rng(1)
    axis = rng.normal(size=(200, 3))
    v = axis / np.linalg.norm(axis, axis=1, keepdims=True) * rng.uniform(1e-9, 3.0, size=(200, 1))  # angle < pi
    r = exp_map(v)
    assert np.allclose(np.einsum('nji,njk->nik', r, r), np.eye(3), atol=1e-12)
    assert np.allclose(log_map(r), v, atol=1e-9)


# --------------------------------------------------------------------------- noise
@pytest.mark.numerical
def test_least_squares_curvature_noise_matches_its_analytic_value():
    """3 outer cores at 120 deg (+ centre): sigma_kappa = sigma_eps sqrt(2/3) / r per component."""
    lay = FibreLayout((1.0, 2.0))
    cal = FibreCalibration.from_layout(lay)
    rng = np.random.default_rng(0)
    noise_pm = 1.0
    fit = fit_gratings(rng.normal(0.0, noise_pm, (20_000, 4)), np.zeros(20_000), cal)
    sigma_eps = noise_pm / lay.strain_to_pm
    expected = sigma_eps * math.sqrt(2.0 / 3.0) / lay.core_offset_mm
    assert fit.curvature_per_mm.std(0) == pytest.approx([expected, expected], rel=TOL['kappa_noise_rel'])


@pytest.mark.numerical
def test_error_grows_with_noise():
    length, kappa = 100.0, 0.05
    lay = _layout(1.0, length)
    arc = _arc(lay, length)
    clean = _shifts(lay, np.tile([kappa, 0.0], (len(arc), 1)), np.zeros(len(arc)), length, arc)
    ref = ReferencePose(0.0, np.zeros(3), np.eye(3))
    exact = np.array([(1 - math.cos(kappa * length)) / kappa, 0.0, math.sin(kappa * length) / kappa])
    rng = np.random.default_rng(5)
    mean_err = []
    for noise in (0.0, 1.0, 10.0):
        errs = [np.linalg.norm(reconstruct_shape(clean + rng.normal(0, noise, clean.shape), arc,
                                                 FibreCalibration.from_layout(lay), ref, length).tip_position_mm
                               - exact) for _ in range(8)]
        mean_err.append(float(np.mean(errs)))
    assert mean_err[0] < 1e-8 < mean_err[1] < mean_err[2]
    assert mean_err[1] < 0.05 and 5.0 < mean_err[2] / mean_err[1] < 20.0     # linear in the noise


# --------------------------------------------------------------------------- malformed input, dropped gratings
@pytest.fixture()
def arc_case():
    length = 60.0
    lay = _layout(1.0, length)
    arc = _arc(lay, length)
    x, t, n, b, kap, tau = _helix(8.0, 5.0, np.array([0.0, length]))
    k = np.column_stack([kap * np.cos(tau * arc), kap * np.sin(tau * arc)])
    shift = _shifts(lay, k, np.zeros(len(arc)), length, arc)
    ref = ReferencePose(0.0, x[0], np.column_stack([n[0], b[0], t[0]]))
    return lay, arc, shift, ref, length, x[-1]


def _expect_error(match, *args, **kwargs):
    with pytest.raises(ValueError, match=match):
        reconstruct_shape(*args, **kwargs)


@pytest.mark.unit
def test_malformed_input_gives_clear_errors(arc_case):
    lay, arc, shift, ref, length, _ = arc_case
    cal = FibreCalibration.from_layout(lay)
    _expect_error('4 cores', shift[:, :3], arc, cal, ref, length)
    _expect_error('arc lengths of shape', shift, arc[:-1], cal, ref, length)
    bad = arc.copy()
    bad[5] = np.nan
    _expect_error('finite', shift, bad, cal, ref, length)
    _expect_error('strictly increasing', shift, arc[::-1], cal, ref, length)
    inf = shift.copy()
    inf[3, 1] = np.inf
    _expect_error('inf', inf, arc, cal, ref, length)
    _expect_error('beyond the reference', shift, arc, cal, ref, -1.0)
    _expect_error('beyond the tip', shift, arc, cal, ref, length - 5.0)
    _expect_error('at least 2 gratings', shift[:1], arc[:1], cal, ref, length)
    _expect_error('could be read', np.full_like(shift, np.nan), arc, cal, ref, length)
    _expect_error('twist', shift, arc, cal, ref, length, ReconstructionConfig(twist=True))
    with pytest.raises(ValueError, match='rotation'):
        ReferencePose(0.0, np.zeros(3), 2.0 * np.eye(3))
    with pytest.raises(ValueError, match='position'):
        ReferencePose(0.0, np.array([0.0, np.nan, 0.0]), np.eye(3))
    with pytest.raises(ValueError, match='interpolation'):
        ReconstructionConfig(interpolation='spline')
    est = reconstruct_shape(shift, arc, cal, ref, length)
    with pytest.raises(ValueError, match='within the reconstructed span'):
        est.pose_at([length + 1.0])


@pytest.mark.numerical
def test_lost_core_is_tolerated_and_lost_grating_degrades_gracefully(arc_case, caplog):
    lay, arc, shift, ref, length, tip = arc_case
    cal = FibreCalibration.from_layout(lay)
    full = reconstruct_shape(shift, arc, cal, ref, length)
    e_full = np.linalg.norm(full.tip_position_mm - tip)
    one_core = shift.copy()
    one_core[30, 0] = np.nan                # 3 cores left for 3 unknowns: still fitted, exactly
    est = reconstruct_shape(one_core, arc, cal, ref, length)
    assert est.dropped_gratings == () and est.fit.cores_used[30] == 3
    assert np.linalg.norm(est.tip_position_mm - full.tip_position_mm) < 1e-9
    lost = shift.copy()
    lost[30, :2] = np.nan                   # 2 cores left: the grating is dropped and reported
    lost[45] = np.nan
    with caplog.at_level('WARNING', logger='fbg_shape.core.reconstruct'):
        est = reconstruct_shape(lost, arc, cal, ref, length)
    assert est.dropped_gratings == (30, 45) and 30 not in est.used_gratings
    assert est.max_gap_mm == pytest.approx(2.0)
    assert 'dropped' in caplog.text
    e_lost = np.linalg.norm(est.tip_position_mm - tip)
    assert e_lost < 2.0 * e_full + 0.01     # graceful: the neighbours bridge the gap


@pytest.mark.numerical
def test_curvature_step_at_the_reference_is_kept():
    """The wire leaves the straight introducer into a bend: a grating reaching into the introducer read only
    part of the bend; scaling its reading by the part beyond the reference recovers the arc."""
    length, kappa = 30.0, 0.2
    lay = FibreLayout(tuple(np.arange(1.0, length + 1e-9, 1.0)), grating_length_mm=1.0)
    arc = length - np.asarray(lay.grating_tip_distance_mm)[::-1]
    s_ref = 10.2                              # 0.7 of the grating centred at 10 lies beyond the reference
    frac = np.clip((arc + 0.5 - s_ref) / 1.0, 0.0, 1.0)
    k = np.column_stack([kappa * frac, 0 * arc])   # the window mean of a step 0 -> kappa at s_ref
    shift = _shifts(lay, k, np.zeros(len(arc)), length, arc)
    ref = ReferencePose(s_ref, np.zeros(3), np.eye(3))
    u = length - s_ref
    exact = np.array([(1 - math.cos(kappa * u)) / kappa, 0.0, math.sin(kappa * u) / kappa])
    cal = FibreCalibration.from_layout(lay)
    good = reconstruct_shape(shift, arc, cal, ref, length)
    naive = reconstruct_shape(shift, arc, cal, ref, length, ReconstructionConfig(start_at_reference=False))
    e_good = np.linalg.norm(good.tip_position_mm - exact)
    e_naive = np.linalg.norm(naive.tip_position_mm - exact)
    assert e_good < 0.02 and e_naive > 5 * e_good


@pytest.mark.unit
def test_compiled_frame_scan_matches_the_numpy_scan():
    """kernels.frame_scan (one sequential pass) against the log-depth quaternion scan: frames and positions."""
    from fbg_shape.core.kernels import frame_scan
    from fbg_shape.core.reconstruct import frame_scan_numpy
    from fbg_shape.core.so3 import exp_map, quat_from_rotvec
    rng = np.random.default_rng(7)
    q = quat_from_rotvec(rng.normal(0.0, 0.3, (157, 3)))
    f0 = exp_map(np.array([[0.3, -1.1, 0.7]]))[0]
    x0 = np.array([1.0, -2.0, 3.0])
    d = rng.normal(0.0, 1.0, (157, 3))
    frames, pos = frame_scan(q, f0, x0, d)
    frames0, pos0 = frame_scan_numpy(q, f0, x0, d)
    assert np.allclose(frames, frames0, atol=1e-12) and np.allclose(pos, pos0, atol=1e-10)
    assert np.allclose(np.einsum('nji,njk->nik', frames, frames), np.eye(3), atol=1e-12)


@pytest.mark.unit
def test_compile_kernels_leaves_every_kernel_compiled():
    from fbg_shape.core import kernels
    kernels.compile_kernels()
    for kernel in (kernels.frame_scan, kernels.capsule_distances, kernels.magnus_scan, kernels.mechanics_curvature,
                   kernels.hat_integrals, kernels.lumen_jacobian):
        assert kernel.signatures, kernel
