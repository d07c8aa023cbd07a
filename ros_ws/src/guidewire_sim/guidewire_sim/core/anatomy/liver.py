"""Hepatic venous test tree grown inside the real CT's liver, draining into its inferior vena cava.

Branch 0 is a 7 mm piece of the IVC just below the right atrium (label 63's upper end), traversed
downwards as in a transjugular hepatic-vein access: the insertion point is in the IVC and the wire
goes down it, straight along the insertion direction (a line fitted to the IVC's slice centroids),
towards the liver. At the end of branch 0 two hepatic trunks leave into the liver and
the tree is grown recursively: every parent ends where exactly two children start, each child heads
for its half of the parent's liver territory (2-means split), bifurcation angles 35-55 degrees,
branches 20-34 mm, radius tapering 3.5 -> >= 2.5 mm (a 0.35 mm wire with a 6.5 mm tip of curvature
0.26 1/mm sweeps ~4.3 mm across, so narrower veins would not let it turn). Branches are regrown
(rejection) until they are inside the liver with a margin of at least their radius, clear of every
other branch, and within the angle/length limits. Every parent approaches its bifurcation straight:
its last ``approach_window_diameters`` diameters are grown without steering and may turn by at most
``max_approach_turn_deg`` (a guidewire's stiff shaft hugs the outer wall of a bend, and a bend just
before a bifurcation sends it into the outer daughter whatever the orientation of its tip).
Deterministic from the seed.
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
    inside_distance,
    make_field,
    point_at_arc,
    split_territory,
    start_tangent,
    unit,
    validate_tree,
)
from guidewire_sim.core.anatomy.tree import AnatomyError, Branch, Insertion, VesselTree
from guidewire_sim.core.imaging.ct import load_ct

log = logging.getLogger(__name__)

#: Topology: a node is a pair of children; a leaf is 'T' (holds a target) or None.
#: Target depths (bifurcations from the insertion point): 2, 3, 3, 4, 4.
LIVER_PLAN = (('T', ('T', ('T', None))),
              (('T', None), (None, ('T', None))))


@dataclass(frozen=True)
class LiverConfig:
    """Parameters of :func:`build_liver` (mm, degrees)."""

    entry_radius_mm: float = 3.5
    min_radius_mm: float = 2.5
    #: child start radius / parent end radius; Murray's symmetric 0.79 would hit the 2.5 mm floor
    #: at depth 2, so a milder (asymmetric-Murray-like) factor keeps the taper visible to depth 4.
    child_radius_factor: float = 0.94
    #: end radius / start radius inside one branch
    branch_taper: float = 0.98
    ivc_top_offset_mm: float = 4.0
    root_length_mm: float = 18.0
    insertion_offset_mm: float = 3.0
    length_range_mm: tuple[float, float] = (20.0, 34.0)
    #: the two hepatic trunks leaving the IVC are longer (they cross the caudate region)
    trunk_length_range_mm: tuple[float, float] = (32.0, 48.0)
    angle_range_deg: tuple[float, float] = (35.0, 55.0)
    check_angle_deg: tuple[float, float] = (25.0, 70.0)
    min_length_mm: float = 15.0
    min_clearance_mm: float = 0.5
    #: a branch point this close (plus its radius) to the IVC is the IVC ostium: no liver margin asked
    ivc_exempt_mm: float = 2.0
    wall_safety_mm: float = 2.5
    wall_gain: float = 1.2
    target_before_end_mm: float = 8.0   # the J tip leads with its bend: leave room to reach the target
    #: straight approach: total turning over the last approach_window_diameters diameters before a bifurcation
    approach_window_diameters: float = 2.5
    max_approach_turn_deg: float = 10.0
    approach_margin_mm: float = 5.0
    max_attempts: int = 25
    max_restarts: int = 6
    growth: GrowthParams = field(default_factory=lambda: GrowthParams(max_curvature_per_mm=0.06, goal_gain=0.6))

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
        if not (self.approach_window_diameters > 0 and self.max_approach_turn_deg > 0 and self.approach_margin_mm >= 0):
            raise ValueError('need approach_window_diameters > 0, max_approach_turn_deg > 0, approach_margin_mm >= 0')

    @property
    def junction_zone_mm(self) -> float:
        return 3.0 * self.entry_radius_mm

    @property
    def rules(self) -> TreeRules:
        """The growth rules: every :class:`TreeRules` field this config has (same names)."""
        names = [f.name for f in dataclasses.fields(TreeRules) if hasattr(self, f.name)]
        return TreeRules(**{n: getattr(self, n) for n in names})


@dataclass(frozen=True)
class LiverFields:
    """Liver inside distance, IVC distance (0 inside), territory points (N, 3), IVC centerline (M, 3)."""

    liver: DistanceField
    ivc: DistanceField
    territory: np.ndarray
    ivc_centerline: np.ndarray


@functools.lru_cache(maxsize=1)
def liver_fields() -> LiverFields:
    """Distance fields of the CT's liver and IVC (cropped, native resolution; ~2 s, cached)."""
    ct = load_ct()
    liver, ivc = ct.mask('liver'), ct.mask('inferior_vena_cava')
    box = crop_slices(liver, ct, 15.0)
    sp = ct.spacing_mm
    din = inside_distance(liver[box], sp)
    dout_ivc = ndi.distance_transform_edt(~ivc[box], sampling=sp)
    # territory: liver voxels deep enough to hold a vein, thinned (every 3rd voxel in-plane)
    deep = din >= 6.0
    sub = np.zeros_like(deep)
    sub[::3, ::3, :] = deep[::3, ::3, :]
    origin = np.array([s.start for s in box])
    territory = ct.voxel_to_patient(np.argwhere(sub) + origin)
    # IVC centerline: slice centroids of the largest component, slices with a full lumen only
    cl = []
    for k in range(ivc.shape[2]):
        sl = ivc[:, :, k]
        if sl.sum() < 200:
            continue
        lab, n = ndi.label(sl)
        big = 1 + int(np.argmax(ndi.sum(sl, lab, range(1, n + 1))))
        ij = np.argwhere(lab == big).mean(0)
        cl.append(ct.voxel_to_patient(np.array([[ij[0], ij[1], k]]))[0])
    return LiverFields(make_field(din, box, ct), make_field(dout_ivc, box, ct), territory, np.array(cl))


