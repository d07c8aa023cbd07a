"""Verification and behaviour of the guidewire physics (tolerances from core.verify.TOLERANCES)."""
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.harness import verify
from guidewire_sim.core.harness.oracle import branch_entry_rate
from guidewire_sim.core.physics.contact import LumenGrid
from guidewire_sim.core.physics.simulator import SimConfig, Simulator
from guidewire_sim.core.physics.wire import HEART_WIRE, LIVER_WIRE, GuidewireConfig
from guidewire_sim.core.scenes import build_scene

TOL = verify.TOLERANCES


@pytest.mark.unit
@pytest.mark.parametrize('wire', [HEART_WIRE, LIVER_WIRE], ids=['heart', 'liver'])
def test_the_soft_segment_has_no_coarse_elements(wire):
    """The soft distal segment buckles when the tip is caught: 3 mm elements there hinge (see
    test_a_wire_prolapsing_at_a_liver_junction_keeps_converging in nav_policy). Fine elements over the distal
    fine_length_mm, soft_element_mm ones over the rest of the soft segment, coarse ones only behind it."""
    d = wire.discretize()
    from_tip = wire.length_mm - d.s[:-1]                # each edge's proximal end, measured from the tip
    fine = from_tip <= wire.fine_length_mm + 1e-9
    soft = ~fine & (from_tip <= wire.soft_length_mm + 1e-9)
    assert d.lbar[fine].max() <= wire.fine_element_mm + 1e-9
    assert soft.sum() >= (wire.soft_length_mm - wire.fine_length_mm) / wire.soft_element_mm
    assert d.lbar[soft].max() <= wire.soft_element_mm + 1e-9
    assert d.lbar[~fine & ~soft].min() > wire.soft_element_mm
    # soft_element_mm=None: the two-zone layout (coarse up to the fine part), as before 2026-12-17
    old = dataclasses.replace(wire, soft_element_mm=None).discretize()
    assert np.allclose(old.lbar[old.lbar > 1.0], (wire.length_mm - wire.fine_length_mm) / 95)
    with pytest.raises(ValueError, match='soft_element_mm'):
        dataclasses.replace(wire, soft_element_mm=0.0)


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
            # jamming the wire at +-50 mm/s pushes newtons into the wall: the penalty then yields force / k
            # (navigation runs stay below 0.01 mm: verify's max_penetration_mm)
            # plus the smooth-min wall's bias, tau log(capsules blended), a few capsules at most
            k, tau = sim.rod.solver.contact_stiffness_n_per_mm, sim.rod.solver.wall_smoothing_mm
            assert r.state.penetration_mm <= r.state.contact_force_n.max() / k + tau * math.log(8) + 1e-6
            assert r.state.penetration_mm < 0.03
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
    from guidewire_sim.core.physics.rod_kernels import lumen_distance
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
    # both converge to the solver's 0.2 mN residual, which leaves the soft J tip a few micrometres apart
    # (7.2e-3 mm at the tip; 4.7e-3 mm with 3 mm elements in the soft segment); a predictor that changed the
    # equilibrium would move it by tenths of a millimetre
    assert np.abs(results[0] - results[1]).max() < 1e-2


@pytest.mark.unit
def test_candidate_lists_equal_the_grid_search():
    """Newton evaluates contact on short per-point candidate lists; they must give what the full grid gives."""
    from guidewire_sim.core.physics.rod_kernels import lumen_distance
    sim = Simulator(build_scene('ybif', moving=True).motion, HEART_WIRE)
    sim.reset(initial_rotation_rad=0.3)
    checked = 0
    for _ in range(200):
        r = sim.step(20.0, 1.0)
        rod, g = sim.rod, sim.grid
        x, c, n = r.state.positions_mm, r.state.first_free_node, rod.n
        args = (g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin, g.h, g.dims)
        for i in range(c + 1, n + 1):      # nodes: the solver's last evaluation vs the full grid
            assert rod.sd_hard[i] == pytest.approx(lumen_distance(x[i], *args, 0.0)[0], abs=1e-12)
            checked += 1
        for j in range(c, n):               # edge middles (skipped ones are provably inside)
            ref = lumen_distance(0.5 * (x[j] + x[j + 1]), *args, 0.0)[0]
            if rod.sd_hard[n + 1 + j] == -1.0:
                assert ref < 0.0
            else:
                assert rod.sd_hard[n + 1 + j] == pytest.approx(ref, abs=1e-12)
    assert checked > 2000


