"""Verification and behaviour of the guidewire physics (tolerances from core.verify.TOLERANCES)."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from guidewire_sim.core import verify
from guidewire_sim.core.contact import LumenGrid
from guidewire_sim.core.oracle import branch_entry_rate
from guidewire_sim.core.procedural import ybif_tree
from guidewire_sim.core.scenes import build_scene
from guidewire_sim.core.simulator import SimConfig, Simulator
from guidewire_sim.core.wire import HEART_WIRE, GuidewireConfig

TOL = verify.TOLERANCES


@pytest.mark.numerical
def test_small_cantilever_matches_pl3_over_3ei():
    r = verify.cantilever_small()
    assert r['converged'] and r['rel_err'] < TOL['cantilever_rel_err']


@pytest.mark.numerical
def test_large_cantilever_matches_elastica():
    r = verify.elastica_large()
    assert r['converged'] and r['rel_err'] < TOL['elastica_rel_err']
    # a real large deflection (tip moved well over a third of the length sideways)
    assert r['tip_mm'][0] > 40.0


@pytest.mark.numerical
@pytest.mark.parametrize('tip_mm,kappa', [(4.5, 0.38), (6.5, 0.26)])
def test_free_precurved_tip_reproduces_rest_curvature(tip_mm, kappa):
    r = verify.tip_curvature(tip_mm, kappa, rotation_rad=0.7)
    assert r['converged'] and r['rel_err'] < TOL['tip_curvature_rel_err']
    # turning the proximal end turns the plane the tip curls in by the same angle
    assert math.isclose(r['bend_direction_rad'], 0.7, abs_tol=1e-6)


@pytest.mark.numerical
def test_torsion_angle_matches_tl_over_gj():
    r = verify.torsion()
    assert r['converged'] and r['rel_err'] < TOL['torsion_rel_err']


@pytest.mark.numerical
def test_energy_gradient_matches_finite_differences():
    assert verify.gradient_check()['rel_err'] < TOL['gradient_rel_err']


@pytest.mark.unit
def test_grid_distance_equals_brute_force():
    tree = ybif_tree()
    grid = LumenGrid.build(tree, 0.18, max_displacement_mm=2.0)
    rng = np.random.default_rng(0)
    lo, hi = tree.bounds()
    near = 0
    for p in rng.uniform(lo, hi, size=(400, 3)):
        sd, n, seg, t = grid.signed_distance(p)
        ref = grid.brute_signed_distance(p)
        assert np.linalg.norm(n) == pytest.approx(1.0)
        if ref < 1.0:   # exact wherever contact can happen (the grid's guarantee: within its padding)
            near += 1
            assert sd == pytest.approx(ref, abs=1e-9)
        else:           # far outside: still reported outside, never as inside
            assert sd >= ref - 1e-9 and sd > 0
    assert near > 50


@pytest.mark.unit
def test_step_outputs_are_finite_and_commands_clamped():
    sim = Simulator(ybif_tree(), HEART_WIRE)
    sim.reset(initial_rotation_rad=1.0)
    r = sim.step(1e3, -1e3)
    assert r.clamped and r.converged
    assert r.applied[0] == pytest.approx(SimConfig().max_insertion_mm_s)
    st = r.state
    for arr in (st.positions_mm, st.frames, st.curvature_per_mm, st.twist_per_mm, st.contact_force_n):
        assert np.all(np.isfinite(arr))
    frames = st.frames
    assert np.allclose(np.einsum('nij,nik->njk', frames, frames), np.eye(3), atol=1e-9)
    with pytest.raises(ValueError):
        sim.step(float('nan'), 0.0)


@pytest.mark.unit
def test_random_commands_never_explode():
    sim = Simulator(build_scene('ybif', moving=True).motion, HEART_WIRE)
    rng = np.random.default_rng(3)
    sim.reset(initial_rotation_rad=0.0)
    for _ in range(300):
        r = sim.step(float(rng.uniform(-60, 60)), float(rng.uniform(-12, 12)))
        assert np.all(np.isfinite(r.state.positions_mm))
        if r.converged:
            assert r.state.penetration_mm < 0.01
    assert sim.insertion_mm > 0


@pytest.mark.unit
def test_insertion_advances_the_tip_along_the_vessel():
    sim = Simulator(ybif_tree(), HEART_WIRE)
    s0 = sim.reset(initial_rotation_rad=0.0)
    for _ in range(100):
        r = sim.step(20.0, 0.0)
    d = sim.tree.insertion.direction
    advance = float(np.dot(r.state.tip_mm - s0.tip_mm, d))
    assert 17.0 < advance < 20.5          # 20 mm pushed; the curled tip and contact take a little
    assert r.state.insertion_mm == pytest.approx(s0.insertion_mm + 20.0, abs=1e-6)


@pytest.mark.unit
def test_friction_makes_rotation_lag_and_needs_torque():
    def turn(friction):
        sim = Simulator(ybif_tree(), GuidewireConfig(), config=SimConfig(friction=friction))
        sim.reset(initial_rotation_rad=0.0)
        for _ in range(150):
            sim.step(20.0, 0.0)
        for _ in range(20):
            r = sim.step(0.0, 3.0)
        return abs(r.state.proximal_torque_nmm)
    assert turn(True) > turn(False)


@pytest.mark.slow
@pytest.mark.parametrize('moving', [False, True])
def test_oracle_enters_the_chosen_branch(moving):
    sc = build_scene('ybif', moving=moving)
    sim = Simulator(sc.motion, sc.wire)
    res = branch_entry_rate(sim, ['T1', 'T2'], 10, seed=7)
    for tgt, r in res.items():
        assert r['success_rate'] >= 0.95, (tgt, r)


@pytest.mark.unit
def test_cli_verify_and_run(tmp_path):
    exe = Path(sys.executable).with_name('gwnav')
    out = subprocess.run([str(exe), 'sim', 'verify', '--json'], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in ('cantilever_rel_err', 'elastica_rel_err', 'tip_curvature_rel_err', 'torsion_rel_err',
                'max_penetration_mm'):
        assert data[key] <= TOL[key]
    png = tmp_path / 'run.png'
    out = subprocess.run([str(exe), 'sim', 'run', '--anatomy', 'ybif', '--target', 'T2', '--rotation', '0.5',
                          '--out', str(png), '--json'], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)['outcome'] == 'success' and png.stat().st_size > 10_000
    bad = subprocess.run([str(exe), 'sim', 'run', '--anatomy', str(tmp_path / 'missing.json')],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip().count('\n') == 0


@pytest.mark.numerical
def test_lumen_distance_gradient_matches_finite_differences_on_tapered_tree():
    from guidewire_sim.core.rod_kernels import lumen_distance
    from guidewire_sim.core.scenes import build_tree
    tree = build_tree('liver')              # tapering branches: the radius slope enters the gradient
    grid = LumenGrid.build(tree, 0.18)
    rng = np.random.default_rng(2)
    pts = tree.all_points()
    total = bad = 0
    for p in pts[rng.choice(len(pts), 60, replace=False)] + rng.normal(0, 1.0, (60, 3)):
        for tau in (0.0, 0.005):
            args = (grid.seg_a, grid.seg_b, grid.seg_r, grid.cell_start, grid.cell_items, grid.origin, grid.h,
                    grid.dims, tau)
            sd, g, _, _, _ = lumen_distance(p, *args)
            h = 1e-6
            fd = [(lumen_distance(p + h * e, *args)[0] - lumen_distance(p - h * e, *args)[0]) / (2 * h)
                  for e in np.eye(3)]
            total += 1
            bad += not np.allclose(fd, g, atol=1e-6)
    # exact except within h of the few places where the closest capsule switches (a true kink of the union)
    assert bad <= 0.03 * total, (bad, total)


@pytest.mark.unit
def test_warm_start_does_not_change_the_solution():
    from dataclasses import replace
    results = []
    for predictor in ('velocity', 'follow'):
        sim = Simulator(ybif_tree(), HEART_WIRE, config=replace(SimConfig(), friction=False, predictor=predictor))
        sim.reset(initial_rotation_rad=0.8)
        for k in range(150):
            r = sim.step(20.0, 2.0 if k > 60 else 0.0)
            assert r.converged
        results.append(r.state.positions_mm)
    assert np.abs(results[0] - results[1]).max() < 5e-3


@pytest.mark.unit
def test_candidate_lists_equal_the_grid_search():
    """Newton evaluates contact on short per-node candidate lists; they must give what the full grid gives."""
    from guidewire_sim.core import rod_solver as rs
    from guidewire_sim.core.rod_kernels import MAX_CANDIDATES, build_candidates
    sim = Simulator(build_scene('ybif', moving=True).motion, HEART_WIRE)
    sim.reset(initial_rotation_rad=0.3)
    for _ in range(120):
        sim.step(20.0, 1.0)
    rod, g, d = sim.rod, sim.grid, sim.rod.disc
    nfree = 4 * rod.n + 3 - (4 * rod.c + 3)
    x0, th0 = rod.x + 0.01, rod.theta + 0.01

    def energy(cand, ccount, cpos):
        grad, band = np.zeros(nfree), np.zeros((nfree, 11))
        E = rs.evaluate(rod.x, rod.theta, rod.c, x0, th0, rod.a1_ref, rod.t_ref, d.lbar, d.vor, d.EI, d.GJ, d.EA,
                        d.kbar, rod.prm, g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin, g.h, g.dims,
                        rod.normal_force, rod.friction_normal, np.zeros((rod.n + 1, 3)), True, grad, band,
                        rod.tang.copy(), rod.length.copy(), rod.a1.copy(), rod.m1.copy(), rod.m2.copy(),
                        np.zeros(rod.n + 1), np.zeros((rod.n + 1, 3)), np.zeros(rod.n + 1, np.int64),
                        np.zeros(rod.n + 1), cand, ccount, cpos, np.zeros(rod.n + 1), True)
        return E, grad
    cand = np.zeros((rod.n + 1, MAX_CANDIDATES), np.int64)
    ccount = np.full(rod.n + 1, -1, np.int64)
    cpos = np.zeros((rod.n + 1, 3))
    E_grid, g_grid = energy(cand, ccount, cpos)
    build_candidates(rod.x, rod.c + 1, g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin, g.h, g.dims,
                     rs.CAND_WINDOW_MM, cand, ccount, cpos)
    assert np.all(ccount[rod.c + 1:] > 0)
    E_list, g_list = energy(cand, ccount, cpos)
    assert E_list == pytest.approx(E_grid, rel=1e-12)
    assert np.allclose(g_list, g_grid, atol=1e-12)
