"""Verification of the rod physics against analytic and independent results (``gwnav sim verify``).

Every case uses the public API: build a clamped wire with :func:`clamped_rod`, load its tip, solve.
Tolerances live in :data:`TOLERANCES` (one place; the tests use the same numbers).
"""
from __future__ import annotations

import math

import numpy as np

from guidewire_sim.core.physics.rod import Rod, SolverConfig, circle_fit_curvature
from guidewire_sim.core.physics.wire import GuidewireConfig

TOLERANCES = {
    'cantilever_rel_err': 0.01,
    'elastica_rel_err': 0.01,
    'tip_curvature_rel_err': 0.001,
    'torsion_rel_err': 0.01,
    'max_penetration_mm': 0.01,
    'gradient_rel_err': 1e-6,
}

_STATIC = SolverConfig(drag_n_per_mm=1e-12, drag_twist_nmm_per_rad=1e-12, tolerance_n=1e-10, max_iterations=200)


def clamped_rod(length_mm: float = 100.0, elements: int = 50, diameter_mm: float = 0.36,
                young_modulus_mpa: float = 60_000.0, tip_length_mm: float = 0.0, tip_curvature_per_mm: float = 0.0,
                solver: SolverConfig = _STATIC) -> Rod:
    """A uniform wire along +z clamped at the origin (nodes 0, 1 and edge 0 fixed), free length ``length_mm``.

    The material director m1 starts along +x, so a pre-curved tip bends towards +x."""
    el = length_mm / elements
    wire = GuidewireConfig(length_mm=length_mm + el, diameter_mm=diameter_mm, young_modulus_mpa=young_modulus_mpa,
                           soft_length_mm=0.0, tip_length_mm=tip_length_mm, tip_curvature_per_mm=tip_curvature_per_mm,
                           fine_length_mm=length_mm + el, fine_element_mm=el)
    rod = Rod(wire, solver)
    x = np.zeros((rod.n + 1, 3))
    x[:, 2] = rod.disc.s - rod.disc.s[1]
    rod.set_configuration(x, np.zeros(rod.n), np.array([1.0, 0.0, 0.0]))
    rod.c = 1
    return rod


def solve_loaded(rod: Rod, tip_force_n=(0.0, 0.0, 0.0), tip_torque_nmm: float = 0.0, load_steps: int = 10) -> bool:
    """Quasi-static solve with the load ramped in ``load_steps`` (large deflections); returns convergence."""
    ok = True
    for k in range(1, load_steps + 1):
        f = k / load_steps
        x0, th0 = rod.x.copy(), rod.theta.copy()
        ok = rod.solve(x0, th0, None, tip_force_n=tuple(f * np.asarray(tip_force_n)),
                       tip_torque_nmm=f * tip_torque_nmm, friction=False)
        rod.accept_frames()
    return ok


def cantilever_small(elements: int = 50) -> dict:
    """Tip deflection under a small transverse load vs P L^3 / (3 EI)."""
    L = 100.0
    rod = clamped_rod(L, elements)
    EI = float(rod.disc.EI[2])
    P = 1e-4 * 3 * EI / L ** 2          # deflection 1e-4 L: linear regime
    ok = solve_loaded(rod, (P, 0.0, 0.0), load_steps=1)
    delta = float(rod.x[-1, 0])
    ref = P * L ** 3 / (3 * EI)
    return {'converged': ok, 'deflection_mm': delta, 'analytic_mm': ref, 'rel_err': abs(delta - ref) / ref}


