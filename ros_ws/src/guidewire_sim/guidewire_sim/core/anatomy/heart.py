"""Coronary-like test tree lying on the real CT's epicardial surface (heart label 51).

Every centerline follows the surface of heart ∪ aorta (labels 51, 52; the aorta is included so
that no vessel cuts through the aortic root) at an offset of its own radius, from a mask smoothed
with a 2 mm Gaussian (the 2.5 mm slices otherwise make a staircase). Branch 0 is a 3.8 mm
ostium segment running down the front of the ascending aorta to the aortic root; it splits into a
left system (left main -> LAD-like and circumflex-like, each branching twice more) and a right
coronary-like branch (one marginal). Each child heads for an anatomical landmark (``HEART_GOALS``):
the left main leaves the crease around the aortic root for the top of the anterior interventricular
groove, the LAD runs to the heart's apex with diagonals towards the lateral wall, the circumflex
follows the left atrioventricular groove round the back with obtuse marginals down the lateral
wall, and the RCA the right atrioventricular groove towards the crux. Bifurcation angles 35-55
degrees, segments 15-30 mm, radius 1.9 -> 1.5 mm. 4 targets T1..T4, 2-4 bifurcations deep, each
``target_before_end_mm`` before its branch end. The root runs straight within the surface (a
geodesic, no steering) from the insertion point to the first bifurcation, and every parent's last
``approach_window_diameters`` diameters are grown the same way: a guidewire's stiff shaft hugs the
outer wall of a bend, and a bend just before a bifurcation sends it into the outer daughter whatever
the orientation of its tip. That approach is measured within the surface (both daughters leave along
the surface, so its bend towards the heart favours neither). No branch has a kink (projecting a curve
onto the offset of a groove can fold it). A tree is restarted (up to ``max_restarts``) until every
check passes; deterministic from the seed.
"""
from __future__ import annotations

import dataclasses
import functools
import logging
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi

from guidewire_sim.core.anatomy.growth import (
    DistanceField,
    GrowthHooks,
    GrowthParams,
    GrowthRejected,
    TreeRules,
    crop_slices,
    grow_centerline,
    grow_plan_tree,
    make_field,
    point_at_arc,
    signed_distance,
    smooth_mask,
    split_territory,
    start_tangent,
    unit,
    validate_tree,
)
from guidewire_sim.core.anatomy.tree import AnatomyError, Branch, Insertion, VesselTree
from guidewire_sim.core.imaging.ct import load_ct

log = logging.getLogger(__name__)

#: root -> (left main -> (LAD -> (D1 'T', LAD mid -> (D2, LAD distal 'T')),
#:                        LCx -> (OM1, LCx mid -> (OM2 'T', LCx distal))),
#:          RCA -> (acute marginal, RCA distal 'T')). Target depths 2, 3, 4, 4.
HEART_PLAN = ((('T', (None, 'T')), (None, ('T', None))), (None, 'T'))

#: Where each child heads (patient mm, RAS+), by parent branch id in the breadth-first order of
#: ``HEART_PLAN`` (1 left main, 2 RCA, 3 LAD, 4 LCx, 8 LAD mid, 10 LCx mid). Read off this CT's
#: heart label: the aortic root is at about (-20, 22, -175), the anterior interventricular groove
#: starts below it at about (-35, 58, -186), the left atrioventricular groove runs from there
#: around the left border (x ~ -90) to the back (y ~ -25), the right one down the right border
#: (x ~ +10) to the crux (bottom, y ~ -5). ``'apex'`` is the heart's own apex (farthest heart voxel
#: along the principal axis towards left-anterior-inferior).
HEART_GOALS = {
    0: ((-35.0, 58.0, -186.0), (10.0, 35.0, -200.0)),      # left main below the crease | RCA, right AV groove
    1: ('apex', (-90.0, 5.0, -178.0)),                      # LAD | LCx along the left AV groove
    2: ((-15.0, 62.0, -205.0), (-25.0, -5.0, -212.0)),     # acute marginal over the RV | RCA to the crux
    3: ((-85.0, 55.0, -180.0), 'apex'),                     # first diagonal | LAD on to the apex
    4: ((-95.0, 15.0, -200.0), (-70.0, -25.0, -180.0)),    # first obtuse marginal | LCx on round the back
    8: ((-82.0, 30.0, -208.0), 'apex'),                     # second diagonal | distal LAD
    10: ((-85.0, -10.0, -202.0), (-50.0, -32.0, -182.0)),  # second obtuse marginal | distal LCx
}


