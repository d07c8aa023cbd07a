"""Compiled inner loops of the reconstruction (numba): the Magnus steps and frame scan of the integration, the
curvature of the 'mechanics' field and its hat functions' integrals, and the capsule distances and the Jacobian
of the lumen. Each has a plain numpy twin in its caller's module that the tests compare it with.

The reconstruction runs at the FBG interrogator's rate (100 Hz on the graph), and with the lumen constraint it
integrates the wire and measures it against the vessels several times a sample: in numpy both are dominated
by the overhead of many small array operations.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .so3 import SMALL_ANGLE


@njit(cache=True)
def frame_scan(q: np.ndarray, frame0: np.ndarray, position0: np.ndarray, displacement: np.ndarray):
    """Frames (N+1, 3, 3) and positions (N+1, 3) of a wire integrated step by step: step k turns the frame by
    the unit quaternion ``q[k]`` (w, x, y, z; in the body frame: F_{k+1} = F_k R(q_k)) and moves the position by
    ``F_k displacement[k]`` (``displacement`` (N, 3) in the body frame of the step's start). The running product
    of the quaternions is renormalised every step."""
    n = q.shape[0]
    frames = np.empty((n + 1, 3, 3))
    pos = np.empty((n + 1, 3))
    frames[0] = frame0
    pos[0] = position0
    w, x, y, z = 1.0, 0.0, 0.0, 0.0
    for k in range(n):
        f = frames[k]
        for i in range(3):
            pos[k + 1, i] = pos[k, i] + f[i, 0] * displacement[k, 0] + f[i, 1] * displacement[k, 1] \
                + f[i, 2] * displacement[k, 2]
        qw, qx, qy, qz = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        w, x, y, z = (w * qw - x * qx - y * qy - z * qz, w * qx + x * qw + y * qz - z * qy,
                      w * qy - x * qz + y * qw + z * qx, w * qz + x * qy - y * qx + z * qw)
        norm = np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        r00, r01, r02 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)
        r10, r11, r12 = 2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)
        r20, r21, r22 = 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)
        for i in range(3):
            a0, a1, a2 = frame0[i, 0], frame0[i, 1], frame0[i, 2]
            frames[k + 1, i, 0] = a0 * r00 + a1 * r10 + a2 * r20
            frames[k + 1, i, 1] = a0 * r01 + a1 * r11 + a2 * r21
            frames[k + 1, i, 2] = a0 * r02 + a1 * r12 + a2 * r22
    return frames, pos


@njit(cache=True)
def capsule_distances(p: np.ndarray, a: np.ndarray, ab: np.ndarray, len2: np.ndarray, ra: np.ndarray,
                      rb: np.ndarray):
    """For points ``p`` (N, 3) and tapered capsules from ``a`` (S, 3) along ``ab`` (S, 3) (``len2`` = |ab|^2)
    with radii ``ra`` -> ``rb`` (S,): the signed distance (N,) to the nearest surface (< 0 inside), the unit
    direction (N, 3) from that capsule's axis to the point, and per capsule the smallest signed distance of any
    point (S,)."""
    n, s_count = p.shape[0], a.shape[0]
    best = np.full(n, np.inf)
    normal = np.zeros((n, 3))
    per_segment = np.full(s_count, np.inf)
    for j in range(n):
        px, py, pz = p[j, 0], p[j, 1], p[j, 2]
        for s in range(s_count):
            dx, dy, dz = px - a[s, 0], py - a[s, 1], pz - a[s, 2]
            t = (dx * ab[s, 0] + dy * ab[s, 1] + dz * ab[s, 2]) / len2[s]
            t = min(max(t, 0.0), 1.0)
            dx -= t * ab[s, 0]
            dy -= t * ab[s, 1]
            dz -= t * ab[s, 2]
            dist = np.sqrt(dx * dx + dy * dy + dz * dz)
            sd = dist - ((1.0 - t) * ra[s] + t * rb[s])
            if sd < per_segment[s]:
                per_segment[s] = sd
            if sd < best[j]:
                best[j] = sd
                inv = 1.0 / max(dist, 1e-12)
                normal[j, 0], normal[j, 1], normal[j, 2] = dx * inv, dy * inv, dz * inv
    return best, normal, per_segment


#: the 2-point Gauss points of a step (fractions of its length) and the coefficient of the 4th-order Magnus
#: commutator term: :func:`magnus_scan` and its numpy twin ``reconstruct._magnus`` share them
GAUSS_POINTS = (0.5 - np.sqrt(3.0) / 6.0, 0.5 + np.sqrt(3.0) / 6.0)
MAGNUS_COMMUTATOR = np.sqrt(3.0) / 12.0
_G0, _G1 = GAUSS_POINTS


@njit(cache=True)
def _rodrigues_tangent(x: float, y: float, z: float):
    """exp([v]x) e3 of the rotation vector v = (x, y, z) (``so3.exp_map_tangent`` for one vector)."""
    th2 = x * x + y * y + z * z
    th = np.sqrt(th2)
    if th < SMALL_ANGLE:
        a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        b = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th2
    return a * y + b * x * z, -a * x + b * y * z, 1.0 + b * (z * z - th2)


@njit(cache=True)
def magnus_scan(h: np.ndarray, w: np.ndarray, frame0: np.ndarray, position0: np.ndarray):
    """Frames (N+1, 3, 3) and positions (N+1, 3) of the wire integrated over steps of lengths ``h`` (N,) from
    ``frame0``, ``position0``: ``w`` (4N, 3) is the body Darboux vector at each step's two Gauss points and at
    the half-way points of the tangents there (four blocks of N, as ``reconstruct._magnus`` asks for them).
    The 4th-order Magnus increment ``h/2 (w1 + w2) + sqrt(3)/12 h^2 (w1 x w2)``, the 2-point Gauss rule on the
    positions, then :func:`frame_scan`: the numpy path of ``reconstruct._magnus`` in one pass."""
    n = h.shape[0]
    q = np.empty((n, 4))
    disp = np.empty((n, 3))
    for k in range(n):
        hk = h[k]
        a1, a2, a3 = w[k, 0], w[k, 1], w[k, 2]
        b1, b2, b3 = w[n + k, 0], w[n + k, 1], w[n + k, 2]
        c = MAGNUS_COMMUTATOR * hk * hk
        tx = 0.5 * hk * (a1 + b1) + c * (a2 * b3 - a3 * b2)
        ty = 0.5 * hk * (a2 + b2) + c * (a3 * b1 - a1 * b3)
        tz = 0.5 * hk * (a3 + b3) + c * (a1 * b2 - a2 * b1)
        th = np.sqrt(tx * tx + ty * ty + tz * tz)
        s = 0.5 - th * th / 48.0 if th < SMALL_ANGLE else np.sin(0.5 * th) / th
        q[k, 0], q[k, 1], q[k, 2], q[k, 3] = np.cos(0.5 * th), s * tx, s * ty, s * tz
        g0, g1 = _G0 * hk, _G1 * hk
        u1 = _rodrigues_tangent(g0 * w[2 * n + k, 0], g0 * w[2 * n + k, 1], g0 * w[2 * n + k, 2])
        u2 = _rodrigues_tangent(g1 * w[3 * n + k, 0], g1 * w[3 * n + k, 1], g1 * w[3 * n + k, 2])
        disp[k, 0] = 0.5 * hk * (u1[0] + u2[0])
        disp[k, 1] = 0.5 * hk * (u1[1] + u2[1])
        disp[k, 2] = 0.5 * hk * (u1[2] + u2[2])
    return frame_scan(q, frame0, position0, disp)


@njit(cache=True)
def mechanics_curvature(s: np.ndarray, knots: np.ndarray, mu: np.ndarray, rest_arc: np.ndarray,
                        rest_value: np.ndarray, direction: np.ndarray, soft_start: float, soft_compliance: float):
    """(N, 2) curvature ``k_rest(s) u + c(s) mu(s)`` of a 'mechanics' field (``mechanics.MechanicsField``,
    equation (1)) at arc lengths ``s`` (N,): ``mu`` (K, 2) linear between ``knots`` (K,), constant beyond the
    ends; the rest profile ``rest_value`` (M,) on cells ``rest_arc`` (M+1,) (the last cell includes its end);
    the compliance ``soft_compliance`` from ``soft_start`` on, 1 before. The numpy path of
    ``MechanicsField.curvature`` for a field without dense gauges and without the spline."""
    n, n_k, n_r = s.shape[0], knots.shape[0], rest_value.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        x = s[i]
        if x <= knots[0]:
            m0, m1 = mu[0, 0], mu[0, 1]
        elif x >= knots[n_k - 1]:
            m0, m1 = mu[n_k - 1, 0], mu[n_k - 1, 1]
        else:
            j = np.searchsorted(knots, x, side='right') - 1
            f = (x - knots[j]) / (knots[j + 1] - knots[j])
            m0 = mu[j, 0] + f * (mu[j + 1, 0] - mu[j, 0])
            m1 = mu[j, 1] + f * (mu[j + 1, 1] - mu[j, 1])
        r = 0.0
        jr = np.searchsorted(rest_arc, x, side='right') - 1
        if jr == n_r and x <= rest_arc[n_r] + 1e-9:
            jr = n_r - 1
        if 0 <= jr < n_r:
            r = rest_value[jr]
        c = soft_compliance if x >= soft_start else 1.0
        out[i, 0] = r * direction[0] + c * m0
        out[i, 1] = r * direction[1] + c * m1
    return out


@njit(cache=True)
def lumen_jacobian(b: np.ndarray, frames: np.ndarray, pos: np.ndarray, rows: np.ndarray, normal: np.ndarray):
    """(M, 2 nz) derivatives of the outward distances of the wire points ``rows`` (M,) (increasing indices into
    ``pos`` (N, 3)) along ``normal`` (M, 3) with respect to the null-space coordinates of the moment, the
    kappa1 block then the kappa2 block: ``b`` (N-1, nz) says how much each coordinate turns step i, about the
    step's f2 (kappa1) or -f1 (kappa2) (``frames`` (N, 3, 3)), and a turn of step i moves every point j > i by
    ``v_i x (p_j - pm_i)`` (``pm_i`` the step's middle). The numpy path of ``lumen.lumen_jacobian_numpy``, as
    running sums over the steps."""
    n1, nz = b.shape
    m_count = rows.shape[0]
    jac = np.zeros((m_count, 2 * nz))
    for block in range(2):
        axis = 1 - block
        sign = 1.0 - 2.0 * block
        s1 = np.zeros((nz, 3))           # sum over the steps so far of b v
        s2 = np.zeros((nz, 3))           # ... of b (v x pm)
        m = 0
        for j in range(n1 + 1):
            while m < m_count and rows[m] == j:
                px, py, pz = pos[j, 0], pos[j, 1], pos[j, 2]
                nx, ny, nn = normal[m, 0], normal[m, 1], normal[m, 2]
                for z in range(nz):
                    dx = s1[z, 1] * pz - s1[z, 2] * py - s2[z, 0]
                    dy = s1[z, 2] * px - s1[z, 0] * pz - s2[z, 1]
                    dz = s1[z, 0] * py - s1[z, 1] * px - s2[z, 2]
                    jac[m, block * nz + z] = dx * nx + dy * ny + dz * nn
                m += 1
            if j < n1:
                vx, vy, vz = sign * frames[j, 0, axis], sign * frames[j, 1, axis], sign * frames[j, 2, axis]
                mx, my, mz = 0.5 * (pos[j, 0] + pos[j + 1, 0]), 0.5 * (pos[j, 1] + pos[j + 1, 1]), \
                    0.5 * (pos[j, 2] + pos[j + 1, 2])
                cx, cy, cz = vy * mz - vz * my, vz * mx - vx * mz, vx * my - vy * mx
                for z in range(nz):
                    w = b[j, z]
                    s1[z, 0] += w * vx
                    s1[z, 1] += w * vy
                    s1[z, 2] += w * vz
                    s2[z, 0] += w * cx
                    s2[z, 1] += w * cy
                    s2[z, 2] += w * cz
    return jac


@njit(cache=True)
def hat_integrals(knots: np.ndarray, x: np.ndarray):
    """(N, K) integrals from ``knots[0]`` to ``x`` (N,) of the hat functions of increasing ``knots`` (K >= 2),
    the end ones held at 1 beyond the ends (``mechanics.hat_integrals_numpy``, the same in numpy)."""
    n_k, n = knots.shape[0], x.shape[0]
    # before[j, k]: the integral of hat k from knots[0] to knots[j] (segment i adds h_i / 2 to knots i, i + 1)
    before = np.zeros((n_k, n_k))
    for j in range(1, n_k):
        h = knots[j] - knots[j - 1]
        for k in range(n_k):
            before[j, k] = before[j - 1, k]
        before[j, j - 1] += 0.5 * h
        before[j, j] += 0.5 * h
    out = np.empty((n, n_k))
    for i in range(n):
        xi = x[i]
        j = np.searchsorted(knots, xi, side='right') - 1
        j = min(max(j, 0), n_k - 2)
        h = knots[j + 1] - knots[j]
        u = min(max((xi - knots[j]) / h, 0.0), 1.0)
        for k in range(n_k):
            out[i, k] = before[j, k]
        out[i, j] += h * (u - 0.5 * u * u)
        out[i, j + 1] += 0.5 * h * u * u
        out[i, 0] += min(xi - knots[0], 0.0)
        out[i, n_k - 1] += max(xi - knots[n_k - 1], 0.0)
    return out


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel now, on tiny inputs: a node calls this before it says
    it is ready, so that its first sample is not held up by seconds of compilation."""
    q = np.array([[1.0, 0.0, 0.0, 0.0]])
    frame_scan(q, np.eye(3), np.zeros(3), np.zeros((1, 3)))
    p = np.zeros((1, 3))
    ab = np.array([[0.0, 0.0, 1.0]])
    capsule_distances(p, p.copy(), ab, np.ones(1), np.ones(1), np.ones(1))
    magnus_scan(np.ones(1), np.zeros((4, 3)), np.eye(3), np.zeros(3))
    hat_integrals(np.array([0.0, 1.0]), np.zeros(1))
    lumen_jacobian(np.ones((1, 1)), np.stack([np.eye(3), np.eye(3)]), np.zeros((2, 3)), np.array([1]),
                   np.ones((1, 3)))
    mechanics_curvature(np.zeros(1), np.array([0.0, 1.0]), np.zeros((2, 2)), np.array([0.0, 1.0]), np.ones(1),
                        np.array([1.0, 0.0]), 0.5, 10.0)