@pytest.mark.unit
def test_numba_cache_is_keyed_by_every_kernel_source():
    """Editing a kernel file must never leave stale compiled callers in the cache."""
    import hashlib
    import os

    import numba

    import guidewire_sim.core as core
    if core.NUMBA_CACHE_DIR is None:
        pytest.skip('NUMBA_CACHE_DIR set by the user')
    here = Path(core.__file__).parent
    digest = hashlib.sha1(b''.join((here / f).read_bytes() for f in core._KERNEL_SOURCES)).hexdigest()[:16]
    assert core.NUMBA_CACHE_DIR.endswith(f'numba-{digest}')
    assert numba.config.CACHE_DIR == core.NUMBA_CACHE_DIR == os.environ['NUMBA_CACHE_DIR']
    kernels = {p.relative_to(here).as_posix() for p in here.rglob('*.py') if '@njit' in p.read_text()}
    assert kernels and set(core._KERNEL_SOURCES) >= kernels, kernels


@pytest.mark.unit
def test_pushing_into_a_dead_end_stalls_the_driver_and_stays_in_the_vessel():
    from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree
    pts = np.stack([np.zeros(21), np.zeros(21), np.linspace(0.0, 20.0, 21)], axis=1)
    tree = VesselTree('dead-end', Insertion([0, 0, 2], [0, 0, 1]), (Branch(0, None, pts, 2.0),),
                      (Target('T1', 0, [0, 0, 15]),))
    sim = Simulator(tree, HEART_WIRE)
    sim.reset(initial_rotation_rad=0.0)
    stalled, ins = [], []
    for _ in range(300):
        r = sim.step(50.0, 1.0)
        assert r.converged
        stalled.append(r.info['stalled'])
        ins.append(sim.insertion_mm)
        assert r.state.penetration_mm < 0.03 and not r.state.out_of_vessel
    assert any(stalled)                       # the wire jams against the end cap ...
    assert ins[-1] < 60.0                     # ... so far less than the 150 mm commanded goes in
    assert sim.failed_steps == 0


@pytest.mark.unit
def test_a_failed_plain_step_is_retried_over_damped_before_the_driver_stalls():
    """The order of the fallbacks: one plain solve, then the same command over-damped (with substeps); the
    driver only stalls (insertion, then rotation) when that fails too."""
    from guidewire_sim.core.physics import simulator as simmod
    sim = Simulator(ybif_tree(), HEART_WIRE)
    sim.reset(0.0)
    calls, budgets, fail_first = [], [], {'n': 2}
    real = sim._advance

    def spy(start, ins, rot, t, restore_first=True, substeps=None, drag_scale=1.0, max_iterations=None):
        calls.append((ins == sim.insertion_mm, substeps, drag_scale))
        budgets.append(max_iterations)
        if fail_first['n'] > 0:
            fail_first['n'] -= 1
            return False, 80, 1
        return real(start, ins, rot, t, restore_first, substeps, drag_scale, max_iterations)

    sim._advance = spy
    r = sim.step(10.0, 1.0)
    # plain (no substeps) -> over-damped full command (failed too) -> over-damped without the insertion
    assert calls[0] == (False, (), 1.0)
    assert calls[1] == (False, None, simmod.SNAP_DRAG_SCALE)
    assert calls[2] == (True, None, simmod.SNAP_DRAG_SCALE)
    assert r.converged and r.info['stalled'] == 'insertion' and r.info['damped']
    # the plain solve has the solver's iteration budget, every over-damped retry the larger one
    assert budgets == [None, sim.config.retry_max_iterations, sim.config.retry_max_iterations]
    calls.clear()
    fail_first['n'] = 1
    r = sim.step(10.0, 1.0)
    assert [c[2] for c in calls] == [1.0, simmod.SNAP_DRAG_SCALE] and r.info['stalled'] == ''
    assert r.info['damped'] and sim._drag_scale == 1.0