@dataclass(frozen=True)
class HeartConfig:
    """Parameters of :func:`build_heart` (mm, degrees)."""

    entry_radius_mm: float = 1.9
    min_radius_mm: float = 1.5
    child_radius_factor: float = 0.95
    branch_taper: float = 0.98
    root_start_z_mm: float = -158.0
    root_length_mm: float = 24.0
    insertion_offset_mm: float = 3.0
    length_range_mm: tuple[float, float] = (15.0, 28.0)
    #: left main and right coronary: long enough to leave the crease around the aortic root
    trunk_length_range_mm: tuple[float, float] = (22.0, 30.0)
    angle_range_deg: tuple[float, float] = (35.0, 55.0)
    check_angle_deg: tuple[float, float] = (25.0, 70.0)
    min_length_mm: float = 12.0
    min_clearance_mm: float = 0.5
    #: centerline distance from the (raw) surface must be radius +- this (half a 2.5 mm slice + interpolation)
    surface_tolerance_mm: float = 1.5
    surface_smoothing_mm: float = 2.0
    target_before_end_mm: float = 7.0   # the J tip leads with its bend: leave room to reach the target
    #: straight approach: turning within the surface over the last approach_window_diameters diameters
    approach_window_diameters: float = 2.5
    max_approach_turn_deg: float = 10.0
    approach_margin_mm: float = 5.0
    #: no kinks: at most max_kink_deg of (3D) turning over any kink_window_mm (the tip jams in a kink)
    kink_window_mm: float = 4.0
    max_kink_deg: float = 35.0
    max_attempts: int = 25
    #: one restart takes ~0.3 s and succeeds about 1 time in 5, so 40 leave no seed behind (< 15 s)
    max_restarts: int = 40
    growth: GrowthParams = field(default_factory=lambda: GrowthParams(max_curvature_per_mm=0.07, goal_gain=0.9,
                                                                      avoid_gap_mm=2.5))

    def __post_init__(self) -> None:
        if not 0 < self.min_radius_mm <= self.entry_radius_mm:
            raise ValueError('need 0 < min_radius_mm <= entry_radius_mm')
        if not (0 < self.child_radius_factor <= 1 and 0 < self.branch_taper <= 1):
            raise ValueError('child_radius_factor and branch_taper must be in (0, 1]')
        lo, hi = self.length_range_mm
        if not self.min_length_mm <= lo <= hi:
            raise ValueError('need min_length_mm <= length_range_mm[0] <= length_range_mm[1]')
        a, b = self.angle_range_deg
        if not self.check_angle_deg[0] <= a <= b <= self.check_angle_deg[1]:
            raise ValueError('angle_range_deg must lie inside check_angle_deg')
        if self.root_length_mm <= self.insertion_offset_mm or self.max_attempts < 1 or self.max_restarts < 1:
            raise ValueError('root_length_mm > insertion_offset_mm and positive attempt counts needed')
        if self.surface_tolerance_mm <= 0:
            raise ValueError('surface_tolerance_mm must be > 0')
        if not (self.approach_window_diameters > 0 and self.max_approach_turn_deg > 0 and self.approach_margin_mm >= 0
                and self.kink_window_mm > 0 and self.max_kink_deg > 0):
            raise ValueError('need approach_window_diameters > 0, max_approach_turn_deg > 0, approach_margin_mm >= 0, '
                             'kink_window_mm > 0 and max_kink_deg > 0')

    @property
    def junction_zone_mm(self) -> float:
        return 3.0 * self.entry_radius_mm

    @property
    def rules(self) -> TreeRules:
        """The growth rules: every :class:`TreeRules` field this config has (same names)."""
        names = [f.name for f in dataclasses.fields(TreeRules) if hasattr(self, f.name)]
        return TreeRules(**{n: getattr(self, n) for n in names})


