import numpy as np
from guidewire_sim.core import rod_solver as rs
from guidewire_sim.core.anatomy import Branch, Insertion, VesselTree
from guidewire_sim.core.contact import LumenGrid
from guidewire_sim.core.verify import clamped_rod

def setup(cone, seed=0):
    rod = clamped_rod(10.0, 10, tip_length_mm=4.0, tip_curvature_per_mm=0.3)
    tree = VesselTree('tube', Insertion(np.zeros(3), np.array([0, 0, 1.0])),
                      (Branch(0, None, np.array([[0, 0, -5.0], [0, 0, 25.0]]), np.array([8.0, 8.0])),))
    grid = LumenGrid.build(tree, rod.wire.radius_mm)
    rng = np.random.default_rng(seed)
    x0, th0 = rod.x.copy(), rod.theta.copy()
    rod.normal_force[:] = rng.uniform(0.01, 0.05, rod.n + 1)
    nv = rng.normal(size=(rod.n + 1, 3)); nv[:, 2] = 0.0
    rod.friction_normal[:] = nv / np.linalg.norm(nv, axis=1, keepdims=True)
    rod.prm[:] = 0.0
    rod.prm[rs.P_MU] = 0.1; rod.prm[rs.P_EPS] = 1e-3; rod.prm[rs.P_RW] = rod.wire.radius_mm
    rod.prm[rs.P_CONTACT] = 1.0; rod.prm[rs.P_CONE] = 1.0 if cone else 0.0
    return rod, grid, x0, th0, rng

def energy_fn(rod, grid, x0, th0, mu):
    d = rod.disc; g = grid
    g0 = 4 * rod.c + 3; nfree = 4 * rod.n + 3 - g0
    prm = rod.prm.copy(); prm[rs.P_MU] = mu
    def energy(x, th, want=False):
        gr = np.zeros(nfree); band = np.zeros((nfree, 11))
        E = rs.evaluate(x, th, rod.c, x0, th0, rod.a1_ref, rod.t_ref, d.lbar, d.vor, d.EI, d.GJ, d.EA, d.kbar, prm,
                        g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin, g.h, g.dims,
                        rod.normal_force, rod.friction_normal, np.zeros((rod.n + 1, 3)), want, gr, band,
                        rod.tang.copy(), rod.length.copy(), rod.a1.copy(), rod.m1.copy(), rod.m2.copy(),
                        np.zeros(rod.n + 1), np.zeros((rod.n + 1, 3)), np.zeros(rod.n + 1, np.int64),
                        np.zeros(rod.n + 1), np.zeros((2 * rod.n + 2, 64), np.int64), np.full(2 * rod.n + 2, -1, np.int64),
                        np.zeros((2 * rod.n + 2, 3)), np.zeros(2 * rod.n + 2), np.zeros(rod.n), True)
        return E, gr, band
    return energy, g0, nfree

for cone in (True, False):
    rod, grid, x0, th0, rng = setup(cone)
    x = x0 + rng.normal(0, 0.01, x0.shape); th = th0 + rng.normal(0, 0.05, th0.shape)
    x[:rod.c+1] = x0[:rod.c+1]; th[:rod.c] = th0[:rod.c]
    Ef, _, _ = energy_fn(rod, grid, x0, th0, 0.1)[0](x, th)
    E0, _, _ = energy_fn(rod, grid, x0, th0, 0.0)[0](x, th)
    print('cone', cone, 'friction energy', Ef - E0)
    on, g0, nfree = energy_fn(rod, grid, x0, th0, 0.1)
    off, _, _ = energy_fn(rod, grid, x0, th0, 0.0)
    def fgrad(x, th):
        return on(x, th, True)[1] - off(x, th, True)[1]
    def fen(x, th):
        return on(x, th)[0] - off(x, th)[0]
    G = fgrad(x, th)
    h = 1e-7
    fd = np.zeros(nfree); Hfd = np.zeros((nfree, nfree))
    for q in range(nfree):
        i, k = divmod(g0 + q, 4)
        xs = []
        for sgn in (1, -1):
            xx, tt = x.copy(), th.copy()
            if k == 3: tt[i] += sgn * h
            else: xx[i, k] += sgn * h
            fd[q] += sgn * fen(xx, tt) / (2 * h)
            Hfd[:, q] += sgn * fgrad(xx, tt) / (2 * h)
    band = on(x, th, True)[2] - off(x, th, True)[2]
    Hb = np.zeros((nfree, nfree))
    for j in range(nfree):
        for dd in range(11):
            if j + dd < nfree:
                Hb[j + dd, j] = Hb[j, j + dd] = band[j, dd]
    print(' grad rel err', np.abs(G - fd).max() / np.abs(G).max(), ' hess rel err', np.abs(Hb - Hfd).max() / np.abs(Hb).max())
