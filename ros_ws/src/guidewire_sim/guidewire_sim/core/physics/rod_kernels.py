"""Numba kernels of the discrete elastic rod (DER, Bergou et al. 2008/2010; gradients as in
Jawed, Novelia & O'Reilly, "A Primer on the Kinematics of Discrete Elastic Rods", 2018).

Degrees of freedom, in one vector ordered for a narrow band: ``[x_0, th_0, x_1, th_1, ..., th_{n-1}, x_n]``
(node positions in mm, edge material angles in rad), so the bending stencil of node i
(x_{i-1}, th_{i-1}, x_i, th_i, x_{i+1}) is the 11 consecutive entries starting at 4(i-1): half bandwidth 10.

Energies (mm, N, N mm), at interior node i with Voronoi length V_i:
  bending  EI_i / (2 V_i) * |kappa_i - kappa_bar_i|^2     (kappa = material curvature, 2-vector)
  twist    GJ_i / (2 V_i) * m_i^2                           (m = th_i - th_{i-1} + reference twist)
  stretch  EA_j lbar_j / 2 * (|e_j| / lbar_j - 1)^2
plus, per step (the incremental potential of an over-damped implicit step, paper eq. 2-3 with the
inertia replaced by viscous drag, which dominates for a wire in blood):
  drag     c_x / 2 |x_i - x_i^0|^2,  c_th / 2 (th_j - th_j^0)^2
  contact  k_c / 2 max(0, sd_i)^2, sd = signed distance of node i outside the lumen (union of capsules)
  friction mu N_i^0 f(|P_t (x_i - x_i^0 - w_i)|) + mu N_i^0 f(r_w |dth_i|)  (lagged Coulomb, Huber-smoothed f)
  loads    -F . x_n - T th_{n-1}
The Hessian is Gauss-Newton for bending and twist (positive semi-definite) and exact (with the
compression part of the geometric term dropped) for stretch and contact.
"""
from __future__ import annotations

import math

from numba import njit

BW = 10  # half bandwidth of the DOF ordering above
# smooth-min blending of capsules whose outward normals agree within ~25 degrees, fading out by ~45 degrees
GATE_COS_HI = 0.9
GATE_COS_LO = 0.7


# --------------------------------------------------------------------------- 3-vector helpers (tuples)
@njit(cache=True, inline='always')
def v3(a, i):
    return (a[i, 0], a[i, 1], a[i, 2])


@njit(cache=True, inline='always')
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, inline='always')
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline='always')
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline='always')
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, inline='always')
def scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


@njit(cache=True, inline='always')
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@njit(cache=True)
def transport(v, t1, t2):
    """Parallel transport of v by the minimal rotation taking unit t1 to unit t2 (Rodrigues)."""
    b = cross(t1, t2)
    s = norm(b)
    c = dot(t1, t2)
    if s < 1e-14:
        return v
    b = scale(b, 1.0 / s)
    ang = math.atan2(s, c)
    ca, sa = math.cos(ang), math.sin(ang)
    bxv = cross(b, v)
    bv = dot(b, v)
    return (v[0] * ca + bxv[0] * sa + b[0] * bv * (1 - ca),
            v[1] * ca + bxv[1] * sa + b[1] * bv * (1 - ca),
            v[2] * ca + bxv[2] * sa + b[2] * bv * (1 - ca))


@njit(cache=True)
def signed_angle(u, v, axis):
    """Angle from u to v about axis (all 3-tuples; u, v perpendicular to the unit axis)."""
    return math.atan2(dot(cross(u, v), axis), dot(u, v))