@dataclass(frozen=True)
class HeartFields:
    """Signed distances (mm, + outside) to heart ∪ aorta: ``smooth`` (growth), ``raw`` (checks).

    ``territory`` (N, 3): heart surface points away from the aorta; ``aorta_slices`` (M, 3) the
    centroids of the ascending aorta per slice.
    """

    smooth: DistanceField
    raw: DistanceField
    territory: np.ndarray
    aorta_centroids: np.ndarray
    apex: np.ndarray


@functools.lru_cache(maxsize=1)
def heart_fields(smoothing_mm: float = 2.0) -> HeartFields:
    ct = load_ct()
    heart, aorta = ct.mask('heart'), ct.mask('aorta')
    box = crop_slices(heart, ct, 25.0)
    sp = ct.spacing_mm
    body = heart[box] | aorta[box]
    raw = signed_distance(body, sp)
    smooth = signed_distance(smooth_mask(body, sp, smoothing_mm), sp)
    h = heart[box]
    surf = h & ~ndi.binary_erosion(h)
    far_from_aorta = ndi.distance_transform_edt(~aorta[box], sampling=sp) > 8.0
    sel = np.zeros_like(surf)
    sel[::2, ::2, :] = (surf & far_from_aorta)[::2, ::2, :]
    origin = np.array([s.start for s in box])
    territory = ct.voxel_to_patient(np.argwhere(sel) + origin)
    pts = ct.voxel_to_patient(np.argwhere(h) + origin)
    axis = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][0]
    axis = axis if axis @ np.array([-1.0, 1.0, -1.0]) > 0 else -axis    # towards left-anterior-inferior
    apex = pts[int(np.argmax((pts - pts.mean(0)) @ axis))]
    # ascending aorta: the aorta component in front of the spine (y > 0) in each slice above the root
    cents = []
    for k in range(aorta.shape[2]):
        lab, n = ndi.label(aorta[:, :, k])
        for c in range(1, n + 1):
            ij = np.argwhere(lab == c)
            if len(ij) < 100:
                continue
            p = ct.voxel_to_patient(np.array([[*ij.mean(0), k]]))[0]
            if p[1] > 0 and p[2] < -100:
                cents.append(p)
    return HeartFields(make_field(smooth, box, ct), make_field(raw, box, ct), territory, np.array(cents), apex)


def _projector(field: DistanceField):
    def normal(p: np.ndarray) -> np.ndarray:
        g = field.gradient(p)
        return g / max(np.linalg.norm(g), 1e-9)

    def project(p: np.ndarray, r: float) -> np.ndarray:
        """Move ``p`` along the field gradient onto the level set ``sdf = r`` (3 Newton steps)."""
        q = np.asarray(p, float).copy()
        for _ in range(3):
            q = q - (field(q) - r) * normal(q)
        return q
    return normal, project


def heart_surface_normal(fields: HeartFields):
    """``normal(p)``: (3,) patient mm -> unit outward normal (3,) of the growth surface (heart ∪ aorta, smoothed)."""
    return _projector(fields.smooth)[0]


def _root(fields: HeartFields, cfg: HeartConfig) -> np.ndarray:
    """Branch 0 (K, 3): down the front of the ascending aorta to the aortic root, on the surface.

    Grown without steering (straight within the surface, a geodesic), so that the wire comes to the
    first bifurcation along the insertion direction.
    """
    normal, project = _projector(fields.smooth)
    c = fields.aorta_centroids
    k = int(np.argmin(np.abs(c[:, 2] - cfg.root_start_z_mm)))
    start = project(c[k] + np.array([0.0, 30.0, 0.0]), cfg.entry_radius_mm)
    params = GrowthParams(max_curvature_per_mm=0.05, goal_gain=0.0, avoid_gap_mm=0.0, avoid_gain=0.0)
    return grow_centerline(start, np.array([0.0, 0.0, -1.0]), cfg.root_length_mm, start,
                           (cfg.entry_radius_mm, cfg.entry_radius_mm), params, normal=normal, project=project,
                           straight_end_mm=cfg.root_length_mm)


