"""The observation Omega and reward against hand-computed geometry in the straight Y (z inlet, outlets in x-z)."""
import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from nav_policy.core.observation import ObservationBuilder, ObservationConfig, reward_terms
from nav_policy.core.path_geometry import PathPolyline

ANGLE = 35.0
TIP_MM, KAPPA = 4.5, 0.38
TOL = 0.02     # the wire tangents are chords over +-0.5 mm of a polyline: a few 1e-3 off the analytic ones


def j_wire(tip_z_mm: float, bend_dir: np.ndarray, n_straight: int = 40, ds: float = 0.25) -> np.ndarray:
    """A wire along +z (x = y = 0) whose last TIP_MM curl with curvature KAPPA towards ``bend_dir`` (unit,
    perpendicular to z); its tip ends at height ``tip_z_mm``. Points (K, 3) proximal -> distal."""
    u = np.asarray(bend_dir, float)
    s_tip = np.arange(0.0, TIP_MM + 1e-9, ds)
    r = 1.0 / KAPPA
    curl = np.stack([r * (1 - np.cos(s_tip / r)), r * np.sin(s_tip / r)], axis=1)   # (lateral, axial)
    straight = -np.arange(n_straight, 0, -1)[:, None] * ds * np.array([0.0, 1.0])
    pts2 = np.concatenate([straight, curl])
    pts = pts2[:, :1] * u + pts2[:, 1:] * np.array([0.0, 0.0, 1.0])
    pts[:, 2] += tip_z_mm - pts[-1, 2]
    return pts


@pytest.fixture(scope='module')
def tree():
    return ybif_tree(ANGLE, 4.0)


def builder(tree, target='T2', **kw):
    return ObservationBuilder(tree, target, TIP_MM, 0.01, ObservationConfig(**kw))


@pytest.mark.numerical
def test_path_polyline_joins_branches_at_the_junction(tree):
    path = PathPolyline(tree, 'T1')
    assert len(path.junctions) == 1
    # inlet 40 mm ends at the origin (the bifurcation); the path then follows outlet 1
    assert np.allclose(path.junction_points[0], 0.0, atol=1e-9)
    assert path.junction_arc_mm[0] == pytest.approx(40.0, abs=1e-6)
    # the wrong branch for T1 is outlet 2, at -ANGLE in the x-z plane
    a = math.radians(ANGLE)
    assert np.allclose(path.sibling_dir[0], [-math.sin(a), 0.0, math.cos(a)], atol=1e-9)
    s, d = path.project(np.array([[0.5, 0.0, -10.0]]))
    assert s[0] == pytest.approx(30.0, abs=1e-9) and d[0] == pytest.approx(0.5, abs=1e-9)
    assert np.allclose(path.tangent_at(np.array([20.0])), [[0, 0, 1]], atol=1e-12)


@pytest.mark.numerical
@pytest.mark.parametrize('side,sign', [((1.0, 0.0, 0.0), +1), ((-1.0, 0.0, 0.0), -1), ((0.0, 1.0, 0.0), 0)])
def test_omega_is_the_projected_tip_bend_on_the_wrong_branch(tree, side, sign):
    # target T2 (outlet 2 at -x): the wrong branch is outlet 1 at +x, w_p = (sin 35, 0, 0)
    ob = builder(tree, 'T2').update(j_wire(-15.0, np.array(side)), None, 0.0)
    half_bend = 0.5 * TIP_MM * KAPPA    # k points from the arc's middle to its centre: tilted by half the bend
    expected = sign * math.cos(half_bend) * math.sin(math.radians(ANGLE))
    assert ob.omega == pytest.approx(expected, abs=TOL)


@pytest.mark.numerical
def test_zeta_and_dv_on_a_known_shape(tree):
    b = builder(tree, 'T2')
    w = j_wire(-15.0, np.array([1.0, 0.0, 0.0]))
    ob = b.update(w, None, 0.0)
    n = b.config.n_tip_points
    zeta = ob.vector[:n]
    # t_i: the analytic chord over +-0.5 mm of wire (clamped at the tip) around 0, L/2, L back from the tip;
    # zeta_i its cosine with the straight (+z) centerline
    r = 1.0 / KAPPA

    def point(u):     # u: arc from the start of the curl (negative: the straight part)
        return np.array([r * (1 - math.cos(u / r)), r * math.sin(u / r)]) if u > 0 else np.array([0.0, u])

    expected = []
    for f in np.linspace(0.0, TIP_MM, n):
        hi, lo = TIP_MM - max(f - 0.5, 0.0), TIP_MM - (f + 0.5)
        d = point(hi) - point(lo)
        expected.append(d[1] / np.linalg.norm(d))
    assert np.allclose(zeta, expected, atol=2e-3)
    assert zeta[0] < 0.0 < zeta[1] < zeta[2]        # the 97 degree J tip points slightly backwards
    # the whole wire moved 0.1 mm along +z in one 0.01 s step: 10 mm/s on the centerline
    w2 = w + np.array([0.0, 0.0, 0.1])
    ob2 = b.update(w2, None, 0.5)
    assert ob2.vector[-1] == pytest.approx(10.0 / b.config.speed_scale_mm_s, abs=1e-9)
    assert ob2.vector[-3] == pytest.approx(0.5)