def elastica_reference(load_parameter: float) -> tuple[float, float]:
    """Tip (x, z) / L of an inextensible cantilever with a tip force perpendicular to its clamp,
    P L^2 / EI = load_parameter: theta'' = -a cos(theta), theta(0) = 0, theta'(1) = 0 (scipy solve_bvp)."""
    from scipy.integrate import solve_bvp
    a = load_parameter

    def f(s, y):
        theta, dtheta, x, z = y
        return np.vstack([dtheta, -a * np.cos(theta), np.sin(theta), np.cos(theta)])

    def bc(y0, y1):
        return np.array([y0[0], y1[1], y0[2], y0[3]])

    s = np.linspace(0, 1, 201)
    guess = np.zeros((4, s.size))
    guess[0] = 0.5 * a * s * (2 - s) * 0.3
    guess[3] = s
    sol = solve_bvp(f, bc, s, guess, tol=1e-10, max_nodes=100000)
    if not sol.success:
        raise RuntimeError(f'elastica reference did not converge: {sol.message}')
    return float(sol.sol(1.0)[2]), float(sol.sol(1.0)[3])


def elastica_large(load_parameter: float = 3.0, elements: int = 100) -> dict:
    """Large-deflection cantilever tip position vs the elastica (relative to the tip deflection)."""
    L = 100.0
    rod = clamped_rod(L, elements)
    EI = float(rod.disc.EI[2])
    P = load_parameter * EI / L ** 2
    ok = solve_loaded(rod, (P, 0.0, 0.0), load_steps=20)
    xr, zr = elastica_reference(load_parameter)
    tip = rod.x[-1]
    err = math.hypot(tip[0] - xr * L, tip[2] - zr * L) / math.hypot(xr * L, L - zr * L)
    return {'converged': ok, 'tip_mm': [float(tip[0]), float(tip[2])], 'elastica_mm': [xr * L, zr * L],
            'rel_err': err}


def tip_curvature(tip_length_mm: float = 4.5, curvature_per_mm: float = 0.38, elements: int = 60,
                  rotation_rad: float = 0.7) -> dict:
    """A free wire with a pre-curved tip, turned at the clamp, relaxes to its rest circle (fit vs kappa)."""
    L = 30.0
    rod = clamped_rod(L, elements, tip_length_mm=tip_length_mm, tip_curvature_per_mm=curvature_per_mm)
    rod.theta[:] = rotation_rad          # turn the whole wire: the tip must curl towards the turned m1
    rod.refresh_frames()
    ok = solve_loaded(rod, load_steps=3)
    s = rod.disc.s
    arc = s > s[-1] - tip_length_mm + 1e-9
    kappa = circle_fit_curvature(rod.x[arc])
    bend = rod.x[-1] - np.array([0.0, 0.0, rod.x[-1, 2]])
    plane_angle = math.atan2(bend[1], bend[0])
    return {'converged': ok, 'curvature_per_mm': kappa, 'rest_per_mm': curvature_per_mm,
            'rel_err': abs(kappa - curvature_per_mm) / curvature_per_mm,
            'bend_direction_rad': plane_angle, 'rotation_rad': rotation_rad}


def torsion(torque_nmm: float = 0.01, elements: int = 50) -> dict:
    """Straight wire, torque at the tip edge: twist angle vs T L / (G J) (L from the clamp to that edge's middle)."""
    L = 100.0
    rod = clamped_rod(L, elements)
    GJ = float(rod.disc.GJ[2])
    ok = solve_loaded(rod, tip_torque_nmm=torque_nmm, load_steps=1)
    angle = float(rod.theta[-1] - rod.theta[0])
    L_eff = L - 0.5 * rod.disc.lbar[-1]
    ref = torque_nmm * L_eff / GJ
    return {'converged': ok, 'angle_rad': angle, 'analytic_rad': ref, 'rel_err': abs(angle - ref) / ref}


