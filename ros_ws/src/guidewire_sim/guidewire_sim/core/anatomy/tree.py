"""Vessel-tree model and the ``guidewire-anatomy/1`` file format.

All lengths in millimetres, points in the ``patient`` frame (see ARCHITECTURE.md).

A tree is a set of branches, each a centerline polyline with a radius per point, linked by
``parent``. A child's first point lies on its parent's centerline: that is its bifurcation.
The insertion point lies in branch 0 (the root). Targets name a point in a branch.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

FORMAT = 'guidewire-anatomy/1'

#: A child's first point must lie this close (mm) to its parent's centerline.
ATTACH_TOLERANCE_MM = 0.05
#: The insertion point must lie this close (mm) to the root centerline (inside the vessel).
INSERTION_TOLERANCE_MM = 0.5


class AnatomyError(ValueError):
    """A malformed anatomy file or tree (the message is one line)."""


@dataclass(frozen=True)
class Branch:
    """One vessel segment: ``points`` (K, 3) mm, ``radius`` (K,) mm, ``parent`` id or None."""

    id: int
    parent: int | None
    points: np.ndarray
    radius: np.ndarray

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise AnatomyError(f'branch {self.id}: points must be a list of at least 2 [x, y, z]')
        if not np.all(np.isfinite(pts)):
            raise AnatomyError(f'branch {self.id}: points contain NaN or infinity')
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg < 1e-9):
            raise AnatomyError(f'branch {self.id}: repeated consecutive points')
        rad = np.asarray(self.radius, dtype=float)
        if rad.ndim == 0:
            rad = np.full(len(pts), float(rad))
        if rad.shape != (len(pts),):
            raise AnatomyError(
                f'branch {self.id}: radius must be one number or one per point '
                f'({len(pts)}), got shape {rad.shape}')
        if not np.all(np.isfinite(rad)) or np.any(rad <= 0):
            raise AnatomyError(f'branch {self.id}: radius must be finite and > 0')
        pts.setflags(write=False)
        rad.setflags(write=False)
        object.__setattr__(self, 'points', pts)
        object.__setattr__(self, 'radius', rad)

    @property
    def arc_length(self) -> np.ndarray:
        """Cumulative arc length (K,) mm from the first point."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self.arc_length[-1])


@dataclass(frozen=True)
class Target:
    name: str
    branch: int
    point: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.point, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise AnatomyError(f'target {self.name!r}: point must be finite [x, y, z]')
        p.setflags(write=False)
        object.__setattr__(self, 'point', p)


@dataclass(frozen=True)
class Insertion:
    point: np.ndarray
    direction: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.point, dtype=float)
        d = np.asarray(self.direction, dtype=float)
        if p.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(d))):
            raise AnatomyError('insertion: point and direction must be finite [x, y, z]')
        n = np.linalg.norm(d)
        if n < 1e-12:
            raise AnatomyError('insertion: direction must be non-zero')
        d = d / n
        p.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, 'point', p)
        object.__setattr__(self, 'direction', d)


@dataclass(frozen=True)
class Junction:
    """Where a child branch leaves its parent: parent index ``index`` + fraction ``t`` of segment."""

    parent: int
    child: int
    index: int
    t: float
    point: np.ndarray

    @property
    def s_mm(self) -> float:
        """Position along the parent (segment index + fraction), comparable between junctions."""
        return self.index + self.t


@dataclass(frozen=True)
class ClosestPoint:
    branch: int
    index: int        # segment index in the branch
    t: float          # fraction along that segment
    distance_mm: float
    point: np.ndarray
    radius_mm: float


def _closest_on_polyline(points: np.ndarray, q: np.ndarray) -> tuple[int, float, float, np.ndarray]:
    a = points[:-1]
    ab = points[1:] - a
    denom = np.einsum('ij,ij->i', ab, ab)
    t = np.clip(np.einsum('ij,ij->i', q - a, ab) / denom, 0.0, 1.0)
    proj = a + ab * t[:, None]
    d = np.linalg.norm(proj - q, axis=1)
    k = int(np.argmin(d))
    return k, float(t[k]), float(d[k]), proj[k]