# --------------------------------------------------------------------------- frames
@njit(cache=True)
def compute_frames(x, theta, a1_old, t_old, first_edge, tang, length, a1, m1, m2):
    """Tangents, lengths, reference directors (time-parallel transported from the step start) and
    material directors of edges ``first_edge..n-1``. Arrays (n, 3) / (n,) are filled in place."""
    n = theta.shape[0]
    for j in range(first_edge, n):
        e = sub(v3(x, j + 1), v3(x, j))
        le = norm(e)
        t = scale(e, 1.0 / le)
        a = transport(v3(a1_old, j), v3(t_old, j), t)
        # re-orthonormalise against round-off
        a = sub(a, scale(t, dot(a, t)))
        a = scale(a, 1.0 / norm(a))
        b = cross(t, a)
        c, s = math.cos(theta[j]), math.sin(theta[j])
        for k in range(3):
            tang[j, k] = t[k]
            a1[j, k] = a[k]
            m1[j, k] = c * a[k] + s * b[k]
            m2[j, k] = -s * a[k] + c * b[k]
        length[j] = le


@njit(cache=True)
def node_strains(i, tang, length, a1, m1, m2, theta):
    """Curvature binormal, material curvatures and twist at interior node i."""
    te, tf = v3(tang, i - 1), v3(tang, i)
    # chi -> 0 for an edge folded back on the previous one: the energy becomes huge but stays finite,
    # so a line search rejects such a trial state instead of dividing by zero
    chi = max(1.0 + dot(te, tf), 1e-9)
    kb = scale(cross(te, tf), 2.0 / chi)
    m1e, m2e, m1f, m2f = v3(m1, i - 1), v3(m2, i - 1), v3(m1, i), v3(m2, i)
    k1 = 0.5 * dot(kb, add(m2e, m2f))
    k2 = -0.5 * dot(kb, add(m1e, m1f))
    ref = signed_angle(transport(v3(a1, i - 1), te, tf), v3(a1, i), tf)
    mtw = theta[i] - theta[i - 1] + ref
    return kb, chi, k1, k2, mtw


@njit(cache=True)
def strain_gradients(i, tang, length, m1, m2, kb, chi, k1, k2, g1, g2, gt):
    """Gradients (11,) of kappa1, kappa2 and twist at node i w.r.t. its stencil DOFs (Jawed et al.)."""
    te, tf = v3(tang, i - 1), v3(tang, i)
    ne, nf = length[i - 1], length[i]
    m1e, m2e, m1f, m2f = v3(m1, i - 1), v3(m2, i - 1), v3(m1, i), v3(m2, i)
    tt = scale(add(te, tf), 1.0 / chi)
    d1 = scale(add(m1e, m1f), 1.0 / chi)
    d2 = scale(add(m2e, m2f), 1.0 / chi)
    dk1de = scale(add(scale(tt, -k1), cross(tf, d2)), 1.0 / ne)
    dk1df = scale(sub(scale(tt, -k1), cross(te, d2)), 1.0 / nf)
    dk2de = scale(sub(scale(tt, -k2), cross(tf, d1)), 1.0 / ne)
    dk2df = scale(add(scale(tt, -k2), cross(te, d1)), 1.0 / nf)
    dmde = scale(kb, 0.5 / ne)
    dmdf = scale(kb, 0.5 / nf)
    for k in range(3):
        g1[k] = -dk1de[k]
        g1[4 + k] = dk1de[k] - dk1df[k]
        g1[8 + k] = dk1df[k]
        g2[k] = -dk2de[k]
        g2[4 + k] = dk2de[k] - dk2df[k]
        g2[8 + k] = dk2df[k]
        gt[k] = -dmde[k]
        gt[4 + k] = dmde[k] - dmdf[k]
        gt[8 + k] = dmdf[k]
    g1[3] = -0.5 * dot(kb, m1e)
    g1[7] = -0.5 * dot(kb, m1f)
    g2[3] = -0.5 * dot(kb, m2e)
    g2[7] = -0.5 * dot(kb, m2f)
    gt[3] = -1.0
    gt[7] = 1.0


