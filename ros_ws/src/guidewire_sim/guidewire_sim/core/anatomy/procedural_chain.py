"""Two procedural Y bifurcations in series: a second decision after the wire has passed a bend.

The paper trains on single Ys (II-A.3). A single Y never shows the controller what changes at the second
bifurcation of a real tree: the wire's shaft lies along a bend (the first outlet), so the tip answers the proximal
rotation late and with stick-slip, and the tip enters the next bifurcation region off the centerline. Our policy
trained on single Ys passes the first bifurcation of the heart and fails at the second one nearly every time,
while a bang-bang rule on the same observation passes both; hence this extension of the training distribution
(:class:`~nav_policy.core.scenarios.ProceduralConfig` ``chain_probability``).

:class:`ChainedVariation` is a ``TreeMotion``: Y1 (a :class:`~.procedural.ShapeVariation` of one subset B_k) with
Y2 (a ShapeVariation of another subset, with a short inlet) continuing its outlet ``k``. At every instant the second
Y is placed rigidly so that its inlet starts at the end of Y1's outlet ``k``, along that outlet's end tangent
(C1 join), rolled by a fixed random angle about it. Branches: 0 = Y1's inlet, 1 and 2 = Y1's outlets (outlet
``k`` continued by Y2's inlet), 3 and 4 = Y2's outlets (children of ``k``). Targets: on the other outlet of Y1
(one bifurcation) and on both outlets of Y2 (two bifurcations). Fixed topology and points, C1 in time, periodic
with Y1's period (both Ys use the same period).
"""
from __future__ import annotations

import math

import numpy as np

from guidewire_sim.core.anatomy.motion import MotionBase
from guidewire_sim.core.anatomy.procedural import ShapeVariation
from guidewire_sim.core.anatomy.tree import Branch, Target, VesselTree

#: time samples per period for the displacement bound, and the margin added to the sampled maximum (mm)
_BOUND_SAMPLES = 512
_BOUND_MARGIN_MM = 0.5
#: Y1's points this close (arc length, mm) to its bifurcation are left out of the clearance check (they meet there)
_JUNCTION_ZONE_MM = 15.0


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit ``a`` to unit ``b`` (Rodrigues; ``a != -b``)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-9:
        raise ValueError('cannot chain a Y whose inlet points back against the outlet')
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _axis_rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)


class ChainedVariation(MotionBase):
    """Y1 with Y2 attached at the end of its outlet ``outlet`` (1 or 2), rolled by ``roll_rad`` (see module)."""

    def __init__(self, first: ShapeVariation, second: ShapeVariation, outlet: int, roll_rad: float,
                 target_offset_mm: float | None = None) -> None:
        if outlet not in (1, 2):
            raise ValueError('outlet must be 1 or 2')
        if not math.isclose(first.config.period_s, second.config.period_s):
            raise ValueError('both Ys must share the period (the chain is periodic with it)')
        self.first, self.second, self.outlet, self.roll_rad = first, second, int(outlet), float(roll_rad)
        self._split1 = np.cumsum(first.counts)[:-1]
        self._split2 = np.cumsum(second.counts)[:-1]
        rest = self._compose(0.0)
        self.counts = tuple(len(c) for c in rest)
        geo = first.geometry
        offset = geo.target_offset_mm if target_offset_mm is None else float(target_offset_mm)
        r = 0.5 * geo.diameter_mm
        parents = (None, 0, 0, self.outlet, self.outlet)
        branches = tuple(Branch(i, p, pts, r) for i, (p, pts) in enumerate(zip(parents, rest)))
        targets = []
        for name, b in (('T1', 3 - self.outlet), ('T2', 3), ('T3', 4)):
            pts = rest[b]
            sp = np.linalg.norm(np.diff(pts, axis=0), axis=1).mean()
            j = len(pts) - 1 - int(round(offset / sp))
            targets.append(Target(name, b, pts[max(j, 1)]))
        ins = first.tree.insertion
        self.tree = VesselTree(f'procedural-chain-{first.tree.name}-{second.tree.name}', ins, branches,
                               tuple(targets))
        period = first.config.period_s
        base = np.concatenate(rest)
        worst = max(float(np.linalg.norm(self.points_at(t) - base, axis=1).max())
                    for t in np.linspace(0.0, period, _BOUND_SAMPLES, endpoint=False))
        self.max_displacement_mm = worst + _BOUND_MARGIN_MM
        times = np.linspace(0.0, period, 16, endpoint=False)
        self.clearance_mm = min(self._clearance(self._compose(t)) for t in times)

    def _clearance(self, chunks: list[np.ndarray]) -> float:
        """Smallest centerline distance (mm) between the second Y (its placed inlet and outlets) and the rest of
        Y1 (inlet, other outlet, both past the junction zone): two tubes cross below 2 radii."""
        def beyond(pts: np.ndarray) -> np.ndarray:
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            return pts[s > _JUNCTION_ZONE_MM]

        inlet = chunks[0]
        s_in = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(inlet[::-1], axis=0), axis=1))])[::-1]
        near = np.vstack([inlet[s_in > _JUNCTION_ZONE_MM], beyond(chunks[3 - self.outlet])])
        far = np.vstack([chunks[self.outlet][self.first.counts[self.outlet]:], chunks[3], chunks[4]])
        if len(near) == 0 or len(far) == 0:
            return math.inf
        d = np.linalg.norm(far[:, None, :] - near[None, :, :], axis=2)
        return float(d.min())

    def _compose(self, t_s: float) -> list[np.ndarray]:
        inlet, out1, out2 = np.split(self.first.points_at(t_s), self._split1)
        in2, o21, o22 = np.split(self.second.points_at(t_s), self._split2)
        outk = out1 if self.outlet == 1 else out2
        end, t_end = outk[-1], _unit(outk[-1] - outk[-2])
        t_in2 = _unit(in2[1] - in2[0])
        # C1 join: Y2's inlet start tangent onto Y1's outlet end tangent, then the roll about that tangent
        rot = _axis_rotation(t_end, self.roll_rad) @ _rotation_between(t_in2, t_end)

        def place(p: np.ndarray) -> np.ndarray:
            return (p - in2[0]) @ rot.T + end

        joined = np.vstack([outk, place(in2[1:])])
        out1, out2 = (joined, out2) if self.outlet == 1 else (out1, joined)
        return [inlet, out1, out2, place(o21), place(o22)]

    def points_at(self, t_s: float) -> np.ndarray:
        return np.concatenate(self._compose(t_s))