@dataclass(frozen=True)
class VesselTree:
    """A vessel tree in the ``guidewire-anatomy/1`` model (validated on construction)."""

    name: str
    insertion: Insertion
    branches: tuple[Branch, ...]
    targets: tuple[Target, ...] = ()
    junctions: tuple[Junction, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.branches:
            raise AnatomyError('tree has no branches')
        ids = [b.id for b in self.branches]
        if len(set(ids)) != len(ids):
            raise AnatomyError(f'duplicate branch ids: {sorted(i for i in set(ids) if ids.count(i) > 1)}')
        by_id = {b.id: b for b in self.branches}
        if 0 not in by_id or by_id[0].parent is not None:
            raise AnatomyError('branch 0 must exist and be the root (parent null)')
        roots = [b.id for b in self.branches if b.parent is None]
        if roots != [0]:
            raise AnatomyError(f'exactly one root (branch 0) allowed, found roots {roots}')
        for b in self.branches:
            if b.parent is not None and b.parent not in by_id:
                raise AnatomyError(f'branch {b.id}: parent {b.parent} does not exist')
        # cycles: walk up from each branch
        for b in self.branches:
            seen, cur = set(), b
            while cur.parent is not None:
                if cur.id in seen:
                    raise AnatomyError(f'branch {b.id}: parent links form a cycle')
                seen.add(cur.id)
                cur = by_id[cur.parent]
        junctions = []
        for b in self.branches:
            if b.parent is None:
                continue
            parent = by_id[b.parent]
            k, t, d, p = _closest_on_polyline(parent.points, b.points[0])
            if d > ATTACH_TOLERANCE_MM:
                raise AnatomyError(
                    f'branch {b.id}: first point is {d:.3f} mm from parent {b.parent} centerline '
                    f'(must lie on it, tolerance {ATTACH_TOLERANCE_MM} mm)')
            junctions.append(Junction(b.parent, b.id, k, t, p))
        object.__setattr__(self, 'branches', tuple(sorted(self.branches, key=lambda b: b.id)))
        object.__setattr__(self, 'junctions', tuple(junctions))
        _, _, d_ins, _ = _closest_on_polyline(by_id[0].points, self.insertion.point)
        if d_ins > INSERTION_TOLERANCE_MM:
            raise AnatomyError(f'insertion point is {d_ins:.3f} mm from branch 0 centerline')
        names = [t.name for t in self.targets]
        if len(set(names)) != len(names):
            raise AnatomyError('duplicate target names')
        for tg in self.targets:
            if tg.branch not in by_id:
                raise AnatomyError(f'target {tg.name!r}: branch {tg.branch} does not exist')
            _, _, d, _ = _closest_on_polyline(by_id[tg.branch].points, tg.point)
            r = float(by_id[tg.branch].radius.max())
            if d > r:
                raise AnatomyError(f'target {tg.name!r}: point is {d:.2f} mm from its branch centerline '
                                   f'(outside the vessel, radius {r:.2f} mm)')

    # ----------------------------------------------------------------- access
    def branch(self, branch_id: int) -> Branch:
        for b in self.branches:
            if b.id == branch_id:
                return b
        raise KeyError(f'no branch {branch_id}')

    def target(self, name: str) -> Target:
        for t in self.targets:
            if t.name == name:
                return t
        raise KeyError(f'no target {name!r}; targets are {[t.name for t in self.targets]}')

    def children(self, branch_id: int) -> list[int]:
        return [j.child for j in self.junctions if j.parent == branch_id]

    def junction_of(self, child_id: int) -> Junction:
        for j in self.junctions:
            if j.child == child_id:
                return j
        raise KeyError(f'branch {child_id} is the root or does not exist')

    def branch_path(self, branch_id: int) -> list[int]:
        """Branch ids from the root (0) to ``branch_id``."""
        path = [branch_id]
        while self.branch(path[-1]).parent is not None:
            path.append(self.branch(path[-1]).parent)
        return path[::-1]

    def target_path(self, name: str) -> list[int]:
        return self.branch_path(self.target(name).branch)

    def bifurcations_to(self, name: str) -> int:
        """Number of bifurcations (places with a choice) between the insertion point and a target.

        Along the traversed part of each branch on the path, every junction location counts once,
        except where the parent ends at the junction with a single child (no choice there).
        """
        path = self.target_path(name)
        tgt = self.target(name)
        count = 0
        for pos, bid in enumerate(path):
            b = self.branch(bid)
            if pos == 0:
                k, t, _, _ = _closest_on_polyline(b.points, self.insertion.point)
                s_entry = k + t
            else:
                s_entry = 0.0
            if pos + 1 < len(path):
                s_exit = self.junction_of(path[pos + 1]).s_mm
            else:
                k, t, _, _ = _closest_on_polyline(b.points, tgt.point)
                s_exit = k + t
            locations: dict[float, int] = {}
            for j in self.junctions:
                if j.parent == bid and s_entry - 1e-9 <= j.s_mm <= s_exit + 1e-9:
                    key = round(j.s_mm, 6)
                    locations[key] = locations.get(key, 0) + 1
            for s, n_children in locations.items():
                parent_continues = s < len(b.points) - 1 - 1e-6
                if n_children >= 2 or parent_continues:
                    count += 1
        return count

    def random_baseline(self) -> float:
        """Success probability of random choices: (1/N) sum 2^-b over the targets (paper, IV)."""
        if not self.targets:
            raise AnatomyError('tree has no targets')
        return float(np.mean([2.0 ** -self.bifurcations_to(t.name) for t in self.targets]))

    def segments(self) -> dict[str, np.ndarray]:
        """All centerline segments as flat arrays (for contact search).

        Returns ``a`` (S, 3), ``b`` (S, 3), ``ra`` (S,), ``rb`` (S,), ``branch`` (S,), ``index`` (S,).
        """
        a, b, ra, rb, br, idx = [], [], [], [], [], []
        for bb in self.branches:
            n = len(bb.points) - 1
            a.append(bb.points[:-1])
            b.append(bb.points[1:])
            ra.append(bb.radius[:-1])
            rb.append(bb.radius[1:])
            br.append(np.full(n, bb.id))
            idx.append(np.arange(n))
        return {'a': np.concatenate(a), 'b': np.concatenate(b), 'ra': np.concatenate(ra),
                'rb': np.concatenate(rb), 'branch': np.concatenate(br).astype(np.int64),
                'index': np.concatenate(idx).astype(np.int64)}

    def all_points(self) -> np.ndarray:
        """Every centerline point stacked in branch order (P, 3); inverse of :meth:`with_points`."""
        return np.concatenate([b.points for b in self.branches])

    def closest(self, q: np.ndarray, branches: Iterable[int] | None = None) -> ClosestPoint:
        """Closest centerline point to ``q`` (3,), optionally among some branches."""
        best = None
        for b in self.branches:
            if branches is not None and b.id not in branches:
                continue
            k, t, d, p = _closest_on_polyline(b.points, np.asarray(q, float))
            if best is None or d < best.distance_mm:
                r = (1 - t) * b.radius[k] + t * b.radius[k + 1]
                best = ClosestPoint(b.id, k, t, d, p, float(r))
        if best is None:
            raise KeyError('no branch to search')
        return best

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = self.all_points()
        r = max(float(b.radius.max()) for b in self.branches)
        return pts.min(0) - r, pts.max(0) + r

    # ---------------------------------------------------------- transforms
    def with_points(self, points: np.ndarray, name: str | None = None) -> VesselTree:
        """Same topology, radii and targets, with new centerline points (P, 3) in branch order.

        Target points are moved with their branch (same segment index and fraction).
        """
        points = np.asarray(points, float)
        sizes = [len(b.points) for b in self.branches]
        if points.shape != (sum(sizes), 3):
            raise AnatomyError(f'expected {(sum(sizes), 3)} points, got {points.shape}')
        chunks = np.split(points, np.cumsum(sizes)[:-1])
        new_branches = []
        moved: dict[int, np.ndarray] = {}
        for b, pts in zip(self.branches, chunks):
            new_branches.append(Branch(b.id, b.parent, pts, b.radius))
            moved[b.id] = pts
        targets = []
        for tg in self.targets:
            old = self.branch(tg.branch).points
            k, t, _, p = _closest_on_polyline(old, tg.point)
            offset = tg.point - p
            new = moved[tg.branch]
            targets.append(Target(tg.name, tg.branch, (1 - t) * new[k] + t * new[k + 1] + offset))
        # re-snap children onto (moved) parents so the attachment invariant holds exactly
        by_id = {b.id: b for b in new_branches}
        for j in self.junctions:
            par = by_id[j.parent].points
            snap = (1 - j.t) * par[j.index] + j.t * par[j.index + 1]
            ch = by_id[j.child]
            pts = ch.points.copy()
            pts[0] = snap
            by_id[j.child] = Branch(ch.id, ch.parent, pts, ch.radius)
        ins = self.insertion
        k, t, _, p = _closest_on_polyline(self.branch(0).points, ins.point)
        root_new = by_id[0].points
        ins_point = (1 - t) * root_new[k] + t * root_new[k + 1] + (ins.point - p)
        d_new = root_new[min(k + 1, len(root_new) - 1)] - root_new[k]
        d_old = self.branch(0).points[min(k + 1, len(root_new) - 1)] - self.branch(0).points[k]
        # keep the insertion direction's relation to the root segment
        direction = ins.direction if np.allclose(d_new, d_old) else d_new / np.linalg.norm(d_new)
        return VesselTree(name or self.name, Insertion(ins_point, direction),
                          tuple(by_id[b.id] for b in new_branches), tuple(targets))

    def displaced(self, displacement: Callable[[np.ndarray], np.ndarray]) -> VesselTree:
        """Tree with every centerline point moved by ``displacement`` ((P, 3) mm -> (P, 3) mm)."""
        pts = self.all_points()
        return self.with_points(pts + np.asarray(displacement(pts), float))

    # ---------------------------------------------------------------- file I/O
    def to_dict(self) -> dict:
        def r(v: np.ndarray) -> list:
            return [round(float(x), 6) for x in v]
        branches = []
        for b in self.branches:
            rad: float | list = float(b.radius[0]) if np.all(b.radius == b.radius[0]) else r(b.radius)
            branches.append({'id': b.id, 'parent': b.parent, 'points': [r(p) for p in b.points],
                             'radius': rad})
        return {
            'format': FORMAT,
            'name': self.name,
            'insertion': {'point': r(self.insertion.point), 'direction': r(self.insertion.direction)},
            'branches': branches,
            'targets': [{'name': t.name, 'branch': t.branch, 'point': r(t.point)} for t in self.targets],
        }

    @classmethod
    def from_dict(cls, data: dict) -> VesselTree:
        if not isinstance(data, dict):
            raise AnatomyError('anatomy must be a JSON object')
        if data.get('format') != FORMAT:
            raise AnatomyError(f'format must be {FORMAT!r}, got {data.get("format")!r}')
        for key in ('name', 'insertion', 'branches'):
            if key not in data:
                raise AnatomyError(f'missing key {key!r}')
        try:
            ins = data['insertion']
            insertion = Insertion(ins['point'], ins['direction'])
            branches = []
            for i, b in enumerate(data['branches']):
                if not isinstance(b, dict) or not {'id', 'parent', 'points', 'radius'} <= b.keys():
                    raise AnatomyError(f'branches[{i}]: needs id, parent, points, radius')
                if not _is_int(b['id']) or (b['parent'] is not None and not _is_int(b['parent'])):
                    raise AnatomyError(f'branches[{i}]: id and parent must be integers (parent may be null)')
                branches.append(Branch(b['id'], b['parent'], _as_array(b['points'], f'branch {b["id"]} points'),
                                       _as_array(b['radius'], f'branch {b["id"]} radius')))
            targets = []
            for i, t in enumerate(data.get('targets', [])):
                if not isinstance(t, dict) or not {'name', 'branch', 'point'} <= t.keys():
                    raise AnatomyError(f'targets[{i}]: needs name, branch, point')
                if not _is_int(t['branch']):
                    raise AnatomyError(f'targets[{i}]: branch must be an integer, got {t["branch"]!r}')
                targets.append(Target(str(t['name']), t['branch'], _as_array(t['point'], f'target {i}')))
        except (KeyError, TypeError) as exc:
            raise AnatomyError(f'malformed anatomy: {exc}') from None
        return cls(str(data['name']), insertion, tuple(branches), tuple(targets))

    @classmethod
    def load(cls, path: str | Path) -> VesselTree:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding='utf-8'))
        except FileNotFoundError:
            raise AnatomyError(f'{path}: no such file') from None
        except IsADirectoryError:
            raise AnatomyError(f'{path}: is a directory, not an anatomy file') from None
        except UnicodeDecodeError as exc:
            raise AnatomyError(f'{path}: not a UTF-8 text file (byte {exc.start})') from None
        except json.JSONDecodeError as exc:
            raise AnatomyError(f'{path}: not valid JSON ({exc.msg} at line {exc.lineno})') from None
        except OSError as exc:
            raise AnatomyError(f'{path}: cannot read ({exc.strerror or exc})') from None
        try:
            return cls.from_dict(data)
        except AnatomyError as exc:
            raise AnatomyError(f'{path}: {exc}') from None

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    # -------------------------------------------------------------------- mesh
    def to_mesh(self, sections: int = 16):
        """Surface mesh (trimesh.Trimesh): one capped tube per branch, concatenated."""
        import trimesh
        meshes = [tube_mesh(b.points, b.radius, sections) for b in self.branches]
        return trimesh.util.concatenate(meshes)