# --------------------------------------------------------------------------- contact
@njit(cache=True)
def _capsule_gradient(n, seg_a, seg_b, seg_r, s, t):
    """Gradient of sd = |x - p(t)| - R(t) of a tapered capsule: the unit normal n, minus the radius slope
    dR/dt dt/dx inside the segment (t in (0, 1); the distance term needs no dt/dx, t minimises it)."""
    if t <= 0.0 or t >= 1.0:
        return n
    ab = sub(v3(seg_b, s), v3(seg_a, s))
    k = (seg_r[s, 1] - seg_r[s, 0]) / dot(ab, ab)
    return (n[0] - k * ab[0], n[1] - k * ab[1], n[2] - k * ab[2])


@njit(cache=True)
def _scan_capsules(p, seg_a, seg_b, seg_r, items, lo, hi, use_items, tau):
    """Smooth-min signed distance over candidate capsules: sd = m - tau log sum exp(-(sd_i - m) / tau),
    m = min sd_i, with its exact gradient sum w_i n_i. The hard min of a polyline's capsule union has
    kinks at every centerline vertex where Newton would stall; tau (mm) rounds them off. tau = 0 is
    the hard min. Also returns the closest segment, its projection fraction and the hard-min distance."""
    best = 1e30
    bseg = -1
    bt = 0.0
    for q in range(lo, hi):
        s = items[q] if use_items else q
        a = v3(seg_a, s)
        ab = sub(v3(seg_b, s), a)
        t = min(1.0, max(0.0, dot(sub(p, a), ab) / dot(ab, ab)))
        d = sub(sub(p, a), scale(ab, t))
        sd = norm(d) - ((1.0 - t) * seg_r[s, 0] + t * seg_r[s, 1])
        if sd < best:
            best = sd
            bseg = s
            bt = t
    if bseg < 0:
        return best, (0.0, 0.0, 1.0), bseg, bt, best
    a = v3(seg_a, bseg)
    d = sub(sub(p, a), scale(sub(v3(seg_b, bseg), a), bt))
    dist = norm(d)
    if dist < 1e-12:
        return best, (0.0, 0.0, 1.0), bseg, bt, best
    nb = scale(d, 1.0 / dist)
    if tau <= 0.0:
        return best, _capsule_gradient(nb, seg_a, seg_b, seg_r, bseg, bt), bseg, bt, best
    wsum = 0.0
    gx, gy, gz = 0.0, 0.0, 0.0
    for q in range(lo, hi):
        s = items[q] if use_items else q
        a = v3(seg_a, s)
        ab = sub(v3(seg_b, s), a)
        t = min(1.0, max(0.0, dot(sub(p, a), ab) / dot(ab, ab)))
        d = sub(sub(p, a), scale(ab, t))
        dist = norm(d)
        sd = dist - ((1.0 - t) * seg_r[s, 0] + t * seg_r[s, 1])
        z = (sd - best) / tau
        if z > 30.0 or dist < 1e-12:
            continue
        # blend only capsules whose walls face the same way (consecutive segments of a centerline);
        # where they face apart (the crotch between two branches) the union keeps its true edge
        cosang = (d[0] * nb[0] + d[1] * nb[1] + d[2] * nb[2]) / dist
        gate = min(1.0, max(0.0, (cosang - GATE_COS_LO) / (GATE_COS_HI - GATE_COS_LO)))
        if gate <= 0.0:
            continue
        w = gate * gate * (3.0 - 2.0 * gate) * math.exp(-z)
        gi = _capsule_gradient(scale(d, 1.0 / dist), seg_a, seg_b, seg_r, s, t)
        wsum += w
        gx += w * gi[0]
        gy += w * gi[1]
        gz += w * gi[2]
    return best - tau * math.log(wsum), (gx / wsum, gy / wsum, gz / wsum), bseg, bt, best