@pytest.mark.unit
def test_lambda_is_normalised_at_the_region_entrance_and_history_lags(tree):
    b = builder(tree, 'T2', history_steps=3)
    w = j_wire(-20.0, np.array([1.0, 0.0, 0.0]))
    first = b.update(w, None, 0.0)
    assert first.lambda_t == pytest.approx(1.0)
    obs = [first]
    for k in range(1, 5):
        obs.append(b.update(w + np.array([0.0, 0.0, 1.0 * k]), None, 0.0))
    lam = [o.lambda_t for o in obs]
    assert all(np.diff(lam) < 0)
    # lambda_{t - n dt} is lambda three updates earlier (the oldest entry while filling: the first)
    assert obs[-1].vector[7] == pytest.approx(lam[1])
    assert np.allclose(obs[-1].vector[3:6], obs[1].vector[0:3])


@pytest.mark.unit
def test_past_the_last_bifurcation_the_goal_is_the_target(tree):
    b = builder(tree, 'T1')
    a = math.radians(ANGLE)
    out1 = np.array([math.sin(a), 0.0, math.cos(a)])
    pts = np.array([out1 * s for s in np.arange(-20.0, 10.01, 0.5)])    # straight along outlet 1, tip 10 mm in
    pts[pts[:, 2] < 0] = np.array([0.0, 0.0, 1.0]) * pts[pts[:, 2] < 0][:, [2]]
    ob = b.update(pts, None, 0.0)
    assert ob.next_junction == 1 and ob.omega == 0.0
    target = tree.target('T1').point
    assert ob.lambda_t == pytest.approx(1.0)     # lambda_0 taken on entering the region
    assert b.path.target_mm == pytest.approx(target)


@pytest.mark.numerical
def test_wrong_branch_depth_and_junction_position(tree):
    # target T2 (outlet 2 at -x): a straight wire up the inlet whose tip is DEPTH mm along outlet 1 (the wrong
    # branch) is DEPTH / 4 diameters into it; the same tip along outlet 2 or still in the inlet is in none
    a = math.radians(ANGLE)
    inlet = np.array([[0.0, 0.0, z] for z in np.arange(-20.0, 0.0, 0.5)])

    def wire(direction, depth):
        return np.concatenate([inlet, [np.asarray(direction) * s for s in np.arange(0.0, depth + 1e-9, 0.5)]])

    out1, out2 = np.array([math.sin(a), 0.0, math.cos(a)]), np.array([-math.sin(a), 0.0, math.cos(a)])
    ob = builder(tree, 'T2').update(wire(out1, 2.0), None, 0.0)
    assert ob.wrong_branch_diameters == pytest.approx(0.5, abs=1e-9)
    assert ob.next_junction == 0 and ob.past_junction_diameters == pytest.approx(2.0 * math.cos(2 * a) / 4.0,
                                                                                 abs=0.02)
    ob = builder(tree, 'T2').update(wire(out2, 2.0), None, 0.0)
    assert ob.wrong_branch_diameters == 0.0 and ob.past_junction_diameters == pytest.approx(0.5, abs=1e-9)
    ob = builder(tree, 'T2').update(inlet[:-4], None, 0.0)
    assert ob.wrong_branch_diameters == 0.0 and ob.past_junction_diameters == pytest.approx(-2.5 / 4.0, abs=1e-9)


@pytest.mark.unit
def test_bad_input_is_refused(tree):
    b = builder(tree, 'T1')
    w = j_wire(-15.0, np.array([1.0, 0.0, 0.0]))
    bad = w.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        b.update(bad, None, 0.0)
    with pytest.raises(ValueError, match='shape'):
        b.update(w[:, :2], None, 0.0)
    with pytest.raises(ValueError, match='centerline points must have shape'):
        b.update(w, np.zeros((5, 3)), 0.0)
    with pytest.raises(ValueError, match='shorter'):
        b.update(w[-5:], None, 0.0)
    with pytest.raises(KeyError):
        ObservationBuilder(tree, 'T9', TIP_MM, 0.01)


@pytest.mark.numerical
def test_reward_terms_match_the_paper():
    t = reward_terms(0.1, 1.0, 0.0)
    assert t == {'r_direction': 0.0, 'r_progress': 0.0, 'r_action': 0.0}
    t = reward_terms(-1.0, 0.0, -1.0)
    assert t['r_direction'] == pytest.approx(2 / (1 + math.exp(-5.5)) - 1)
    assert t['r_progress'] == pytest.approx(0.5) and t['r_action'] == pytest.approx(-0.2)