def _root(fields: LiverFields, cfg: LiverConfig) -> np.ndarray:
    """Branch 0 (K, 3): the upper IVC from just below the atrium downwards, a straight line, 1 mm spacing.

    A line in z through the slice centroids (2.5 mm slices, jittery): the insertion segment runs
    straight along the insertion direction up to the first bifurcation (a quadratic fit turned by
    ~35 degrees over these 18 mm, which steered the wire into one trunk).
    """
    cl = fields.ivc_centerline
    z_top = cl[:, 2].max() - cfg.ivc_top_offset_mm
    sel = (cl[:, 2] <= z_top + 8) & (cl[:, 2] >= z_top - cfg.root_length_mm - 8)
    z = cl[sel, 2]
    cx, cy = np.polyfit(z, cl[sel, 0], 1), np.polyfit(z, cl[sel, 1], 1)
    zz = np.linspace(z_top, z_top - cfg.root_length_mm, int(round(cfg.root_length_mm)) + 1)
    return np.stack([np.polyval(cx, zz), np.polyval(cy, zz), zz], axis=1)


def _check_branch(fields: LiverFields, pts: np.ndarray, rad: np.ndarray, cfg: LiverConfig) -> str | None:
    """Why a grown branch is unacceptable (None if fine): length, liver margin."""
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    if length < cfg.min_length_mm:
        return f'too short ({length:.1f} mm)'
    ok = liver_margin_ok(fields, pts, rad, cfg)
    if not ok.all():
        return f'{int((~ok).sum())} points outside the liver margin'
    return None