def gradient_check(seed: int = 0, h: float = 1e-6) -> dict:
    """Analytic gradient of the elastic energy vs central finite differences (random bent, twisted rod)."""
    from guidewire_sim.core.physics import rod_solver as rs
    from guidewire_sim.core.physics.rod import _empty_grid
    rng = np.random.default_rng(seed)
    rod = clamped_rod(10.0, 10, tip_length_mm=4.0, tip_curvature_per_mm=0.3)
    rod.set_configuration(rod.x + rng.normal(0, 0.2, rod.x.shape), rng.normal(0, 0.5, rod.n),
                          np.array([1.0, 0.0, 0.0]))
    rod.theta[:] += rng.normal(0, 0.1, rod.n)   # reference twist and material angles both non-trivial
    rod.prm[:] = 0.0
    g = _empty_grid()
    d = rod.disc
    g0 = 4 * rod.c + 3
    nfree = 4 * rod.n + 3 - g0

    def energy(x, th, grad=None):
        gr = np.zeros(nfree) if grad is None else grad
        band = np.zeros((nfree, 11))
        return rs.evaluate(x, th, rod.c, x.copy(), th.copy(), rod.a1_ref, rod.t_ref, d.lbar, d.vor, d.EI, d.GJ,
                           d.EA, d.kbar, rod.prm, g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin,
                           g.h, g.dims, rod.normal_force, rod.friction_normal, np.zeros((rod.n + 1, 3)),
                           grad is not None, gr, band,
                           rod.tang, rod.length, rod.a1, rod.m1, rod.m2, rod.sd, rod.nrm, rod.seg, rod.segt,
                           np.zeros((rod.n + 1, 1), np.int64), np.full(rod.n + 1, -1, np.int64),
                           np.zeros((rod.n + 1, 3)), rod.sd_hard, np.zeros(rod.n), True)

    grad = np.zeros(nfree)
    energy(rod.x, rod.theta, grad)
    fd = np.zeros(nfree)
    for q in range(nfree):
        i, k = divmod(g0 + q, 4)
        for sgn in (1, -1):
            x, th = rod.x.copy(), rod.theta.copy()
            if k == 3:
                th[i] += sgn * h
            else:
                x[i, k] += sgn * h
            fd[q] += sgn * energy(x, th) / (2 * h)
    return {'rel_err': float(np.abs(grad - fd).max() / np.abs(grad).max()), 'dofs': nfree}


def navigation_penetration(steps: int = 400) -> dict:
    """Max wall penetration while the oracle navigates the moving Y bifurcation."""
    from guidewire_sim.core.harness.oracle import run_episode
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    sc = build_scene('ybif', moving=True)
    sim = Simulator(sc.motion, sc.wire)
    pens, bad, failed = [], [], 0
    for tgt, rot in (('T1', 0.4), ('T2', -2.0)):
        r = run_episode(sim, tgt, rot, max_steps=steps)
        pens.append(r['max_penetration_mm'])
        bad.append(r['max_penetration_unconverged_mm'])
        failed += r['failed_steps']
    return {'max_penetration_mm': float(max(pens)), 'non_converged_steps': failed,
            'max_penetration_unconverged_mm': float(max(bad))}


def run_all() -> dict:
    """All cases; the keys ``gwnav sim verify --json`` prints, plus details and pass flags."""
    cases = {
        'cantilever': cantilever_small(),
        'elastica': elastica_large(),
        'tip_curvature': tip_curvature(),
        'torsion': torsion(),
        'gradient': gradient_check(),
        'penetration': navigation_penetration(),
    }
    out = {
        'cantilever_rel_err': cases['cantilever']['rel_err'],
        'elastica_rel_err': cases['elastica']['rel_err'],
        'tip_curvature_rel_err': cases['tip_curvature']['rel_err'],
        'torsion_rel_err': cases['torsion']['rel_err'],
        'max_penetration_mm': cases['penetration']['max_penetration_mm'],
        'gradient_rel_err': cases['gradient']['rel_err'],
    }
    out['pass'] = {k: bool(out[k] <= TOLERANCES[k]) for k in TOLERANCES}
    out['all_pass'] = all(out['pass'].values())
    out['tolerances'] = dict(TOLERANCES)
    out['details'] = cases
    return out