def surface_offset_error(fields: HeartFields, pts: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """(K,) |distance of each centerline point from the raw heart ∪ aorta surface - its radius| (mm)."""
    return np.abs(fields.raw(pts) - rad)


def build_heart(seed: int = 0, config: HeartConfig = HeartConfig()) -> VesselTree:
    """Coronary-like tree on the CT heart surface (4 targets T1..T4, 2-4 bifurcations deep), validated."""
    t0 = time.perf_counter()
    fields = heart_fields(config.surface_smoothing_mm)
    rng = np.random.default_rng(seed)
    for restart in range(config.max_restarts):
        try:
            tree = _grow_heart(fields, rng, config, f'heart-coronaries-s{seed}')
        except GrowthRejected as exc:
            log.info('heart seed %d restart %d: %s', seed, restart, exc)
            continue
        problems = validate_heart(tree, config, fields)
        if problems:
            log.info('heart seed %d restart %d rejected: %s', seed, restart, problems[0])
            continue
        log.info('heart seed %d built in %.1f s (%d branches)', seed, time.perf_counter() - t0, len(tree.branches))
        return tree
    raise AnatomyError(f'could not grow a valid heart tree for seed {seed} in {config.max_restarts} tries')


def _grow_heart(fields: HeartFields, rng: np.random.Generator, cfg: HeartConfig, name: str) -> VesselTree:
    normal, project = _projector(fields.smooth)
    root_pts = _root(fields, cfg)
    insertion = Insertion(point_at_arc(root_pts, cfg.insertion_offset_mm),
                          start_tangent(root_pts, cfg.insertion_offset_mm + 2.0))
    root = Branch(0, None, root_pts, np.full(len(root_pts), cfg.entry_radius_mm))

    def check(pts: np.ndarray, rad: np.ndarray) -> str | None:
        length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        if length < cfg.min_length_mm:
            return f'too short ({length:.1f} mm)'
        err = surface_offset_error(fields, pts, rad)
        if err.max() > cfg.surface_tolerance_mm - 0.2:
            return f'off the surface by {err.max():.2f} mm'
        return None

    def side(p_end, d_par, c_a, c_b):
        # in the tangent plane, so that both children start along the surface
        s = unit(np.cross(normal(p_end), d_par))
        return s if (c_a - c_b) @ s >= 0 else -s

    def split(pid, terr, p_end):
        if pid == 0:   # left system (patient left is -x in RAS+) and right coronary
            left = terr[:, 0] < p_end[0]
            return terr[left], terr[~left]
        return split_territory(terr)

    def goals(pid, t_a, t_b):
        if pid not in HEART_GOALS:
            return t_a.mean(0), t_b.mean(0)
        return tuple(fields.apex if g == 'apex' else np.array(g) for g in HEART_GOALS[pid])

    hooks = GrowthHooks(
        length=lambda pid, g: g.uniform(*(cfg.trunk_length_range_mm if pid == 0 else cfg.length_range_mm)),
        grow=lambda p0, d0, length, goal, radii, obst, straight: grow_centerline(
            p0, d0, length, goal, radii, cfg.growth, normal=normal, project=project, obstacles=obst,
            straight_end_mm=straight),
        check=check, side=side, split=split, goals=goals, surface_normal=normal)
    return grow_plan_tree(name, insertion, root, HEART_PLAN, fields.territory, rng, cfg.rules, hooks)


def validate_heart(tree: VesselTree, cfg: HeartConfig = HeartConfig(), fields: HeartFields | None = None) -> list[str]:
    """Every rule the heart tree must satisfy; returns the violated ones (empty list: valid)."""
    fields = fields or heart_fields(cfg.surface_smoothing_mm)

    def on_surface(b) -> str | None:
        err = surface_offset_error(fields, b.points, b.radius).max()
        if err > cfg.surface_tolerance_mm:
            return f'branch {b.id} is {err:.2f} mm off the epicardial offset surface'
        return None

    return validate_tree(tree, 4, cfg.min_length_mm, cfg.min_radius_mm, cfg.check_angle_deg, cfg.min_clearance_mm,
                         cfg.junction_zone_mm, branch_check=on_surface,
                         approach=(cfg.approach_window_diameters, cfg.max_approach_turn_deg),
                         surface_normal=heart_surface_normal(fields), kink=(cfg.kink_window_mm, cfg.max_kink_deg))
