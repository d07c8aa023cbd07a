"""Incremental-potential evaluation and banded Newton solve of one quasi-static rod step (numba).

See :mod:`guidewire_sim.core.physics.rod_kernels` for the DOF layout and the energy terms. The free system
starts at global DOF ``g0 = 4 c + 3`` (material angle of edge c, the edge leaving the clamp): nodes
0..c and edges 0..c-1 are prescribed (inside the introducer, or the clamp of a verification case).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from guidewire_sim.core.physics.rod_kernels import (
    BW,
    MAX_CANDIDATES,
    _scan_capsules,
    band_add_block,
    band_cholesky_solve,
    bending_hessian_terms,
    compute_frames,
    dot,
    lumen_distance,
    node_strains,
    strain_gradients,
    twist_hessian_terms,
    v3,
)

# indices of the float parameter vector ``prm`` passed to the kernels
P_DRAG_X, P_DRAG_TH, P_KC, P_MU, P_EPS, P_RW, P_FX, P_FY, P_FZ, P_TTIP, P_CONTACT, P_TAU = range(12)
N_PRM = 12
#: integrated curvature mismatch below which the exact bending Hessian terms are skipped
EXACT_HESSIAN_MIN_STRAIN = 1e-4
#: a contact point's candidate segments (those within CAND_WINDOW_MM of its nearest capsule) stay valid until
#: it moves CAND_MOVE_MM from where they were listed: a capsule distance changes at most ~1.1 |dx| (1 + the
#: radius taper), so no segment outside the window can become the nearest or enter the smooth-min blend
#: (0.2 mm covers the blend)
CAND_MOVE_MM = 0.3
CAND_WINDOW_MM = 2.2 * CAND_MOVE_MM + 0.2
# indices of the stats vector filled by newton()
S_ITERS, S_CONVERGED, S_GRAD, S_ENERGY, S_FAIL, S_BACKTRACKS, S_GN_FALLBACKS = range(7)
N_STATS = 7


@njit(cache=True)
def _point_distance(p, idx, cand, ccount, cpos, seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h,
                    grid_dims, tau):
    """Lumen distance of contact point ``idx`` (a node, or n + 1 + j for the middle of edge j) at p, from its
    candidate list while p is within CAND_MOVE_MM of where that list was made. Otherwise the point's grid
    cell is scanned once, the list re-made from it (segments within CAND_WINDOW_MM of the nearest), and the
    distance taken from the new list: a list always holds the nearest capsule and every one near it."""
    if ccount[idx] >= 0:
        mx, my, mz = p[0] - cpos[idx, 0], p[1] - cpos[idx, 1], p[2] - cpos[idx, 2]
        if mx * mx + my * my + mz * mz <= CAND_MOVE_MM * CAND_MOVE_MM:
            res = _scan_capsules(p, seg_a, seg_b, seg_r, cand[idx], 0, ccount[idx], True, tau)
            if res[2] >= 0:
                return res
    ix = int(math.floor((p[0] - grid_origin[0]) / grid_h))
    iy = int(math.floor((p[1] - grid_origin[1]) / grid_h))
    iz = int(math.floor((p[2] - grid_origin[2]) / grid_h))
    if 0 <= ix < grid_dims[0] and 0 <= iy < grid_dims[1] and 0 <= iz < grid_dims[2]:
        cell = (ix * grid_dims[1] + iy) * grid_dims[2] + iz
        lo, hi = cell_start[cell], cell_start[cell + 1]
        if hi > lo:
            sds = np.empty(hi - lo)
            best = 1e30
            for q in range(lo, hi):
                sgi = cell_items[q]
                a = (seg_a[sgi, 0], seg_a[sgi, 1], seg_a[sgi, 2])
                abx, aby, abz = seg_b[sgi, 0] - a[0], seg_b[sgi, 1] - a[1], seg_b[sgi, 2] - a[2]
                apx, apy, apz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
                t = min(1.0, max(0.0, (apx * abx + apy * aby + apz * abz) / (abx * abx + aby * aby + abz * abz)))
                dx, dy, dz = apx - t * abx, apy - t * aby, apz - t * abz
                sd = math.sqrt(dx * dx + dy * dy + dz * dz) - ((1.0 - t) * seg_r[sgi, 0] + t * seg_r[sgi, 1])
                sds[q - lo] = sd
                best = min(best, sd)
            m = 0
            for q in range(lo, hi):
                if sds[q - lo] <= best + CAND_WINDOW_MM:
                    if m == cand.shape[1]:
                        m = -1
                        break
                    cand[idx, m] = cell_items[q]
                    m += 1
            ccount[idx] = m
            for k in range(3):
                cpos[idx, k] = p[k]
            if m > 0:
                return _scan_capsules(p, seg_a, seg_b, seg_r, cand[idx], 0, m, True, tau)
    ccount[idx] = -1
    return lumen_distance(p, seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims, tau)


@njit(cache=True)
def evaluate(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
             seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
             normal_force0, normal0, wall_disp, want_grad, grad, band,
             tang, length, a1, m1, m2, sd, nrm, seg, segt, cand, ccount, cpos, sd_hard, sdm, exact):
    """Incremental potential of the step at (x, theta); optionally its gradient and GN band Hessian
    over the free DOFs (``grad`` (nfree,), ``band`` (nfree, BW+1), zeroed here). Also fills per-node
    signed lumen distance ``sd``, outward normal ``nrm``, closest segment ``seg`` and fraction ``segt``."""
    n = theta.shape[0]
    g0 = 4 * c + 3
    if want_grad:
        grad[:] = 0.0
        band[:, :] = 0.0
    first_edge = max(c - 1, 0)
    compute_frames(x, theta, a1_old, t_old, first_edge, tang, length, a1, m1, m2)
    E = 0.0
    g1 = np.empty(11)
    g2 = np.empty(11)
    gt = np.empty(11)
    H = np.empty((11, 11))
    scratch = np.empty((4, 3, 3))
    # ---- bending and twist at interior nodes touching a free DOF
    for i in range(max(c, 1), n):
        kb, chi, k1, k2, mtw = node_strains(i, tang, length, a1, m1, m2, theta)
        d1 = k1 - kbar[i, 0]
        d2 = k2 - kbar[i, 1]
        # the clamp ends at node c: its turning is spread over the free half-edge only
        V = vor[i] if i != c else 0.5 * lbar[c]
        wb = EI[i] / V
        wt = GJ[i] / V
        E += 0.5 * wb * (d1 * d1 + d2 * d2) + 0.5 * wt * mtw * mtw
        if want_grad:
            strain_gradients(i, tang, length, m1, m2, kb, chi, k1, k2, g1, g2, gt)
            base = 4 * (i - 1)
            for a in range(11):
                ga = base + a - g0
                if ga >= 0:
                    grad[ga] += wb * (d1 * g1[a] + d2 * g2[a]) + wt * mtw * gt[a]
                for b in range(11):
                    H[a, b] = wb * (g1[a] * g1[b] + g2[a] * g2[b]) + wt * gt[a] * gt[b]
            # the exact curvature terms are weighted by kappa - kappa_bar: skip them where that is
            # negligible (the straight shaft), they then change nothing but the cost
            if exact and abs(d1) + abs(d2) > EXACT_HESSIAN_MIN_STRAIN:
                bending_hessian_terms(i, tang, length, m1, m2, kb, chi, k1, k2, wb * d1, wb * d2, H, scratch)
            if exact and abs(mtw) > EXACT_HESSIAN_MIN_STRAIN:
                # a twisted wire (turned against friction) needs the twist's curvature too
                twist_hessian_terms(i, tang, length, kb, chi, wt * mtw, H, scratch)
            if exact:
                for a in range(11):
                    for b in range(a):
                        H[a, b] = 0.5 * (H[a, b] + H[b, a])
            band_add_block(band, g0, base, H, 11)
    # ---- stretch of free edges
    for j in range(c, n):
        le = length[j]
        eps = le / lbar[j] - 1.0
        E += 0.5 * EA[j] * lbar[j] * eps * eps
        if want_grad:
            t = v3(tang, j)
            f = EA[j] * eps
            # geometric stiffness: exact (negative under compression, it is what lets Newton follow
            # buckling) in the exact Hessian, clamped at 0 in the positive-definite fallback
            geo = EA[j] * (eps if exact else max(eps, 0.0)) / le
            base = 4 * j
            for k in range(3):
                if base + k - g0 >= 0:
                    grad[base + k - g0] -= f * t[k]
                grad[base + 4 + k - g0] += f * t[k]
            # block over x_j (0..2), th_j (3, zero), x_{j+1} (4..6)
            for a in range(7):
                for b in range(a + 1):
                    H[a, b] = 0.0
            for p in range(3):
                for q in range(p + 1):
                    kpq = EA[j] / lbar[j] * t[p] * t[q] + geo * ((1.0 if p == q else 0.0) - t[p] * t[q])
                    H[p, q] = kpq
                    H[4 + p, 4 + q] = kpq
                for q in range(3):
                    kpq = EA[j] / lbar[j] * t[p] * t[q] + geo * ((1.0 if p == q else 0.0) - t[p] * t[q])
                    H[4 + p, q] = -kpq
            band_add_block(band, g0, base, H, 7)
    # ---- per-node drag, contact, friction, tip load
    drag_x, drag_th, kc, mu, eps_s, rw = prm[P_DRAG_X], prm[P_DRAG_TH], prm[P_KC], prm[P_MU], prm[P_EPS], prm[P_RW]
    use_contact = prm[P_CONTACT] > 0.5
    for i in range(c + 1, n + 1):
        base = 4 * i - g0
        dx = (x[i, 0] - x0[i, 0], x[i, 1] - x0[i, 1], x[i, 2] - x0[i, 2])
        E += 0.5 * drag_x * dot(dx, dx)
        if want_grad:
            for k in range(3):
                grad[base + k] += drag_x * dx[k]
                band[base + k, 0] += drag_x
        if not use_contact:
            continue
        s, nv, sg, st, sh = _point_distance(v3(x, i), i, cand, ccount, cpos, seg_a, seg_b, seg_r, cell_start,
                                            cell_items, grid_origin, grid_h, grid_dims, prm[P_TAU])
        sd_hard[i] = sh
        sd[i] = s
        seg[i] = sg
        segt[i] = st
        for k in range(3):
            nrm[i, k] = nv[k]
        if s > 0.0:
            E += 0.5 * kc * s * s
            if want_grad:
                dist = s + (1.0 - st) * seg_r[sg, 0] + st * seg_r[sg, 1]
                curv = kc * s / max(dist, 1e-9)
                for k in range(3):
                    grad[base + k] += kc * s * nv[k]
                for a in range(3):
                    for b in range(a + 1):
                        eye = 1.0 if a == b else 0.0
                        band[base + b, a - b] += kc * nv[a] * nv[b] + curv * (eye - nv[a] * nv[b])
        N = normal_force0[i]
        if N > 0.0 and mu > 0.0:
            # sliding friction against the (moving) wall, tangential slip u = P_t (dx - w)
            r = (dx[0] - wall_disp[i, 0], dx[1] - wall_disp[i, 1], dx[2] - wall_disp[i, 2])
            # tangent plane lagged with the normal force (from the step start): the friction potential
            # is then a true function of x, consistent with its gradient (IPC-style lagging)
            nv = v3(normal0, i)
            rn = dot(r, nv)
            u = (r[0] - rn * nv[0], r[1] - rn * nv[1], r[2] - rn * nv[2])
            um = math.sqrt(dot(u, u))
            sliding = um >= eps_s
            if not sliding:
                E += mu * N * um * um / (2.0 * eps_s)
                fs = mu * N / eps_s
            else:
                E += mu * N * (um - 0.5 * eps_s)
                fs = mu * N / um
            if want_grad:
                for k in range(3):
                    grad[base + k] += fs * u[k]
                # exact Hessian of the Huber potential: sticking, mu N / eps on the tangent plane; sliding,
                # mu N / |u| across the slip direction and nothing along it (Coulomb force is constant there)
                for a in range(3):
                    for b in range(a + 1):
                        eye = 1.0 if a == b else 0.0
                        hab = eye - nv[a] * nv[b]
                        if sliding:
                            hab -= u[a] * u[b] / (um * um)
                        band[base + b, a - b] += fs * hab
            # torsional friction: spin of the wire surface against the wall
            if i < n:
                dth = 0.5 * ((theta[i - 1] - theta0[i - 1]) + (theta[i] - theta0[i]))
                wgt = 0.5
            else:
                dth = theta[i - 1] - theta0[i - 1]
                wgt = 1.0
            us = rw * abs(dth)
            if us < eps_s:
                E += mu * N * us * us / (2.0 * eps_s)
                ft = mu * N * rw * rw / eps_s
                fth = ft                      # sticking: quadratic
            else:
                E += mu * N * (us - 0.5 * eps_s)
                ft = mu * N * rw * rw / us
                fth = 0.0                     # spinning: constant torque, no curvature
            if want_grad:
                ga = 4 * (i - 1) + 3 - g0
                gb = 4 * i + 3 - g0
                if ga >= 0:
                    grad[ga] += ft * dth * wgt
                    band[ga, 0] += fth * wgt * wgt
                if i < n:
                    grad[gb] += ft * dth * wgt
                    band[gb, 0] += fth * wgt * wgt
                    if ga >= 0:
                        band[ga, gb - ga] += fth * wgt * wgt
    # ---- edge middles: the same wall penalty, half of it on each end node (no friction there)
    if use_contact:
        for j in range(c, n):
            # a middle cannot be outside when an end node is deeper inside than ~half the edge (the
            # distance is 1.1-Lipschitz): skip it, its penalty is exactly zero then
            if j > c and min(sd[j], sd[j + 1]) + 0.55 * length[j] < -0.05:
                sdm[j] = -1.0
                sd_hard[n + 1 + j] = -1.0
                continue
            p = (0.5 * (x[j, 0] + x[j + 1, 0]), 0.5 * (x[j, 1] + x[j + 1, 1]), 0.5 * (x[j, 2] + x[j + 1, 2]))
            s, nv, sg, st, sh = _point_distance(p, n + 1 + j, cand, ccount, cpos, seg_a, seg_b, seg_r, cell_start,
                                                cell_items, grid_origin, grid_h, grid_dims, prm[P_TAU])
            sd_hard[n + 1 + j] = sh
            sdm[j] = s
            if s > 0.0:
                E += 0.5 * kc * s * s
                if want_grad:
                    dist = s + (1.0 - st) * seg_r[sg, 0] + st * seg_r[sg, 1]
                    curv = kc * s / max(dist, 1e-9)
                    ba, bb = 4 * j - g0, 4 * (j + 1) - g0
                    for k in range(3):
                        if ba >= 0:
                            grad[ba + k] += 0.5 * kc * s * nv[k]
                        grad[bb + k] += 0.5 * kc * s * nv[k]
                    for a in range(3):
                        for b in range(3):
                            eye = 1.0 if a == b else 0.0
                            hab = 0.25 * (kc * nv[a] * nv[b] + curv * (eye - nv[a] * nv[b]))
                            if b <= a:
                                if ba >= 0:
                                    band[ba + b, a - b] += hab
                                band[bb + b, a - b] += hab
                            if ba >= 0:
                                band[ba + a, bb + b - ba - a] += hab
    # ---- drag on free material angles, tip load
    for j in range(c, n):
        dth = theta[j] - theta0[j]
        E += 0.5 * drag_th * dth * dth
        if want_grad:
            gj = 4 * j + 3 - g0
            grad[gj] += drag_th * dth
            band[gj, 0] += drag_th
    E -= prm[P_FX] * x[n, 0] + prm[P_FY] * x[n, 1] + prm[P_FZ] * x[n, 2] + prm[P_TTIP] * theta[n - 1]
    if want_grad:
        gtip = 4 * n - g0
        grad[gtip] -= prm[P_FX]
        grad[gtip + 1] -= prm[P_FY]
        grad[gtip + 2] -= prm[P_FZ]
        grad[4 * (n - 1) + 3 - g0] -= prm[P_TTIP]
    return E


@njit(cache=True)
def _apply(x, theta, xs, ths, g0, step, alpha):
    n = theta.shape[0]
    nfree = 4 * n + 3 - g0
    for q in range(nfree):
        g = g0 + q
        i, k = g // 4, g % 4
        if k == 3:
            theta[i] = ths[i] + alpha * step[q]
        else:
            x[i, k] = xs[i, k] + alpha * step[q]


@njit(cache=True)
def newton(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
           seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
           normal_force0, normal0, wall_disp, max_iter, tol_grad, max_dx_mm, max_dth_rad, stats,
           tang, length, a1, m1, m2, sd, nrm, seg, segt, sd_hard):
    """Minimise the step's incremental potential over the free DOFs, in place on (x, theta).

    Damped Newton: exact bending Hessian (Gauss-Newton where that is not positive definite), banded
    Cholesky, Armijo backtracking, per-iteration move limits. ``stats`` gets iterations, converged
    flag, final max |gradient|, energy, failure code (0 ok, 1 not SPD, 2 line search failed, 3 non-finite)."""
    n = theta.shape[0]
    g0 = 4 * c + 3
    nfree = 4 * n + 3 - g0
    grad = np.zeros(nfree)
    band = np.zeros((nfree, BW + 1))
    gsave = np.zeros(nfree)
    sd_start = np.zeros(n + 1)
    contact_tol_mm = 1e-4
    cand = np.empty((2 * n + 1, MAX_CANDIDATES), np.int64)
    ccount = np.full(2 * n + 1, -1, np.int64)
    cpos = np.zeros((2 * n + 1, 3))
    sdm = np.zeros(n)
    sdm_start = np.zeros(n)
    step = np.empty(nfree)
    xs = x.copy()
    ths = theta.copy()
    stats[S_FAIL] = 0.0
    stats[S_CONVERGED] = 0.0
    stats[S_BACKTRACKS] = 0.0
    stats[S_GN_FALLBACKS] = 0.0
    E = evaluate(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
                 seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
                 normal_force0, normal0, wall_disp, True, grad, band, tang, length, a1, m1, m2, sd, nrm, seg, segt,
                 cand, ccount, cpos, sd_hard, sdm, True)
    it = 0
    gmax = 0.0
    while True:
        gmax = 0.0
        for q in range(nfree):
            gmax = max(gmax, abs(grad[q]))
        if not math.isfinite(gmax) or not math.isfinite(E):
            stats[S_FAIL] = 3.0
            break
        if gmax < tol_grad:
            stats[S_CONVERGED] = 1.0
            break
        if it >= max_iter:
            break
        it += 1
        gsave[:] = grad
        for q in range(nfree):
            step[q] = -grad[q]
        if not band_cholesky_solve(band, step, nfree):
            # exact Hessian indefinite (e.g. compression): fall back to the PSD Gauss-Newton one
            stats[S_GN_FALLBACKS] += 1.0
            evaluate(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
                     seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
                     normal_force0, normal0, wall_disp, True, grad, band, tang, length, a1, m1, m2, sd, nrm, seg, segt,
                     cand, ccount, cpos, sd_hard, sdm, False)
            for q in range(nfree):
                step[q] = -grad[q]
            if not band_cholesky_solve(band, step, nfree):
                stats[S_FAIL] = 1.0
                break
        # move limits: keep each iteration local (no jumping across thin walls)
        smax_x = 0.0
        smax_t = 0.0
        slope = 0.0
        for q in range(nfree):
            slope += step[q] * gsave[q]
            if (g0 + q) % 4 == 3:
                smax_t = max(smax_t, abs(step[q]))
            else:
                smax_x = max(smax_x, abs(step[q]))
        alpha = 1.0
        if smax_x > max_dx_mm:
            alpha = max_dx_mm / smax_x
        if smax_t * alpha > max_dth_rad:
            alpha = max_dth_rad / smax_t
        xs[:, :] = x
        ths[:] = theta
        sd_start[:] = sd
        sdm_start[:] = sdm
        accepted = False
        cut_done = False
        for ls in range(30):
            _apply(x, theta, xs, ths, g0, step, alpha)
            # the first trial also assembles the next Hessian: one evaluation per accepted iteration
            Et = evaluate(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
                          seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
                          normal_force0, normal0, wall_disp, ls == 0, grad, band, tang, length, a1, m1, m2, sd, nrm,
                          seg, segt, cand, ccount, cpos, sd_hard, sdm, True)
            if not cut_done and prm[P_CONTACT] > 0.5:
                # active-set step truncation: stop where the first new contact just touches the wall,
                # so the next iteration sees that contact in its Hessian (instead of halving blindly)
                cut_done = True
                a_cut = 1.0
                for i in range(c + 1, n + 1):
                    if sd_start[i] < 0.0 and sd[i] > contact_tol_mm:
                        a_cut = min(a_cut, (contact_tol_mm - sd_start[i]) / (sd[i] - sd_start[i]))
                for j in range(c, n):
                    if sdm_start[j] < 0.0 and sdm[j] > contact_tol_mm:
                        a_cut = min(a_cut, (contact_tol_mm - sdm_start[j]) / (sdm[j] - sdm_start[j]))
                if a_cut < 1.0:
                    alpha *= max(a_cut, 1e-3)
                    stats[S_BACKTRACKS] += 1.0
                    continue
            if math.isfinite(Et) and Et <= E + 1e-4 * alpha * slope + 1e-12 * abs(E):
                accepted = True
                break
            alpha *= 0.5
            stats[S_BACKTRACKS] += 1.0
        if accepted:
            # re-base the reference frames on the new iterate: the DER gradients are exact at the
            # reference configuration, so Newton keeps its quadratic convergence (frames unchanged)
            for j in range(max(c - 1, 0), n):
                for k in range(3):
                    a1_old[j, k] = a1[j, k]
                    t_old[j, k] = tang[j, k]
            if ls > 0:
                Et = evaluate(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
                              seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
                              normal_force0, normal0, wall_disp, True, grad, band, tang, length, a1, m1, m2, sd, nrm,
                              seg, segt, cand, ccount, cpos, sd_hard, sdm, True)
            E = Et
            continue
        x[:, :] = xs
        theta[:] = ths
        stats[S_FAIL] = 2.0
        E = evaluate(x, theta, c, x0, theta0, a1_old, t_old, lbar, vor, EI, GJ, EA, kbar, prm,
                     seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims,
                     normal_force0, normal0, wall_disp, True, grad, band, tang, length, a1, m1, m2, sd, nrm, seg, segt,
                 cand, ccount, cpos, sd_hard, sdm, True)
        gmax = 0.0
        for q in range(nfree):
            gmax = max(gmax, abs(grad[q]))
        # no descent left means we sit at the minimum up to round-off: accept only a tiny gradient
        if gmax < 100.0 * tol_grad:
            stats[S_CONVERGED] = 1.0
        break
    stats[S_ITERS] = it
    stats[S_GRAD] = gmax
    stats[S_ENERGY] = E
    return E
