"""Numba kernels of the simulator's per-step bookkeeping around the Newton solve (moving walls, the
introducer's prescribed nodes, the warm start, the lagged contact data), so a control step's Python
overhead stays small next to the solve. Arrays as in :class:`guidewire_sim.core.physics.rod.Rod`."""
from __future__ import annotations

import math

from numba import njit

from guidewire_sim.core.physics.rod_kernels import signed_angle, transport


@njit(cache=True)
def prepare_step(x, theta, a1_ref, t_ref, x0, th0, c, s_nodes, s_star, p, d, a1, rotation_rad,
                 seg, segt, point_index, pts_old, pts_new, moving, seg_a, seg_b, wall,
                 use_velocity, f_dt, last_dx, last_dth, max_predict_mm):
    """Save the step start (x0, th0); move the walls to ``pts_new`` and record each node's wall
    displacement at its last contact point (``wall``, friction acts on slip relative to the wall);
    place nodes 0..c and edges 0..c-1 in the introducer at ``p`` along ``d`` (material angle
    ``rotation_rad``, reference director ``a1``); with ``use_velocity`` warm-start the free part with
    the last step's motion scaled by ``f_dt`` unless a node would move more than ``max_predict_mm``.
    Returns whether the velocity warm start was applied."""
    n = theta.shape[0]
    x0[:, :] = x
    th0[:] = theta
    wall[:, :] = 0.0
    if moving:
        for i in range(c + 1, n + 1):
            sg = seg[i]
            if sg >= 0:
                t = segt[i]
                ia, ib = point_index[sg, 0], point_index[sg, 1]
                for k in range(3):
                    wall[i, k] = ((1 - t) * (pts_new[ia, k] - pts_old[ia, k])
                                  + t * (pts_new[ib, k] - pts_old[ib, k]))
        for sg in range(seg_a.shape[0]):
            ia, ib = point_index[sg, 0], point_index[sg, 1]
            for k in range(3):
                seg_a[sg, k] = pts_new[ia, k]
                seg_b[sg, k] = pts_new[ib, k]
    for i in range(c + 1):
        for k in range(3):
            x[i, k] = p[k] + (s_nodes[i] - s_star) * d[k]
    for j in range(c):
        theta[j] = rotation_rad
        for k in range(3):
            a1_ref[j, k] = a1[k]
            t_ref[j, k] = d[k]
    if use_velocity:
        # a snap in the last step (a node jumped) is no motion to extrapolate: caller falls back
        for i in range(c + 1, n + 1):
            if f_dt * math.sqrt(last_dx[i, 0] ** 2 + last_dx[i, 1] ** 2 + last_dx[i, 2] ** 2) > max_predict_mm:
                return False
        for i in range(c + 1, n + 1):
            for k in range(3):
                x[i, k] = x0[i, k] + f_dt * last_dx[i, k]
        for j in range(c, n):
            theta[j] = th0[j] + f_dt * last_dth[j]
        return True
    return False


@njit(cache=True)
def finish_step(x, theta, x0, th0, c, sd, nrm, contact_stiffness, a1, tang, a1_ref, t_ref,
                normal_force, friction_normal, last_dx, last_dth):
    """After a converged solve: this step's motion (next warm start), its frames as the next reference,
    and the lagged normal force and contact normal per node (next step's friction)."""
    n = theta.shape[0]
    for i in range(n + 1):
        for k in range(3):
            last_dx[i, k] = x[i, k] - x0[i, k]
        if i > c and sd[i] > 0.0:
            normal_force[i] = contact_stiffness * sd[i]
        else:
            normal_force[i] = 0.0
        nl = math.sqrt(nrm[i, 0] ** 2 + nrm[i, 1] ** 2 + nrm[i, 2] ** 2)
        for k in range(3):
            friction_normal[i, k] = nrm[i, k] / nl if nl > 1e-12 else 0.0
    for j in range(n):
        last_dth[j] = theta[j] - th0[j]
    for j in range(max(c - 1, 0), n):
        for k in range(3):
            a1_ref[j, k] = a1[j, k]
            t_ref[j, k] = tang[j, k]


@njit(cache=True)
def rebase_reference(a1_ref, t_ref, theta, first_edge):
    """Re-base the reference directors of edges ``first_edge..n-1`` on space-parallel transport from edge
    ``first_edge - 1`` (reference twist 0) and shift the material angles so the material frames, and the
    twist, are unchanged. Why: time-parallel references of a whirling pre-curved tip (the wire turned for
    several revolutions) drift apart until an edge pair's reference twist, a signed angle in (-pi, pi],
    wraps around, and the twist energy jumps by 2 pi GJ / l: the Newton line search then fails for good.
    Re-basing after every converged step keeps every reference twist near 0. The twist at node j,
    theta_j - theta_{j-1} + ref_j, is preserved by accumulating the old reference twists (exactly the
    values the energy used), never by re-measuring per edge angles modulo 2 pi."""
    n = theta.shape[0]
    j0 = max(first_edge, 1)
    prev_old = (a1_ref[j0 - 1, 0], a1_ref[j0 - 1, 1], a1_ref[j0 - 1, 2])
    prev_new = prev_old
    delta = 0.0
    for j in range(j0, n):
        te = (t_ref[j - 1, 0], t_ref[j - 1, 1], t_ref[j - 1, 2])
        tf = (t_ref[j, 0], t_ref[j, 1], t_ref[j, 2])
        old = (a1_ref[j, 0], a1_ref[j, 1], a1_ref[j, 2])
        delta += signed_angle(transport(prev_old, te, tf), old, tf)
        new = transport(prev_new, te, tf)
        # keep it exactly perpendicular to the tangent and unit (round-off accumulates along the rod)
        dn = new[0] * tf[0] + new[1] * tf[1] + new[2] * tf[2]
        new = (new[0] - dn * tf[0], new[1] - dn * tf[1], new[2] - dn * tf[2])
        nn = math.sqrt(new[0] ** 2 + new[1] ** 2 + new[2] ** 2)
        new = (new[0] / nn, new[1] / nn, new[2] / nn)
        theta[j] += delta
        a1_ref[j, 0], a1_ref[j, 1], a1_ref[j, 2] = new
        prev_old, prev_new = old, new