def _is_int(value) -> bool:
    """A JSON integer: ``int`` but not ``bool`` (true/false are not ids) and not a float, even an integral one."""
    return isinstance(value, int) and not isinstance(value, bool)


def _as_array(value, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise AnatomyError(f'{what}: not numeric') from None
    return arr


def tube_mesh(points: np.ndarray, radius: np.ndarray, sections: int = 16):
    """Capped tube around a polyline (K, 3) with radius (K,), frames by parallel transport."""
    import trimesh
    pts = np.asarray(points, float)
    rad = np.broadcast_to(np.asarray(radius, float), (len(pts),))
    tang = np.gradient(pts, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ref = np.array([1.0, 0.0, 0.0]) if abs(tang[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    n = np.cross(tang[0], ref)
    n /= np.linalg.norm(n)
    normals = [n]
    for i in range(1, len(pts)):
        n = parallel_transport(n, tang[i - 1], tang[i])
        normals.append(n)
    normals = np.array(normals)
    binormals = np.cross(tang, normals)
    ang = np.linspace(0, 2 * math.pi, sections, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * normals[:, None, :] + np.sin(ang)[None, :, None] * binormals[:, None, :])
    verts = pts[:, None, :] + rad[:, None, None] * ring
    k = len(pts)
    verts = verts.reshape(-1, 3)
    faces = []
    for i in range(k - 1):
        for j in range(sections):
            a = i * sections + j
            b = i * sections + (j + 1) % sections
            c = (i + 1) * sections + j
            d = (i + 1) * sections + (j + 1) % sections
            faces += [[a, c, b], [b, c, d]]
    start = len(verts)
    verts = np.vstack([verts, pts[0], pts[-1]])
    for j in range(sections):
        faces.append([start, j, (j + 1) % sections])
        base = (k - 1) * sections
        faces.append([start + 1, base + (j + 1) % sections, base + j])
    return trimesh.Trimesh(vertices=verts, faces=np.array(faces), process=False)


def parallel_transport(v: np.ndarray, t_from: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """Rotate ``v`` by the minimal rotation taking unit ``t_from`` to unit ``t_to``."""
    b = np.cross(t_from, t_to)
    s = np.linalg.norm(b)
    c = float(np.dot(t_from, t_to))
    if s < 1e-12:
        return v.copy() if c > 0 else -v
    b /= s
    ang = math.atan2(s, c)
    return (v * math.cos(ang) + np.cross(b, v) * math.sin(ang) + b * np.dot(b, v) * (1 - math.cos(ang)))