def liver_margin_ok(fields: LiverFields, pts: np.ndarray, rad: np.ndarray, cfg: LiverConfig) -> np.ndarray:
    """(K,) bool: point is inside the liver with margin >= its radius, or is in the IVC ostium zone."""
    exempt = fields.ivc(pts) < rad + cfg.ivc_exempt_mm
    return exempt | (fields.liver(pts) >= rad)


def build_liver(seed: int = 0, config: LiverConfig = LiverConfig()) -> VesselTree:
    """Hepatic venous tree in the CT liver (5 targets T1..T5, 2-4 bifurcations deep), validated."""
    t0 = time.perf_counter()
    fields = liver_fields()
    rng = np.random.default_rng(seed)
    for restart in range(config.max_restarts):
        try:
            tree = _grow_liver(fields, rng, config, f'liver-hepatic-veins-s{seed}')
        except GrowthRejected as exc:
            log.info('liver seed %d restart %d: %s', seed, restart, exc)
            continue
        problems = validate_liver(tree, config, fields)
        if problems:
            log.info('liver seed %d restart %d rejected: %s', seed, restart, problems[0])
            continue
        log.info('liver seed %d built in %.1f s (%d branches)', seed, time.perf_counter() - t0,
                 len(tree.branches))
        return tree
    raise AnatomyError(f'could not grow a valid liver tree for seed {seed} in {config.max_restarts} tries')


def _grow_liver(fields: LiverFields, rng: np.random.Generator, cfg: LiverConfig, name: str) -> VesselTree:
    root_pts = _root(fields, cfg)
    insertion = Insertion(point_at_arc(root_pts, cfg.insertion_offset_mm),
                          start_tangent(root_pts, cfg.insertion_offset_mm + 2.0))
    root = Branch(0, None, root_pts, np.full(len(root_pts), cfg.entry_radius_mm))

    def wall(p: np.ndarray, r: float) -> np.ndarray:
        """Push towards the liver interior when the margin drops below ``wall_safety_mm``."""
        if fields.ivc(p) < r + cfg.ivc_exempt_mm:
            return np.zeros(3)
        margin = fields.liver(p) - r
        if margin >= cfg.wall_safety_mm:
            return np.zeros(3)
        g = fields.liver.gradient(p)
        gn = np.linalg.norm(g)
        if gn < 1e-9:
            return np.zeros(3)
        return cfg.wall_gain * min(1.5, (cfg.wall_safety_mm - margin) / cfg.wall_safety_mm) * g / gn

    def side(p_end, d_par, c_a, c_b):
        sep = c_a - c_b
        sv = sep - (sep @ d_par) * d_par
        return unit(sv) if np.linalg.norm(sv) > 1e-6 else unit(np.cross(d_par, [1.0, 0.0, 0.0]))

    hooks = GrowthHooks(
        length=lambda pid, g: g.uniform(*(cfg.trunk_length_range_mm if pid == 0 else cfg.length_range_mm)),
        grow=lambda p0, d0, length, goal, radii, obst, straight: grow_centerline(
            p0, d0, length, goal, radii, cfg.growth, wall=wall, obstacles=obst, straight_end_mm=straight),
        check=lambda pts, rad: _check_branch(fields, pts, rad, cfg),
        side=side,
        split=lambda pid, terr, p_end: split_territory(terr))
    return grow_plan_tree(name, insertion, root, LIVER_PLAN, fields.territory, rng, cfg.rules, hooks)


def validate_liver(tree: VesselTree, cfg: LiverConfig = LiverConfig(), fields: LiverFields | None = None) -> list[str]:
    """Every rule the liver tree must satisfy; returns the violated ones (empty list: valid)."""
    fields = fields or liver_fields()

    def in_liver(b) -> str | None:
        if b.parent is not None and not liver_margin_ok(fields, b.points, b.radius, cfg).all():
            return f'branch {b.id} leaves the liver margin'
        return None

    return validate_tree(tree, 5, cfg.min_length_mm, cfg.min_radius_mm, cfg.check_angle_deg, cfg.min_clearance_mm,
                         cfg.junction_zone_mm, branch_check=in_liver,
                         approach=(cfg.approach_window_diameters, cfg.max_approach_turn_deg))