@pytest.mark.unit
def test_a_wire_caught_at_a_junction_snaps_free_instead_of_freezing():
    """Regression: the state of a static heart episode (``gwnav policy eval --anatomy heart --condition static
    --episodes 30 --seed 0``, episode 27, t = 10.62 s) where the tip is caught 2-4 points into branch 7 and the
    driver pulls back. From it no step converged with 80 iterations, a hold included (each Newton iteration
    stops at a new wall contact along a snap-through), and the wire froze until the timeout. The over-damped
    retry's budget (SimConfig.retry_max_iterations) lets it snap free."""
    from guidewire_sim.core.anatomy.tree import VesselTree
    data = Path(__file__).parent / 'data'
    tree = VesselTree.load(data / 'heart_junction_tree.json')
    saved = np.load(data / 'heart_junction_state.npz')
    state = {k: (saved[k] if saved[k].ndim else saved[k].item()) for k in saved.files if k != 'command'}
    v_mm_s, w_rad_s = saved['command']
    assert np.allclose(state['points'], tree.all_points(), rtol=0, atol=1e-6)   # the file keeps 6 decimals
    state['points'] = tree.all_points()
    # the state was saved with 3 mm elements right behind the fine distal 16 mm (the wire's default then)
    wire = dataclasses.replace(HEART_WIRE, soft_element_mm=None)
    assert len(state['x']) == len(wire.discretize().s)
    results = {}
    for budget in (80, SimConfig().retry_max_iterations):
        sim = Simulator(tree, wire, config=SimConfig(retry_max_iterations=budget))
        sim._restore(state)
        first = sim.step(v_mm_s, w_rad_s)
        hold = sim.step(0.0, 0.0)
        results[budget] = (first.converged, hold.converged, sim.state)
    assert results[80][:2] == (False, False)          # the deadlock as it was: the step and a hold both fail
    ok_step, ok_hold, st = results[SimConfig().retry_max_iterations]
    assert ok_step and ok_hold
    assert not st.out_of_vessel and st.penetration_mm < 0.05 and np.isfinite(st.positions_mm).all()


@pytest.mark.numerical
def test_reference_rebase_preserves_material_frames_and_twist():
    """Re-basing the reference directors (space-parallel transport) leaves m1/m2 and every twist unchanged."""
    from guidewire_sim.core.physics.rod import Rod
    from guidewire_sim.core.physics.step_kernels import rebase_reference
    rod = Rod(HEART_WIRE)
    rng = np.random.default_rng(3)
    n = rod.n
    s = rod.disc.s
    # a smooth 3D curve (helix-like), twisted material angles, and time-drifted (random) reference directors
    x = np.stack([4 * np.sin(s / 20), 3 * np.cos(s / 15) - 3, s], axis=1)
    a1_first = np.array([1.0, 0.0, 0.0])
    rod.set_configuration(x, rng.uniform(-3, 3, n), a1_first)
    t = rod.tang.copy()
    drift = rng.uniform(-2.5, 2.5, n)          # rotate each reference director about its tangent
    a1 = rod.a1_ref.copy()
    a2 = np.cross(t, a1)
    rod.a1_ref[:] = np.cos(drift)[:, None] * a1 + np.sin(drift)[:, None] * a2
    rod.theta[:] -= drift                        # same material frames as before the drift
    rod.refresh_frames()
    m1_before, m2_before = rod.m1.copy(), rod.m2.copy()
    _, tw_before = rod.strains()
    c = 10
    rebase_reference(rod.a1_ref, rod.t_ref, rod.theta, c)
    rod.refresh_frames()
    _, tw_after = rod.strains()
    assert np.abs(rod.m1 - m1_before).max() < 1e-12 and np.abs(rod.m2 - m2_before).max() < 1e-12
    assert np.abs(tw_after - tw_before).max() < 1e-10
    # reference twist is now ~0 along the re-based edges: a1_j is the transport of a1_{j-1}
    from guidewire_sim.core.physics.rod_kernels import transport
    for j in range(c + 1, n):
        moved = np.array(transport(tuple(rod.a1_ref[j - 1]), tuple(rod.tang[j - 1]), tuple(rod.tang[j])))
        assert np.abs(moved - rod.a1_ref[j]).max() < 1e-9


@pytest.mark.unit
def test_turning_while_inserting_keeps_converging():
    """Regression: several revolutions of a whirling J tip used to wrap a reference twist past pi and stall
    the solver for good (every later step failed)."""
    sim = Simulator(ybif_tree(), HEART_WIRE)
    sim.reset(0.0)
    failed = 0
    for _ in range(400):
        r = sim.step(10.0, 2 * math.pi)
        failed += (not r.converged) or r.info['stalled'] == 'insertion+rotation'
    assert failed == 0
    assert sim.rotation_rad > 3 * 2 * math.pi