@njit(cache=True)
def lumen_distance(p, seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims, tau):
    """Signed distance of point p outside the lumen (union of tapered capsules; > 0 = outside).

    ``seg_r`` (S, 2) is the allowed radius at both segment ends (vessel radius minus wire radius).
    Returns (sd, gradient, segment, t, hard_sd): sd smoothed over ``tau`` (see _scan_capsules) and its
    gradient (the outward normal, of norm ~1), the closest segment index, its projection fraction and the
    exact union distance. Uses the uniform grid of candidate segments; scans all segments when p is
    outside the grid or its cell is empty (a wire far outside the vessels)."""
    ix = int(math.floor((p[0] - grid_origin[0]) / grid_h))
    iy = int(math.floor((p[1] - grid_origin[1]) / grid_h))
    iz = int(math.floor((p[2] - grid_origin[2]) / grid_h))
    if 0 <= ix < grid_dims[0] and 0 <= iy < grid_dims[1] and 0 <= iz < grid_dims[2]:
        c = (ix * grid_dims[1] + iy) * grid_dims[2] + iz
        res = _scan_capsules(p, seg_a, seg_b, seg_r, cell_items, cell_start[c], cell_start[c + 1], True, tau)
        if res[2] >= 0:
            return res
    return _scan_capsules(p, seg_a, seg_b, seg_r, cell_items, 0, seg_a.shape[0], False, tau)


#: at most this many candidate segments are kept per node (more: the node falls back to the grid)
MAX_CANDIDATES = 32


# --------------------------------------------------------------------------- band matrix
@njit(cache=True)
def band_add_block(band, g0, base, H, size):
    """Add symmetric local block H (size, size) at global DOFs base..base+size-1 into lower-band storage
    band[j, d] = A[j + d, j] of the free system starting at global DOF g0 (entries below g0 skipped)."""
    for a in range(size):
        ga = base + a - g0
        if ga < 0:
            continue
        for b in range(a + 1):
            gb = base + b - g0
            if gb < 0:
                continue
            band[gb, ga - gb] += H[a, b]


@njit(cache=True)
def band_cholesky_solve(band, rhs, nfree):
    """Solve A x = rhs in place for SPD banded A (lower storage, destroyed). Returns False if not SPD."""
    bw = band.shape[1] - 1
    for j in range(nfree):
        s = band[j, 0]
        for k in range(max(0, j - bw), j):
            lk = band[k, j - k]
            s -= lk * lk
        if s <= 0.0 or not math.isfinite(s):
            return False
        ljj = math.sqrt(s)
        band[j, 0] = ljj
        for i in range(j + 1, min(nfree, j + bw + 1)):
            s = band[j, i - j]
            for k in range(max(0, i - bw), j):
                s -= band[k, i - k] * band[k, j - k]
            band[j, i - j] = s / ljj
    for j in range(nfree):  # L y = b
        s = rhs[j]
        for k in range(max(0, j - bw), j):
            s -= band[k, j - k] * rhs[k]
        rhs[j] = s / band[j, 0]
    for j in range(nfree - 1, -1, -1):  # L^T x = y
        s = rhs[j]
        for i in range(j + 1, min(nfree, j + bw + 1)):
            s -= band[j, i - j] * rhs[i]
        rhs[j] = s / band[j, 0]
    return True


@njit(cache=True)
def all_strains(tang, length, a1, m1, m2, theta, kappa, twist):
    """Integrated material curvature (n+1, 2) and twist (n+1,) at every interior node (ends zero)."""
    n = theta.shape[0]
    kappa[:, :] = 0.0
    twist[:] = 0.0
    for i in range(1, n):
        _, _, k1, k2, m = node_strains(i, tang, length, a1, m1, m2, theta)
        kappa[i, 0] = k1
        kappa[i, 1] = k2
        twist[i] = m


@njit(cache=True)
def _curvature_hessian(k, te, tf, ne, nf, chi, tt, kb, X, Y, S, Me, Mf, sgn, Pe, Pf, tth_e, tth_f, w, H, scratch):
    """Add w * (second derivative of one material curvature) over the 11 stencil DOFs to H (full).

    Closed forms of Bergou et al. 2008 with the frame-transport correction of Panetta et al. 2019
    ("Discrete elastic rods" Hessians); X, Y, S, Me, Mf, sgn select kappa1 or kappa2 (see caller)."""
    ee = scratch[0]
    ff = scratch[1]
    ef = scratch[2]
    for p in range(3):
        for q in range(3):
            dpq = 1.0 if p == q else 0.0
            ee[p, q] = ((2 * k * tt[p] * tt[q] - X[p] * tt[q] - tt[p] * X[q]) / (ne * ne)
                        - k / (chi * ne * ne) * (dpq - te[p] * te[q]) + sgn * kb[p] * Me[q] / (2 * ne * ne))
            ff[p, q] = ((2 * k * tt[p] * tt[q] + Y[p] * tt[q] + tt[p] * Y[q]) / (nf * nf)
                        - k / (chi * nf * nf) * (dpq - tf[p] * tf[q]) + sgn * kb[p] * Mf[q] / (2 * nf * nf))
            ef[p, q] = (-k / (chi * ne * nf) * (dpq + te[p] * tf[q])
                        + (2 * k * tt[p] * tt[q] - X[p] * tt[q] + tt[p] * Y[q] - S[p, q]) / (ne * nf))
    # chain rule: e = x1 - x0, f = x2 - x1; blocks at 0 (x0), 4 (x1), 8 (x2)
    for p in range(3):
        for q in range(3):
            H[p, q] += w * ee[p, q]
            H[p, 4 + q] += w * (-ee[p, q] + ef[p, q])
            H[p, 8 + q] += w * (-ef[p, q])
            H[4 + p, q] += w * (-ee[p, q] + ef[q, p])
            H[4 + p, 4 + q] += w * (ee[p, q] - ef[p, q] - ef[q, p] + ff[p, q])
            H[4 + p, 8 + q] += w * (ef[p, q] - ff[p, q])
            H[8 + p, q] += w * (-ef[q, p])
            H[8 + p, 4 + q] += w * (ef[q, p] - ff[p, q])
            H[8 + p, 8 + q] += w * ff[p, q]
    H[3, 3] += w * tth_e
    H[7, 7] += w * tth_f
    kbpe = dot(kb, Pe)
    kbpf = dot(kb, Pf)
    txpe = cross(tf, Pe)
    txpf = cross(tf, Pf)
    expe = cross(te, Pe)
    expf = cross(te, Pf)
    for p in range(3):
        de_e = (0.5 * kbpe * tt[p] - txpe[p] / chi) / ne
        de_f = (0.5 * kbpf * tt[p] - txpf[p] / chi) / ne
        df_e = (0.5 * kbpe * tt[p] + expe[p] / chi) / nf
        df_f = (0.5 * kbpf * tt[p] + expf[p] / chi) / nf
        for col, de, df in ((3, de_e, df_e), (7, de_f, df_f)):
            H[p, col] += w * (-de)
            H[4 + p, col] += w * (de - df)
            H[8 + p, col] += w * df
            H[col, p] += w * (-de)
            H[col, 4 + p] += w * (de - df)
            H[col, 8 + p] += w * df


@njit(cache=True)
def bending_hessian_terms(i, tang, length, m1, m2, kb, chi, k1, k2, w1, w2, H, scratch):
    """Add w1 * d2(kappa1) + w2 * d2(kappa2) at node i to the 11x11 H (then symmetrised by the caller);
    ``scratch`` (4, 3, 3) work space."""
    te, tf = v3(tang, i - 1), v3(tang, i)
    ne, nf = length[i - 1], length[i]
    m1e, m2e, m1f, m2f = v3(m1, i - 1), v3(m2, i - 1), v3(m1, i), v3(m2, i)
    tt = scale(add(te, tf), 1.0 / chi)
    d1 = scale(add(m1e, m1f), 1.0 / chi)
    d2 = scale(add(m2e, m2f), 1.0 / chi)
    S = scratch[3]
    S[:, :] = 0.0
    # kappa1: X = tf x d2, Y = te x d2, S = [d2]x, M = m2, P = m1
    S[0, 1], S[0, 2], S[1, 0], S[1, 2], S[2, 0], S[2, 1] = -d2[2], d2[1], d2[2], -d2[0], -d2[1], d2[0]
    _curvature_hessian(k1, te, tf, ne, nf, chi, tt, kb, cross(tf, d2), cross(te, d2), S, m2e, m2f, 1.0,
                       m1e, m1f, -0.5 * dot(kb, m2e), -0.5 * dot(kb, m2f), w1, H, scratch)
    # kappa2: X = -(tf x d1), Y = -(te x d1), S = -[d1]x, M = m1 (sign -), P = m2
    S[0, 1], S[0, 2], S[1, 0], S[1, 2], S[2, 0], S[2, 1] = d1[2], -d1[1], -d1[2], d1[0], d1[1], -d1[0]
    _curvature_hessian(k2, te, tf, ne, nf, chi, tt, kb, scale(cross(tf, d1), -1.0), scale(cross(te, d1), -1.0),
                       S, m1e, m1f, -1.0, m2e, m2f, 0.5 * dot(kb, m1e), 0.5 * dot(kb, m1f), w2, H, scratch)


@njit(cache=True)
def hard_wall_distance(x, first, seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h, grid_dims, out):
    """Exact (hard-min) signed lumen distance of nodes ``first..n`` into ``out[:n+1]`` and of the middles of
    edges ``first-1..n-1`` into ``out[n+1:]`` (what penetration reports)."""
    n = x.shape[0] - 1
    for i in range(first, n + 1):
        s, _, _, _, _ = lumen_distance(v3(x, i), seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin,
                                       grid_h, grid_dims, 0.0)
        out[i] = s
    for j in range(max(first - 1, 0), n):
        p = (0.5 * (x[j, 0] + x[j + 1, 0]), 0.5 * (x[j, 1] + x[j + 1, 1]), 0.5 * (x[j, 2] + x[j + 1, 2]))
        s, _, _, _, _ = lumen_distance(p, seg_a, seg_b, seg_r, cell_start, cell_items, grid_origin, grid_h,
                                       grid_dims, 0.0)
        out[n + 1 + j] = s


@njit(cache=True)
def twist_hessian_terms(i, tang, length, kb, chi, w, H, scratch):
    """Add w * d2(reference twist)/dx2 at node i to the 11x11 H (Bergou et al. 2010; the twist is linear in
    the material angles). ``scratch`` (4, 3, 3) work space."""
    te, tf = v3(tang, i - 1), v3(tang, i)
    ne, nf = length[i - 1], length[i]
    tt = scale(add(te, tf), 1.0 / chi)
    ee = scratch[0]
    ff = scratch[1]
    ef = scratch[2]
    ae = add(te, tt)
    af = add(tf, tt)
    # [te]x, the cross-product matrix of te
    cx = ((0.0, -te[2], te[1]), (te[2], 0.0, -te[0]), (-te[1], te[0], 0.0))
    for p in range(3):
        for q in range(3):
            ee[p, q] = -0.25 / (ne * ne) * (kb[p] * ae[q] + ae[p] * kb[q])
            ff[p, q] = -0.25 / (nf * nf) * (kb[p] * af[q] + af[p] * kb[q])
            ef[p, q] = 0.5 / (ne * nf) * (2.0 / chi * cx[p][q] - kb[p] * tt[q])
    for p in range(3):
        for q in range(3):
            H[p, q] += w * ee[p, q]
            H[p, 4 + q] += w * (-ee[p, q] + ef[p, q])
            H[p, 8 + q] += w * (-ef[p, q])
            H[4 + p, q] += w * (-ee[p, q] + ef[q, p])
            H[4 + p, 4 + q] += w * (ee[p, q] - ef[p, q] - ef[q, p] + ff[p, q])
            H[4 + p, 8 + q] += w * (ef[p, q] - ff[p, q])
            H[8 + p, q] += w * (-ef[q, p])
            H[8 + p, 4 + q] += w * (ef[q, p] - ff[p, q])
            H[8 + p, 8 + q] += w * ff[p, q]
